//! The step of a large refinement: conjugate gradients on (H + λD) δ = -g,
//! preconditioned by H with the prior's couplings kept only along the surface
//! normals (see the `refine` module docs, "Large templates").
//!
//! In each free particle's frame R_b = [n_b, t_b, s_b] (n_b its unit normal at
//! the last accepted shape), the prior's Hessian μ² Σ_k S_kᵀS_k ⊗ n_k n_kᵀ
//! couples mostly the normal components: n_k is within a few degrees of every
//! member's n_b on a fine mesh. The preconditioner M keeps, of the prior, the
//! (normal, normal) entry of every block, i.e. Σ_k v_k v_kᵀ with v_k the
//! stencil's row projected on its members' normals, and all of the data, edge
//! and damping blocks (H⁺ + λD, rotated). Each kept part is positive
//! semi-definite, so M is positive definite wherever H⁺ + λD is. Keeping the
//! (tangent, tangent) part of the prior's diagonal blocks as well made M worse:
//! 84 / 81 iterations instead of 58 / 64 at 10,000 particles (±5 /m, 12 steps
//! each), 73 / 68 instead of 56 / 68 over 2,025 and 3,600. Its wide couplings are then one unknown per
//! particle instead of three: at 10,000 particles its Cholesky factor has
//! 6.6 M entries against H's 18.6 M and is factorised ~4.5 x faster.
//!
//! M is factorised and applied in single precision. The triangular solves,
//! one per iteration, read the whole factor and are bound by memory traffic,
//! which f32 halves (as it halves the factor, 26 MB at 10,000 particles); the
//! iteration itself (residual, directions, products with H, the step) stays in
//! f64 on the exact model, so rounding in M changes at most how many
//! iterations a step takes, not the step's accuracy (to the residual asked).
//! Side by side with the f64 factor: the same LM steps and RMSE, 1.4-1.5 x
//! less time at 10,000 particles (benches/README.md). Where M does not
//! factorise in f32 (a pivot lost to rounding, which f64 would have kept) the
//! step counts as a failed factorisation: λ grows, which makes M better
//! conditioned, and the step is taken again.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{LltRef, SymbolicCholesky};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side, Spec};
use nalgebra::Matrix3;

use super::normal::{symbolic_factor, MEMORY};
use crate::error::{try_filled, try_reserved, Error, Result};
use crate::template::Vec3;

/// Free particles from which a refinement's step is taken by [`Split`]'s
/// conjugate gradients instead of a Cholesky factorisation of H. Set on 20 x 20,
/// 30 x 30 and 40 x 40 A4 sheets (1/r = ±5 /m, 1 px, seed 100, from scratch):
/// at 400 particles the same or slower (39-65 against 50-52 ms), at 900 the
/// same within the noise, at 1,600 faster (0.39-1.45 s against 0.27-0.61 s).
pub(super) const SPLIT_ABOVE: usize = 1_000;

/// Relative residual |(H + λD) δ + g| / |g| at which the conjugate gradients stop. At 10,000 particles
/// (1/r = 5 /m, 1 px, seed 100) 1e-4, 1e-3 and 1e-2 took the same 12 LM steps (95, 79 and 57 iterations
/// in all); with an M that also kept the (tangent, tangent) part of the prior's diagonal blocks, 1e-2 and
/// 3e-2 12 steps, 1e-1 13, in the same time within the noise.
const TOLERANCE: f64 = 1e-2;

/// Most conjugate-gradient iterations per step; the last iterate is the step.
const MAX_ITERATIONS: usize = 100;

/// The preconditioner's pattern, values, factorisation and the iteration's vectors.
pub(super) struct Split {
    /// Per free block, its frame: columns n, t, s.
    frames: Vec<Matrix3<f64>>,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// Per free block, the entries above its diagonal block in its normal column and in its tangent columns.
    above: Vec<[usize; 2]>,
    /// Per mesh edge between free blocks, the first entry of its block in each column of the higher block.
    edge_start: Vec<[usize; 3]>,
    /// Per prior block of `Normal` (same order), its (normal, normal) entry.
    prior_entry: Vec<usize>,
    /// The kept part of H⁺ (set at each linearisation).
    values: Vec<f64>,
    pub(super) symbolic: SymbolicCholesky<usize>,
    /// `values` plus λ D_b on each diagonal block, rounded to f32: what is factorised.
    damped_f32: Vec<f32>,
    /// M's Cholesky factor, f32 (see the module docs).
    factor: Vec<f32>,
    /// The right-hand side and solution of M's solve, f32, in the frames.
    solution_f32: Vec<f32>,
    stack: MemBuffer,
    residual: Vec<f64>,
    preconditioned: Vec<f64>,
    direction: Vec<f64>,
    product: Vec<f64>,
    /// The λ (its bits) whose preconditioner `factor` holds, since the last linearisation: the step on
    /// H⁺ that follows a failed or overshooting exact one at the same λ reuses it.
    factored: Option<u64>,
    /// Conjugate-gradient iterations of the last step.
    pub(super) iterations: usize,
}

impl Split {
    /// The preconditioner over `free` blocks: `edges` the mesh edges by block (`usize::MAX`: known),
    /// `prior_pairs` every (row block, column block), row ≤ column, that the prior couples.
    pub(super) fn new(free: usize, edges: &[[usize; 2]], prior_pairs: &[[usize; 2]]) -> Result<Self> {
        let mut full: Vec<Vec<usize>> = vec![Vec::new(); free];
        for &[a, b] in edges {
            if a != usize::MAX && b != usize::MAX && a != b {
                full[a.max(b)].push(a.min(b));
            }
        }
        let mut normal_only: Vec<Vec<usize>> = vec![Vec::new(); free];
        for &[a, b] in prior_pairs {
            if a != b {
                normal_only[b].push(a);
            }
        }
        for (f, n) in full.iter_mut().zip(&mut normal_only) {
            f.sort_unstable();
            f.dedup();
            n.sort_unstable();
            n.dedup();
            n.retain(|r| f.binary_search(r).is_err());
        }
        // Column (b, 0): the lower blocks' rows in block order (3 for an edge's block, its normal
        // row for a block the prior alone couples), then the diagonal; columns (b, 1), (b, 2): the
        // edges' blocks, then the diagonal.
        let entries = full.iter().zip(&normal_only).map(|(f, n)| 9 * f.len() + n.len() + 6).sum();
        let (mut col_ptr, mut row_idx) = (Vec::with_capacity(3 * free + 1), try_reserved(entries, MEMORY)?);
        col_ptr.push(0);
        let mut above = Vec::with_capacity(free);
        for b in 0..free {
            let (mut i, mut j) = (0, 0);
            let (f, n) = (&full[b], &normal_only[b]);
            while i < f.len() || j < n.len() {
                if j == n.len() || (i < f.len() && f[i] < n[j]) {
                    row_idx.extend(3 * f[i]..3 * f[i] + 3);
                    i += 1;
                } else {
                    row_idx.push(3 * n[j]);
                    j += 1;
                }
            }
            above.push([3 * f.len() + n.len(), 3 * f.len()]);
            row_idx.push(3 * b);
            col_ptr.push(row_idx.len());
            for c in 1..3 {
                row_idx.extend(f.iter().flat_map(|&r| 3 * r..3 * r + 3));
                row_idx.extend(3 * b..=3 * b + c);
                col_ptr.push(row_idx.len());
            }
        }
        // The first entry of row block r in column (b, c), r < b.
        let entry = |r: usize, b: usize, c: usize| -> usize {
            let (f, n) = (&full[b], &normal_only[b]);
            let edges_before = f.partition_point(|&x| x < r);
            let start = if c == 0 { 3 * edges_before + n.partition_point(|&x| x < r) } else { 3 * edges_before };
            col_ptr[3 * b + c] + start
        };
        let edge_start = edges
            .iter()
            .map(|&[a, b]| {
                if a == usize::MAX || b == usize::MAX || a == b {
                    [usize::MAX; 3]
                } else {
                    let (r, c) = (a.min(b), a.max(b));
                    [entry(r, c, 0), entry(r, c, 1), entry(r, c, 2)]
                }
            })
            .collect();
        let prior_entry = prior_pairs
            .iter()
            .map(|&[a, b]| if a == b { col_ptr[3 * b] + above[b][0] } else { entry(a, b, 0) })
            .collect();
        let dim = 3 * free;
        let pattern = SymbolicSparseColMatRef::new_checked(dim, dim, &col_ptr, None, &row_idx);
        let symbolic = symbolic_factor(pattern)?;
        let scratch = StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f32>(Par::Seq, Spec::default()),
            symbolic.solve_in_place_scratch::<f32>(1, Par::Seq),
        ]);
        let nnz = row_idx.len();
        Ok(Self {
            frames: try_filled(free, Matrix3::identity(), MEMORY)?,
            col_ptr,
            row_idx,
            above,
            edge_start,
            prior_entry,
            values: try_filled(nnz, 0.0, MEMORY)?,
            factor: try_filled(symbolic.len_val(), 0.0, MEMORY)?,
            damped_f32: try_filled(nnz, 0.0, MEMORY)?,
            solution_f32: try_filled(dim, 0.0, MEMORY)?,
            symbolic,
            stack: MemBuffer::try_new(scratch).map_err(|_| Error::OutOfMemory {
                what: MEMORY,
                bytes: Some(scratch.unaligned_bytes_required() as u64),
            })?,
            residual: try_filled(dim, 0.0, MEMORY)?,
            preconditioned: try_filled(dim, 0.0, MEMORY)?,
            direction: try_filled(dim, 0.0, MEMORY)?,
            product: try_filled(dim, 0.0, MEMORY)?,
            factored: None,
            iterations: 0,
        })
    }

    /// Sets each block's frame from its particle's (unnormalised) normal and clears the values.
    pub(super) fn start(&mut self, normals: &[Vec3], block: &[usize]) {
        for (normal, &b) in normals.iter().zip(block) {
            if b != usize::MAX {
                self.frames[b] = frame(normal);
            }
        }
        self.values.fill(0.0);
        self.factored = None;
    }

    /// Adds R_bᵀ m R_b to diagonal block b (upper part).
    pub(super) fn add_diagonal(&mut self, b: usize, m: &Matrix3<f64>) {
        for (entry, v) in self.rotated(b, m) {
            self.values[entry] += v;
        }
    }

    /// The upper part of R_bᵀ m R_b in diagonal block b: (entry of the values, value), six of them.
    fn rotated(&self, b: usize, m: &Matrix3<f64>) -> [(usize, f64); 6] {
        let rotated = self.frames[b].transpose() * m * self.frames[b];
        let mut out = [(0, 0.0); 6];
        let mut k = 0;
        for c in 0..3 {
            let start = self.col_ptr[3 * b + c] + self.above[b][usize::from(c > 0)];
            for r in 0..=c {
                out[k] = (start + r, rotated[(r, c)]);
                k += 1;
            }
        }
        out
    }

    /// Adds the blocks of mesh edge `e` between blocks `bi` and `bj` (`usize::MAX`: known): `m` on
    /// both diagonals, `-m` off the diagonal, each rotated into its blocks' frames.
    pub(super) fn add_edge(&mut self, e: usize, [bi, bj]: [usize; 2], m: &Matrix3<f64>) {
        for b in [bi, bj] {
            if b != usize::MAX {
                self.add_diagonal(b, m);
            }
        }
        if bi != usize::MAX && bj != usize::MAX {
            let (r, c) = (bi.min(bj), bi.max(bj));
            let rotated = -(self.frames[r].transpose() * m * self.frames[c]);
            for (k, &start) in self.edge_start[e].iter().enumerate() {
                for row in 0..3 {
                    self.values[start + row] += rotated[(row, k)];
                }
            }
        }
    }

    /// Adds the kept part of the prior's block `p` (row block `a`, column block `b`, global `m`): its
    /// (normal, normal) entry n_aᵀ m n_b.
    pub(super) fn add_prior(&mut self, p: usize, [a, b]: [usize; 2], m: &Matrix3<f64>) {
        let (na, nb) = (self.frames[a].column(0), self.frames[b].column(0));
        self.values[self.prior_entry[p]] += na.dot(&(m * nb));
    }

    /// The step δ of (A) δ = -g by preconditioned conjugate gradients from 0, A the damped H in
    /// `values` (upper triangle of `col_ptr`, `row_idx`, global frame) and λ D its damping. None
    /// when the preconditioner does not factorise or A shows a direction of non-positive curvature.
    pub(super) fn solve(
        &mut self,
        lambda: f64,
        scaling: &[f64],
        (col_ptr, row_idx, values): (&[usize], &[usize], &[f64]),
        gradient: &[f64],
        step: &mut [f64],
    ) -> Option<()> {
        let dim = step.len();
        if self.factored != Some(lambda.to_bits()) {
            self.factored = None;
            self.factorise(lambda, scaling)?;
            self.factored = Some(lambda.to_bits());
        }
        let llt = LltRef::new(&self.symbolic, &self.factor);
        let (r, z, d, q) = (&mut self.residual, &mut self.preconditioned, &mut self.direction, &mut self.product);
        let frames = &self.frames;
        let stack = &mut self.stack;
        let solution = &mut self.solution_f32;
        // z = M⁻¹ r: into the frames (rounded to f32), the factor's solve, back (f64).
        let mut precondition = |r: &[f64], z: &mut [f64]| {
            for (b, f) in frames.iter().enumerate() {
                let v = f.transpose() * Vec3::from_column_slice(&r[3 * b..3 * b + 3]);
                for (x, v) in solution[3 * b..3 * b + 3].iter_mut().zip(v.iter()) {
                    *x = *v as f32;
                }
            }
            let rhs = MatMut::from_column_major_slice_mut(solution, dim, 1);
            llt.solve_in_place_with_conj(Conj::No, rhs, Par::Seq, MemStack::new(stack));
            for (b, f) in frames.iter().enumerate() {
                let x = &solution[3 * b..3 * b + 3];
                let v = f * Vec3::new(f64::from(x[0]), f64::from(x[1]), f64::from(x[2]));
                z[3 * b..3 * b + 3].copy_from_slice(v.as_slice());
            }
        };
        step.fill(0.0);
        for (r, g) in r.iter_mut().zip(gradient) {
            *r = -g;
        }
        let target = TOLERANCE * dot(r, r).sqrt();
        precondition(r, z);
        d.copy_from_slice(z);
        let mut rz = dot(r, z);
        self.iterations = 0;
        while self.iterations < MAX_ITERATIONS {
            self.iterations += 1;
            multiply((col_ptr, row_idx, values), d, q);
            let curvature = dot(d, q);
            if curvature.is_nan() || curvature <= 0.0 {
                return None;
            }
            let alpha = rz / curvature;
            for j in 0..dim {
                step[j] += alpha * d[j];
                r[j] -= alpha * q[j];
            }
            let left = dot(r, r).sqrt();
            if left.is_nan() || left <= target {
                break;
            }
            precondition(r, z);
            let next = dot(r, z);
            let beta = next / rz;
            rz = next;
            for (d, z) in d.iter_mut().zip(z.iter()) {
                *d = z + beta * *d;
            }
        }
        Some(())
    }

    /// Factorises the preconditioner at λ (in f32): the kept values plus λ R_bᵀ D_b R_b on each diagonal
    /// block.
    fn factorise(&mut self, lambda: f64, scaling: &[f64]) -> Option<()> {
        for (rounded, v) in self.damped_f32.iter_mut().zip(&self.values) {
            *rounded = *v as f32;
        }
        for b in 0..self.frames.len() {
            let d = Matrix3::from_diagonal(&Vec3::from_column_slice(&scaling[3 * b..3 * b + 3])) * lambda;
            for (entry, v) in self.rotated(b, &d) {
                self.damped_f32[entry] = (self.values[entry] + v) as f32; // summed in f64, then rounded
            }
        }
        let dim = 3 * self.frames.len();
        let pattern = SymbolicSparseColMatRef::new_checked(dim, dim, &self.col_ptr, None, &self.row_idx);
        self.symbolic
            .factorize_numeric_llt(
                &mut self.factor,
                SparseColMatRef::new(pattern, &self.damped_f32),
                Side::Upper,
                LltRegularization::default(),
                Par::Seq,
                MemStack::new(&mut self.stack),
                Spec::default(),
            )
            .ok()
            .map(|_| ())
    }
}

/// An orthonormal frame whose first column is `normal` normalised (the camera's axis where it vanishes).
fn frame(normal: &Vec3) -> Matrix3<f64> {
    let n = normal.try_normalize(0.0).unwrap_or_else(Vec3::z);
    // The axis least aligned with n, made orthogonal to it.
    let axis = if n.x.abs() <= n.y.abs() && n.x.abs() <= n.z.abs() {
        Vec3::x()
    } else if n.y.abs() <= n.z.abs() {
        Vec3::y()
    } else {
        Vec3::z()
    };
    let t = n.cross(&axis).normalize();
    Matrix3::from_columns(&[n, t, n.cross(&t)])
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// y = A v, A symmetric, stored as its upper triangle by columns.
fn multiply((col_ptr, row_idx, values): (&[usize], &[usize], &[f64]), v: &[f64], y: &mut [f64]) {
    y.fill(0.0);
    for j in 0..v.len() {
        let mut sum = 0.0;
        for k in col_ptr[j]..col_ptr[j + 1] {
            let (r, h) = (row_idx[k], values[k]);
            if r == j {
                sum += h * v[j];
            } else {
                y[r] += h * v[j];
                sum += h * v[r];
            }
        }
        y[j] += sum;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::normal::Normal;
    use crate::refine::problem::Problem;
    use crate::refine::solver::Solver;
    use crate::refine::{PixelScale, RefineParams, Refiner};
    use crate::template::Template;
    use crate::tracker::{KnownPoints, Observations};

    /// Rays through the particles of `shape`, each pixel moved by a deterministic pseudo-random offset
    /// of up to `px` pixels (f = 600 px).
    fn observe(shape: &[Vec3], px: f64) -> Observations {
        let rays: Vec<Vec3> = shape
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let (du, dv) = ((i as f64 * 12.9898).sin() * px, (i as f64 * 78.233).sin() * px);
                Vec3::new(p.x / p.z + du / 600.0, p.y / p.z + dv / 600.0, 1.0).normalize()
            })
            .collect();
        Observations::new((0..shape.len()).collect(), &rays, shape.len()).unwrap()
    }

    fn bend(template: &Template, kappa: f64) -> Vec<Vec3> {
        let r = 1.0 / kappa;
        template.rest().iter().map(|p| Vec3::new(r * (p.x / r).sin(), p.y, r * (1.0 - (p.x / r).cos()) + 0.5)).collect()
    }

    #[test]
    fn on_a_plane_the_preconditioner_is_the_model_and_one_iteration_gives_the_factorised_step_to_f32_rounding() {
        // Where every normal is the same, the prior's Hessian has no tangential part in the
        // particles' frames: M = H + λD and the first conjugate-gradient iterate is the step, to the
        // rounding of M's f32 factor (3.6e-5 of the step when written; 1e-9 with an f64 factor).
        let template = Template::grid(36, 36, 0.297, 0.210, 1.0).unwrap();
        let flat: Vec<Vec3> = template.rest().iter().map(|p| Vec3::new(p.x, p.y, 0.5)).collect();
        let obs = observe(&flat, 1.0);
        let refiner =
            Refiner::new(&template, PixelScale::new(600.0, 600.0, 0.0).unwrap(), RefineParams::default()).unwrap();
        let steps: Vec<Vec<f64>> = [false, true]
            .into_iter()
            .map(|split| {
                let normal =
                    Normal::build(template.len(), &refiner.edges, &refiner.stencils, &[], Some(split)).unwrap();
                assert_eq!(normal.split.is_some(), split);
                let mut solver = Solver { normal, problem: Problem::new(&refiner, &obs, &flat) };
                solver.linearise(&flat);
                assert!(solver.solve(1e-6, true).is_some());
                if let Some(split) = &solver.normal.split {
                    assert_eq!(split.iterations, 1);
                }
                solver.normal.step.clone()
            })
            .collect();
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let difference: Vec<f64> = steps[0].iter().zip(&steps[1]).map(|(a, b)| a - b).collect();
        assert!(norm(&steps[0]) > 0.0);
        assert!(norm(&difference) < 2e-4 * norm(&steps[0]), "relative {:e}", norm(&difference) / norm(&steps[0]));
    }

    /// The fits of the factorised and the conjugate-gradient solvers from `start` at stopping tolerance
    /// `tolerance`, and their steps.
    fn both_fits(
        template: &Template,
        start: &[Vec3],
        obs: &Observations,
        known: &KnownPoints,
        tolerance: f64,
    ) -> [(Vec<Vec3>, usize); 2] {
        [false, true].map(|split| {
            let scale = PixelScale::new(600.0, 600.0, 0.0).unwrap();
            let params = RefineParams { tolerance, max_iters: 1000, ..RefineParams::default() };
            let mut refiner = Refiner::new(template, scale, params).unwrap().forcing_split(split);
            let mut shape = start.to_vec();
            let outcome = refiner.refine(&mut shape, obs, known).unwrap();
            assert!(outcome.converged(), "split {split}: {outcome:?}");
            (shape, outcome.iterations)
        })
    }

    fn farthest(a: &[Vec3], b: &[Vec3]) -> f64 {
        a.iter().zip(b).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max)
    }

    #[test]
    fn on_a_bent_sheet_conjugate_gradients_end_where_the_factorised_steps_do() {
        // 1,225 particles on a cylinder (1/r = 5 /m, 0.5 m away), pixels up to 1 px off, from the true
        // shape; once with every particle seen, once with a quarter of the sheet unseen and its four corners
        // known (gripped). Run to a tight tolerance the two solvers end at the same minimum of E (1 / 8 nm
        // apart when this was written); at the default one each stops short of it by the stopping rule
        // (the factorised fit 0.6 / 40 µm from it), and the two fits are no farther apart than that
        // (35 nm / 13 µm), in as many steps or fewer (13 / 13, 19 / 18).
        let template = Template::grid(35, 35, 0.297, 0.210, 1.0).unwrap();
        let truth = bend(&template, 5.0);
        let all = observe(&truth, 1.0);
        let (x_min, x_max) = truth.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p.x), hi.max(p.x)));
        let seen: Vec<usize> = (0..truth.len()).filter(|&i| truth[i].x < x_min + 0.75 * (x_max - x_min)).collect();
        let rays: Vec<Vec3> = seen.iter().map(|&i| all.rays()[i]).collect();
        let partial = Observations::new(seen, &rays, truth.len()).unwrap();
        let corners = vec![0, 34, 35 * 34, 35 * 35 - 1];
        let known =
            KnownPoints::new(corners.clone(), corners.iter().map(|&i| truth[i]).collect(), truth.len()).unwrap();
        for (obs, known) in [(&all, KnownPoints::default()), (&partial, known)] {
            let [(tight, _), (tight_split, _)] = both_fits(&template, &truth, obs, &known, 1e-12);
            assert!(farthest(&tight, &tight_split) < 1e-7, "minima {} m apart", farthest(&tight, &tight_split));
            let [(fit, steps), (fit_split, steps_split)] =
                both_fits(&template, &truth, obs, &known, RefineParams::default().tolerance);
            let (apart, short) = (farthest(&fit, &fit_split), farthest(&fit, &tight));
            assert!(farthest(&fit, &truth) > 1e-4, "the fit moved {} m from the truth", farthest(&fit, &truth));
            assert!(apart <= short, "fits {apart} m apart, the factorised one {short} m from the minimum");
            assert!(steps_split <= steps + 2, "steps {steps} (factorised) / {steps_split} (conjugate gradients)");
        }
    }
}
