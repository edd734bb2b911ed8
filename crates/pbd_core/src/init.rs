//! The start of from-scratch inference: the maximum-depth shape.
//!
//! Under an isometry, the 3D distance of two particles never exceeds their
//! geodesic distance, which for a flat (developable) template is the rest
//! distance g_ij. A particle at depth d on its unit line of sight l_i is at
//! least d·sin θ_ij from the line of sight l_j, so d ≤ g_ij / sin θ_ij for
//! every other visible j (Perriollat et al., IJCV 2011). A known particle p_k
//! bounds d by the far intersection of the ray with the sphere |x - p_k| = g_ik.
//! Each visible particle is put at the smallest of its bounds: the deepest
//! position the template allows. This start lies on the true side of every
//! bend, so the iterations do not fall into the mirrored (concave/convex) shape.
//! Particles that are neither visible nor known are placed by the rigid
//! motion that best carries the rest shape onto the placed ones.

use crate::error::{Error, Result};
use crate::procrustes::rigid_fit;
use crate::template::Vec3;
use crate::tracker::{KnownPoints, Observations};

/// Pairs whose lines of sight are closer than this (radians) give no bound.
const MIN_SIN_ANGLE: f64 = 1e-9;
/// At most this many partners bound each particle (evenly strided beyond it).
const MAX_PARTNERS: usize = 2048;

/// The maximum-depth start shape.
pub fn max_depth_start(rest: &[Vec3], obs: &Observations, known: &KnownPoints) -> Result<Vec<Vec3>> {
    let (ids, rays) = (obs.ids(), obs.rays());
    let stride = ids.len().div_ceil(MAX_PARTNERS).max(1);
    let mut placed: Vec<(usize, Vec3)> = Vec::with_capacity(ids.len() + known.len());
    for (a, (&i, li)) in ids.iter().zip(rays).enumerate() {
        let pair_bounds =
            ids.iter().zip(rays).enumerate().step_by(stride).filter(|&(b, _)| b != a).filter_map(|(_, (&j, lj))| {
                let sin = li.cross(lj).norm();
                (sin > MIN_SIN_ANGLE).then(|| (rest[i] - rest[j]).norm() / sin)
            });
        let known_bounds = known.ids().iter().zip(known.points()).map(|(&k, p)| {
            let (g, along) = ((rest[i] - rest[k]).norm(), li.dot(p));
            along + (g * g - (p - li * along).norm_squared()).max(0.0).sqrt()
        });
        if let Some(depth) = pair_bounds.chain(known_bounds).reduce(f64::min) {
            placed.push((i, li * depth));
        }
    }
    placed.retain(|(i, _)| !known.ids().contains(i));
    placed.extend(known.ids().iter().copied().zip(known.points().iter().copied()));
    let source: Vec<Vec3> = placed.iter().map(|&(i, _)| rest[i]).collect();
    let target: Vec<Vec3> = placed.iter().map(|&(_, p)| p).collect();
    let pose = rigid_fit(&source, &target).map_err(|why| {
        Error::Underdetermined(format!(
            "from-scratch inference needs at least 3 visible or known particles that are not on one line ({})",
            why.describe()
        ))
    })?;
    let mut shape: Vec<Vec3> = rest.iter().map(|p| pose * nalgebra::Point3::from(*p)).map(|p| p.coords).collect();
    for (i, p) in placed {
        shape[i] = p;
    }
    Ok(shape)
}
