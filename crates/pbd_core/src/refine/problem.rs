//! The objective E(x) of one refinement: reprojection errors, edge lengths, bending.

use nalgebra::Vector2;

use super::stencil::Stencil;
use super::{Chords, Refiner, RobustLoss};
use crate::template::Vec3;
use crate::tracker::Observations;

/// The data of one refinement: unknown positions, matches and the penalty weight.
pub(super) struct Problem<'a> {
    pub(super) edges: &'a [[usize; 2]],
    pub(super) rest_lengths: &'a [f64],
    pub(super) chords: &'a Chords,
    /// c_ij: the chord lengths at the last accepted shape ([`Chords`]).
    pub(super) lengths: Vec<f64>,
    /// Scratch of [`Chords::update`].
    pub(super) forms: Vec<[f64; 3]>,
    pub(super) obs: &'a Observations,
    /// m_i: normalised image points of the matches.
    pub(super) targets: Vec<Vector2<f64>>,
    pub(super) w: nalgebra::Matrix2<f64>,
    /// κ, pixels per metre.
    pub(super) kappa: f64,
    /// μ, the bending weight, pixels per metre.
    pub(super) mu: f64,
    pub(super) stencils: &'a [Stencil],
    pub(super) triangles: &'a [[usize; 3]],
    /// Per stencil, the unit normal its residual is projected on (at the last accepted shape).
    pub(super) directions: Vec<Vec3>,
    /// Scratch: per particle, the area-weighted normal of its triangles.
    pub(super) particle_normals: Vec<Vec3>,
    pub(super) loss: RobustLoss,
    pub(super) cost_before: f64,
    pub(super) iterations: usize,
    pub(super) min_depth: f64,
}

impl<'a> Problem<'a> {
    pub(super) fn new(refiner: &'a Refiner, obs: &'a Observations, shape: &[Vec3]) -> Self {
        let targets = obs.rays().iter().map(|l| Vector2::new(l.x / l.z, l.y / l.z)).collect();
        let mean_depth = obs.ids().iter().map(|&i| shape[i].z).sum::<f64>() / obs.len().max(1) as f64;
        let mean_depth = if mean_depth.is_finite() && mean_depth > 0.0 {
            mean_depth
        } else {
            shape.iter().map(Vec3::norm).sum::<f64>() / shape.len() as f64
        };
        let focal = 0.5 * (refiner.scale.fx + refiner.scale.fy);
        let mut problem = Self {
            edges: &refiner.edges,
            rest_lengths: &refiner.rest_lengths,
            chords: &refiner.chords,
            lengths: refiner.rest_lengths.clone(),
            forms: vec![[0.0; 3]; shape.len()],
            obs,
            targets,
            w: refiner.scale.matrix(),
            kappa: refiner.params.stiffness * focal / mean_depth.max(f64::MIN_POSITIVE),
            mu: refiner.params.bending * focal / mean_depth.max(f64::MIN_POSITIVE),
            stencils: &refiner.stencils,
            triangles: &refiner.triangles,
            directions: vec![Vec3::zeros(); refiner.stencils.len()],
            particle_normals: vec![Vec3::zeros(); shape.len()],
            loss: refiner.params.loss,
            cost_before: f64::INFINITY,
            iterations: 0,
            min_depth: 1e-6 * mean_depth,
        };
        problem.update_lengths(shape);
        problem.cost_before = problem.cost(shape);
        problem
    }

    /// Sets the target edge lengths to the chords at `shape`.
    pub(super) fn update_lengths(&mut self, shape: &[Vec3]) {
        self.chords.update(shape, self.edges, self.rest_lengths, &mut self.forms, &mut self.lengths);
        if self.stencils.is_empty() {
            return;
        }
        self.particle_normals.fill(Vec3::zeros());
        for t in self.triangles {
            let n = (shape[t[1]] - shape[t[0]]).cross(&(shape[t[2]] - shape[t[0]]));
            for &k in t {
                self.particle_normals[k] += n;
            }
        }
        for (d, s) in self.directions.iter_mut().zip(self.stencils) {
            let [i, j] = s.ends;
            let (ni, nj) = (self.particle_normals[i], self.particle_normals[j]);
            *d = (ni + nj).try_normalize(0.0).unwrap_or_else(Vec3::zeros);
        }
    }

    /// The residual of stencil `k` at `shape`: S x projected on its direction (see `refine`'s docs).
    pub(super) fn stencil_residual(&self, k: usize, shape: &[Vec3]) -> Vec3 {
        let n = self.directions[k];
        n * n.dot(&self.stencils[k].apply(shape))
    }

    /// r_i in pixels, or None when the particle is not in front of the camera.
    pub(super) fn residual(&self, k: usize, p: &Vec3) -> Option<Vector2<f64>> {
        (p.z > self.min_depth).then(|| self.w * (Vector2::new(p.x / p.z, p.y / p.z) - self.targets[k]))
    }

    /// E(x); infinite when a visible particle is not in front of the camera.
    pub(super) fn cost(&self, shape: &[Vec3]) -> f64 {
        let mut image = 0.0;
        for (k, &i) in self.obs.ids().iter().enumerate() {
            match self.residual(k, &shape[i]) {
                Some(r) => image += self.loss.eval(r.norm_squared()).0,
                None => return f64::INFINITY,
            }
        }
        let stretch: f64 =
            self.edges.iter().zip(&self.lengths).map(|(&[i, j], l)| ((shape[i] - shape[j]).norm() - l).powi(2)).sum();
        let bend: f64 = (0..self.stencils.len()).map(|k| self.stencil_residual(k, shape).norm_squared()).sum();
        0.5 * image + 0.5 * self.kappa * self.kappa * stretch + 0.5 * self.mu * self.mu * bend
    }

    pub(super) fn residuals_px(&self, shape: &[Vec3]) -> Vec<f64> {
        let ids = self.obs.ids();
        ids.iter().enumerate().map(|(k, &i)| self.residual(k, &shape[i]).map_or(f64::INFINITY, |r| r.norm())).collect()
    }

    pub(super) fn max_strain(&self, shape: &[Vec3]) -> f64 {
        let strain =
            self.edges.iter().zip(&self.lengths).map(|(&[i, j], l)| ((shape[i] - shape[j]).norm() - l).abs() / l);
        strain.fold(0.0, f64::max)
    }
}
