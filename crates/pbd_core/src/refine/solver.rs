//! The Levenberg-Marquardt loop.

use faer::dyn_stack::MemStack;
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side, Spec};
use nalgebra::{Matrix2x3, Matrix3};

use super::normal::{Normal, Part};
use super::problem::Problem;
use super::{NotConverged, RefineParams};
use crate::error::{Error, Result};
use crate::template::Vec3;
use crate::tracker::StopCheck;

/// λ beyond which no descent step exists in floating point.
const MAX_DAMPING: f64 = 1e16;
/// λ of the first step, relative to D (the diagonal of H's positive
/// semi-definite part). Chosen by the steps taken over 1 px noise seeds 0-9 on
/// the 9 x 10 sheet (1/r = ±5 /m), its noise-free bends (±5, ±12 /m) and seeds
/// 0-2 on 20 x 20 and 30 x 30 sheets (±5 /m): 1e-3 took 1,560 steps in all
/// and converged on all 12 large sheets, 1e-2 1,579 (11), 1e-4 1,635 (11),
/// 1 1,656, 1e-1 1,678 (12 each); mean 9 x 10 errors within 0.015 mm of each other.
const INITIAL_DAMPING: f64 = 1e-3;
/// Floor of λ: below it the step is Gauss-Newton's to rounding, and a λ that
/// went on shrinking would take tens of rejected steps to grow back.
const MIN_DAMPING: f64 = 1e-12;
/// Gain (actual over predicted decrease) above which the step is stretched along
/// its direction: the model is then much stiffer along δ than E is. On the
/// 10,000-particle sheet from a coarse-to-fine start (every 9th row and column
/// as the coarse template, the benchmark's prototype, 2d290a1, of the start
/// `initialize` now takes) λ sits at its floor with gains of 1.92 step after step (E's
/// curvature along δ ~1/12 of the model's: H⁺ and the bound μ² SᵀS ⊗ I₃ that
/// the prior's model then was, see the module docs), and the fit took 127 steps;
/// stretching took 42 with 1.5 (72 with 1.2, chosen there), and 1-6 % fewer
/// steps on the 9 x 10 selection cases.
const LONG_STEP_GAIN: f64 = 1.5;
/// Largest stretch of a step.
const MAX_STEP_STRETCH: f64 = 64.0;
/// Floor of the Marquardt scaling D, relative to the mean diagonal of H.
const DIAGONAL_FLOOR: f64 = 1e-9;

/// The Levenberg-Marquardt loop over a [`Normal`] structure.
pub(super) struct Solver<'a> {
    pub(super) normal: Normal,
    pub(super) problem: Problem<'a>,
}

impl Solver<'_> {
    /// Minimises E from `shape`; `shape` is updated only on convergence. `stop`
    /// is asked before every step ([`Error::Interrupted`], `shape` unchanged).
    pub(super) fn minimise(
        &mut self,
        shape: &mut [Vec3],
        params: RefineParams,
        stop: StopCheck<'_>,
    ) -> Result<Option<NotConverged>> {
        if !self.problem.cost_before.is_finite() {
            return Ok(Some(NotConverged::BehindCamera));
        }
        let mut x = std::mem::take(&mut self.normal.trial);
        x.copy_from_slice(shape);
        let mut trial = shape.to_vec();
        let mut longer = shape.to_vec();
        let (mut cost, mut lambda, mut nu): (f64, f64, f64) = (self.problem.cost_before, INITIAL_DAMPING, 2.0);
        self.linearise(&x);
        let mut result = Some(NotConverged::IterationLimit);
        while self.problem.iterations < params.max_iters {
            if stop() {
                self.normal.trial = x;
                return Err(Error::Interrupted);
            }
            self.problem.iterations += 1;
            // H is indefinite where edges are compressed (see `linearise`): where it does
            // not factorise, the step is taken on its positive semi-definite part (the
            // Gauss-Newton model of the compressed edges), and only a failure of both is a
            // rejected step.
            let exact = self.solve(lambda, true);
            let Some(mut predicted) = exact.or_else(|| self.solve(lambda, false)) else {
                lambda *= nu;
                nu *= 2.0;
                if lambda > MAX_DAMPING {
                    result = Some(NotConverged::Factorisation);
                    break;
                }
                continue;
            };
            if predicted <= params.tolerance * cost {
                result = None;
                break;
            }
            self.apply_step(&x, &mut trial, 1.0);
            let mut trial_cost = self.problem.cost(&trial);
            // A step of the exact model that raises E is retried on H⁺ at the same λ before λ
            // grows: H + λD can factorise while nearly singular along a direction of negative
            // curvature, and its step then overshoots by orders of magnitude (gains of -30 to -300
            // on the 9 x 10 sheet at -5 /m), which growing λ by ν = 2, 4, 8, ... took 5 rejections
            // and ~10 steps to bring λ back from.
            if trial_cost >= cost && exact.is_some() {
                if let Some(p) = self.solve(lambda, false) {
                    predicted = p;
                    self.apply_step(&x, &mut trial, 1.0);
                    trial_cost = self.problem.cost(&trial);
                }
            }
            let gain = (cost - trial_cost) / predicted;
            if trial_cost < cost && gain > LONG_STEP_GAIN {
                if let Some(alpha) = self.longer_step(cost, trial_cost) {
                    self.apply_step(&x, &mut longer, alpha);
                    let longer_cost = self.problem.cost(&longer);
                    if longer_cost < trial_cost {
                        std::mem::swap(&mut trial, &mut longer);
                        trial_cost = longer_cost;
                    }
                }
            }
            if trial_cost < cost {
                let decrease = cost - trial_cost;
                x.copy_from_slice(&trial);
                self.problem.update_lengths(&x);
                cost = self.problem.cost(&x);
                lambda = (lambda * (1.0 - (2.0 * gain - 1.0).powi(3)).max(1.0 / 3.0)).max(MIN_DAMPING);
                nu = 2.0;
                if decrease <= params.tolerance * cost {
                    result = None;
                    break;
                }
                self.linearise(&x);
            } else {
                lambda *= nu;
                nu *= 2.0;
                if lambda > MAX_DAMPING {
                    result = Some(NotConverged::Stalled);
                    break;
                }
            }
        }
        if result.is_none() {
            shape.copy_from_slice(&x);
        }
        self.normal.trial = x;
        Ok(result)
    }

    /// Fills H, g and the Marquardt scaling D at `x`.
    pub(super) fn linearise(&mut self, x: &[Vec3]) {
        let (normal, problem) = (&mut self.normal, &self.problem);
        let mu2 = problem.mu * problem.mu;
        normal.hessian.fill(0.0);
        normal.compressed.fill(0.0);
        normal.gradient.fill(0.0);
        if let Some(split) = &mut normal.split {
            split.start(&problem.particle_normals, &normal.block);
        }
        for (k, s) in problem.stencils.iter().enumerate() {
            let n = problem.directions[k];
            normal.prior_normals[k] =
                [n.x * n.x, n.x * n.y, n.x * n.z, n.y * n.y, n.y * n.z, n.z * n.z].map(|v| v * mu2);
            let r = problem.stencil_residual(k, x) * mu2;
            for (a, c) in s.members() {
                if normal.block[a] != usize::MAX {
                    normal.add_gradient(normal.block[a], &(r * c));
                }
            }
        }
        normal.add_prior();
        for (k, &i) in problem.obs.ids().iter().enumerate() {
            let b = normal.block[i];
            let p = x[i];
            let Some(r) = problem.residual(k, &p) else { continue };
            if b == usize::MAX {
                continue;
            }
            let weight = problem.loss.eval(r.norm_squared()).1;
            let (inv_z, inv_z2) = (1.0 / p.z, 1.0 / (p.z * p.z));
            let projection = Matrix2x3::new(inv_z, 0.0, -p.x * inv_z2, 0.0, inv_z, -p.y * inv_z2);
            let j = problem.w * projection;
            let block = j.transpose() * j * weight;
            if let Some(split) = &mut normal.split {
                split.add_diagonal(b, &block);
            }
            normal.add_diagonal(Part::Definite, b, &block);
            normal.add_gradient(b, &(j.transpose() * r * weight));
        }
        let kappa2 = problem.kappa * problem.kappa;
        for (e, (&[i, j], l)) in problem.edges.iter().zip(&problem.lengths).enumerate() {
            let d = x[i] - x[j];
            let length = d.norm();
            if length <= f64::MIN_POSITIVE {
                continue;
            }
            let unit = d / length;
            // The exact Hessian of ½κ²(|d| - c)²: κ²(u uᵀ + (|d| - c)/|d| (I - u uᵀ)).
            // Gauss-Newton drops the second term, but along lines of sight it is
            // most of the curvature (a depth change alters lengths only to second
            // order where the sheet faces the camera); without it LM crawls.
            // A compressed edge's second term is negative: it goes to `compressed`,
            // so that `hessian` stays positive semi-definite.
            let stretch = (length - l) / length;
            let along = unit * unit.transpose();
            let across = (Matrix3::identity() - along) * (stretch * kappa2);
            let pull = unit * (kappa2 * (length - l));
            let (bi, bj) = (normal.block[i], normal.block[j]);
            let definite = if stretch >= 0.0 { along * kappa2 + across } else { along * kappa2 };
            normal.add_edge(Part::Definite, e, [bi, bj], &definite);
            if stretch < 0.0 {
                normal.add_edge(Part::Compressed, e, [bi, bj], &across);
            }
            if let Some(split) = &mut normal.split {
                split.add_edge(e, [bi, bj], &definite);
            }
            if bi != usize::MAX {
                normal.add_gradient(bi, &pull);
            }
            if bj != usize::MAX {
                normal.add_gradient(bj, &-pull);
            }
        }
        let dim = normal.gradient.len();
        let mean = (0..dim).map(|j| normal.hessian[normal.diagonal_index(j)]).sum::<f64>() / dim.max(1) as f64;
        for j in 0..dim {
            normal.scaling[j] = normal.hessian[normal.diagonal_index(j)].max(DIAGONAL_FLOOR * mean);
        }
    }

    /// Solves (H + λD) δ = -g, H the exact Hessian model (`exact`) or its
    /// positive semi-definite part; returns the predicted decrease of that model,
    /// ½ δᵀ(λDδ - g), or None when the factorisation fails.
    pub(super) fn solve(&mut self, lambda: f64, exact: bool) -> Option<f64> {
        let normal = &mut self.normal;
        if exact {
            for ((d, h), c) in normal.damped.iter_mut().zip(&normal.hessian).zip(&normal.compressed) {
                *d = h + c;
            }
        } else {
            normal.damped.copy_from_slice(&normal.hessian);
        }
        for j in 0..normal.gradient.len() {
            let index = normal.diagonal_index(j);
            normal.damped[index] += lambda * normal.scaling[j];
        }
        let dim = normal.gradient.len();
        if let Some(split) = &mut normal.split {
            let matrix = (normal.col_ptr.as_slice(), normal.row_idx.as_slice(), normal.damped.as_slice());
            split.solve(lambda, &normal.scaling, matrix, &normal.gradient, &mut normal.step)?;
            return predicted_decrease(normal, lambda);
        }
        let pattern = SymbolicSparseColMatRef::new_checked(dim, dim, &normal.col_ptr, None, &normal.row_idx);
        let matrix = SparseColMatRef::new(pattern, &normal.damped);
        let stack = MemStack::new(&mut normal.stack);
        let llt = normal
            .symbolic
            .as_ref()
            .expect("a Normal without Split has H's symbolic factorisation")
            .factorize_numeric_llt(
                &mut normal.factor,
                matrix,
                Side::Upper,
                LltRegularization::default(),
                Par::Seq,
                stack,
                Spec::default(),
            )
            .ok()?;
        for (s, g) in normal.step.iter_mut().zip(&normal.gradient) {
            *s = -g;
        }
        let rhs = MatMut::from_column_major_slice_mut(&mut normal.step, dim, 1);
        llt.solve_in_place_with_conj(Conj::No, rhs, Par::Seq, MemStack::new(&mut normal.stack));
        predicted_decrease(normal, lambda)
    }

    /// `trial` = `x` + `alpha` δ on the free particles.
    pub(super) fn apply_step(&self, x: &[Vec3], trial: &mut [Vec3], alpha: f64) {
        for ((t, p), &b) in trial.iter_mut().zip(x).zip(&self.normal.block) {
            *t = if b == usize::MAX {
                *p
            } else {
                p + Vec3::from_column_slice(&self.normal.step[3 * b..3 * b + 3]) * alpha
            };
        }
    }

    /// The minimiser α > 1 of the parabola through E(x) (slope gᵀδ) and E(x + δ) = `trial_cost`
    /// along the step δ, capped at [`MAX_STEP_STRETCH`]; None when it is not beyond 1.
    fn longer_step(&self, cost: f64, trial_cost: f64) -> Option<f64> {
        let slope: f64 = self.normal.gradient.iter().zip(&self.normal.step).map(|(g, d)| g * d).sum();
        let curvature = 2.0 * (trial_cost - cost - slope);
        (slope < 0.0 && curvature > 0.0).then(|| (-slope / curvature).min(MAX_STEP_STRETCH)).filter(|&a| a > 1.0)
    }
}

/// The decrease ½ δᵀ(λDδ - g) that the model predicts for the step δ of (H + λD) δ = -g (also for a
/// conjugate-gradient iterate from 0, whose residual is orthogonal to it); None when it is not finite.
fn predicted_decrease(normal: &Normal, lambda: f64) -> Option<f64> {
    let predicted: f64 = (0..normal.gradient.len())
        .map(|j| normal.step[j] * (lambda * normal.scaling[j] * normal.step[j] - normal.gradient[j]))
        .sum::<f64>()
        * 0.5;
    predicted.is_finite().then_some(predicted)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::{PixelScale, RefineParams, Refiner};
    use crate::template::Template;
    use crate::tracker::Observations;

    /// H v from the upper triangle of `values` (CSC, the layout of `Normal::hessian`).
    fn product(normal: &Normal, values: &[f64], v: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; v.len()];
        for j in 0..v.len() {
            let column = normal.col_ptr[j]..normal.col_ptr[j + 1];
            for (&r, &h) in normal.row_idx[column.clone()].iter().zip(&values[column]) {
                y[r] += h * v[j];
                if r != j {
                    y[j] += h * v[r];
                }
            }
        }
        y
    }

    #[test]
    fn the_prior_s_hessian_is_the_exact_one_of_its_term() {
        // The prior alone (no matches, no edge term) on a sheet whose curvature changes
        // (z = 20 x³ - 3 y²), its normals held as within a step: H v against the central
        // difference of the gradient. The bound μ² SᵀS ⊗ I₃ that the model was before is off
        // by the prior's tangential part (relative error 0.72 here).
        let template = Template::grid(8, 10, 0.297, 0.210, 1.0).unwrap();
        let refiner =
            Refiner::new(&template, PixelScale::new(600.0, 600.0, 0.0).unwrap(), RefineParams::default()).unwrap();
        let shape: Vec<Vec3> =
            template.rest().iter().map(|p| Vec3::new(p.x, p.y, 0.5 + 20.0 * p.x.powi(3) - 3.0 * p.y * p.y)).collect();
        let obs = Observations::new(Vec::new(), &[], template.len()).unwrap();
        let mut problem = Problem::new(&refiner, &obs, &shape);
        problem.kappa = 0.0;
        let normal = Normal::build(template.len(), &refiner.edges, &refiner.stencils, &[], None).unwrap();
        let mut solver = Solver { normal, problem };
        let v: Vec<f64> = (0..3 * template.len()).map(|k| ((k * 7919) % 101) as f64 / 50.0 - 1.0).collect();
        let gradient_at = |solver: &mut Solver, t: f64| {
            let x: Vec<Vec3> =
                shape.iter().enumerate().map(|(i, p)| p + Vec3::from_column_slice(&v[3 * i..3 * i + 3]) * t).collect();
            solver.linearise(&x);
            solver.normal.gradient.clone()
        };
        let eps = 1e-6;
        let (plus, minus) = (gradient_at(&mut solver, eps), gradient_at(&mut solver, -eps));
        solver.linearise(&shape);
        let hv = product(&solver.normal, &solver.normal.hessian, &v);
        let difference: Vec<f64> = plus.iter().zip(&minus).map(|(p, m)| (p - m) / (2.0 * eps)).collect();
        let norm = |a: &[f64]| a.iter().map(|x| x * x).sum::<f64>().sqrt();
        let error: Vec<f64> = hv.iter().zip(&difference).map(|(a, b)| a - b).collect();
        assert!(norm(&hv) > 0.0);
        assert!(norm(&error) < 1e-6 * norm(&hv), "relative error {:e}", norm(&error) / norm(&hv));
    }
}
