//! Maximum-likelihood refinement of an inferred shape (after Particle-SfT).
//!
//! Particle-SfT puts every visible particle exactly on its line of sight and
//! needs a bending prior (B-constraints with flat rest distances) to hold the
//! sheet together; that prior flattens a bent sheet. This stage removes it:
//! starting from the PBD shape x⁰ it minimises, over the positions of every
//! particle that is not known,
//!
//! ```text
//! E(x) = ½ Σ_{i visible} ρ(|r_i(x)|²) + ½ Σ_{ij ∈ A} κ² (|x_i - x_j| - c_ij)² + ½ Σ_{i interior} μ² |(L x)_i|²
//! r_i(x) = W (π(x_i) - m_i),   π(x) = (x/z, y/z),   W = [[f_x, s], [0, f_y]]
//! ```
//!
//! The last term is a small bending energy (μ = b f̄ / z̄, b = [`RefineParams::bending`]):
//! L is the cotangent Laplacian of the rest mesh at interior particles, whose
//! weights an isometry keeps, so |(L x)_i|² ≈ (2 H_i A_i)², mean curvature
//! squared (Bergou et al. 2006). Unlike the B-constraints it does not hold
//! flat distances, but it is still a prior that pulls toward flat, so it is
//! off by default (b = 0: the pure maximum-likelihood fit). The template is
//! taken as flat for this term.
//!
//! r_i is the reprojection error in pixels (m_i the undistorted normalised
//! image point of the match, W the upper 2 x 2 of K), so with ρ(s) = s the
//! first sum is the negative log-likelihood under i.i.d. Gaussian pixel
//! noise. The second sum keeps the template's isometry: every A-constraint
//! (mesh edge) is held at c_ij, the chord that an isometric bend leaves of its
//! rest length l_ij (c_ij = 2 sin(κ_ij l_ij / 2) / κ_ij, κ_ij the normal
//! curvature along the edge estimated from the current shape; module `chord`:
//! holding l_ij instead biases a bent A4 sheet by 0.2 mm), as a stiff penalty of weight
//! κ = k · f̄ / z̄ (pixels per metre: an edge stretched by δ costs as much as a
//! reprojection error of k·δ at the mean depth z̄ of the start, f̄ = (f_x + f_y)/2,
//! k = [`RefineParams::stiffness`]). There is no B-term: bending is free.
//! Known (gripped) particles are fixed and are not unknowns.
//!
//! **Parameterisation.** Free 3D positions (3 unknowns per particle that is
//! not known): a visible particle may leave its line of sight, which is what
//! makes the fit a likelihood fit rather than Particle-SfT's hard reprojection.
//! (One depth per visible particle would be 3 x fewer unknowns but would hold
//! each particle on its noisy ray: not the maximum-likelihood fit.)
//!
//! **Robust loss.** ρ is the Cauchy loss ρ(s) = c² ln(1 + s/c²) (default,
//! c = [`RobustLoss::Cauchy`]'s scale in pixels) or Huber's
//! (ρ(s) = s for s ≤ c², 2c√s - c² beyond), so that a wrong match pulls with
//! a bounded (Huber) or vanishing (Cauchy) force instead of a linear one.
//!
//! **Solver.** Levenberg-Marquardt on iteratively re-weighted Gauss-Newton
//! normal equations: with weights w_i = ρ'(|r_i|²) at the current x,
//!
//! ```text
//! (H + λ D) δ = -g,   H = Σ w_i J_iᵀJ_i + Σ κ² H_ij,   g = Σ w_i J_iᵀ r_i + Σ κ² J_ijᵀ e_ij,
//! H_ij = u uᵀ + (e_ij / |d|) (I - u uᵀ)  (± on the blocks of i and j),  d = x_i - x_j, u = d/|d|, e_ij = |d| - c_ij,
//! ```
//!
//! D = diag(H) (floored), J the 2 x 3 / 1 x 6 Jacobians. H_ij is the exact
//! Hessian of the edge term, not its Gauss-Newton part u uᵀ: where the sheet
//! faces the camera a depth change alters the edge lengths only to second
//! order, so along the lines of sight the term e_ij/|d| (I - u uᵀ) is most of
//! the curvature, and without it LM crawled (and stopped short: 0.6 mm off on
//! the A4 test sheet). It makes H indefinite where edges are compressed; a
//! factorisation that fails is then a rejected step (λ grows). The c_ij are
//! updated after each accepted step and held within it. H is sparse (a 3 x 3
//! block per particle and per mesh edge); it is factorised by the `faer`
//! crate's sparse supernodal Cholesky (LLᵀ) with an AMD ordering computed once per set of
//! unknowns, then only the numeric factorisation is redone per iteration into
//! pre-allocated storage: the loop does not allocate. A step is accepted when
//! it lowers E and keeps every visible particle in front of the camera;
//! λ starts at 1 and follows Nielsen's rule (λ ← λ·max(⅓, 1 - (2ϱ - 1)³) on success, λ ← λν,
//! ν ← 2ν on failure, ϱ the ratio of actual to predicted decrease).
//!
//! **Stopping rule.** Converged when the predicted decrease of the Gauss-Newton
//! model, ½ δᵀ(λDδ - g), or the actual decrease of an accepted step falls
//! below `tolerance · E`. Not converged when `max_iters` steps are tried first,
//! when no step lowers E for λ up to 10¹⁶, or when a factorisation fails: then
//! the input shape is kept and the reason reported ([`NotConverged`]), so the
//! result is never worse than its input.
//!
//! **What it can reach.** Under Gaussian pixel noise σ the fit is at best
//! unbiased with the Cramér-Rao covariance σ² N (Nᵀ Aᵀ A N)⁻¹ Nᵀ, A the
//! Jacobian of the pixels and N a basis of the first-order isometric motions
//! (the null space of the edge-length Jacobian). For the A4 10 x 8 sheet on a
//! cylinder 1/r = ±5 /m at 0.5 m (f = 600 px) and σ = 1 px that is an RMSE of
//! 1.5 / 1.8 mm, mostly depth along the lines of sight and 30-40 % rigid
//! motion (benches/refine_crb.py); the worst of 10 noise draws then has a
//! median of 2.0 / 2.3 mm. A smaller error under noise needs a prior (such as
//! b > 0 or Particle-SfT's bending constraints), which biases bent shapes.
//! The fit is 12-25 % above the bound because the penalty is soft (k = 30):
//! edge stretch absorbs noise, so on seeds 0-9 the fit from Particle-SfT ends
//! at a lower E (40-57) than the one from the truth, and below the ½(160 - 35)
//! ≈ 62 expected of the constrained fit, yet farther from the truth. Stiffer k
//! makes LM run out of steps; an augmented-Lagrangian (multiplier) loop over
//! this penalty would reach the hard isometry, but a template with noisy edge
//! lengths (the Kinect one) then fits worse (k = 300: 3.77 mm against 3.69).

use nalgebra::Vector2;

use crate::error::{Error, Result};
use crate::template::{project_on_best_fit_plane, Template, Vec3};
use crate::tracker::{KnownPoints, Observations, StopCheck, TrackOutcome, Tracker, TrackerParams};

mod chord;
mod normal;
mod params;
mod problem;
mod screen;
mod solver;
mod stencil;
use chord::Chords;
use normal::Normal;
pub use params::{NotConverged, PixelScale, RefineOutcome, RefineParams, RobustLoss};
use problem::Problem;
pub use screen::{Screen, MIN_THRESHOLD_PX, RELATIVE_THRESHOLD};
use solver::Solver;
use stencil::Stencil;

/// Rays closer than this (sine of the angle) count as one line of sight.
const SAME_RAY_SIN: f64 = 1e-9;

/// The refinement stage of one template: its mesh edges and the camera's pixel scale.
#[derive(Debug)]
pub struct Refiner {
    edges: Vec<[usize; 2]>,
    rest_lengths: Vec<f64>,
    n: usize,
    scale: PixelScale,
    params: RefineParams,
    screen: Screen,
    stencils: Vec<Stencil>,
    chords: Chords,
    /// The sparse structure of the last call, reused while the known ids repeat.
    cache: Option<(Vec<usize>, Normal)>,
}

impl Refiner {
    /// A refiner over the A-constraints (mesh edges) of the template.
    pub fn new(template: &Template, scale: PixelScale, params: RefineParams) -> Result<Self> {
        params.validate()?;
        let rest = template.rest();
        let edges = template.edges_a().to_vec();
        let rest_lengths = edges.iter().map(|&[i, j]| (rest[i] - rest[j]).norm()).collect();
        let flat = project_on_best_fit_plane(rest);
        let chords = Chords::new(&flat, rest, &edges);
        let screen = Screen::new(rest.len(), &edges, flat);
        let stencils = if params.bending > 0.0 { Stencil::cotangent(template) } else { Vec::new() };
        Ok(Self { edges, rest_lengths, n: rest.len(), scale, params, screen, stencils, chords, cache: None })
    }

    /// The parameters.
    pub fn params(&self) -> RefineParams {
        self.params
    }

    /// Refines `shape` in place (see the module docs). On convergence `shape`
    /// holds the refined shape; otherwise it is left as it was and the
    /// outcome says why.
    pub fn refine(&mut self, shape: &mut [Vec3], obs: &Observations, known: &KnownPoints) -> Result<RefineOutcome> {
        if shape.len() != self.n {
            return Err(Error::ShapeMismatch { what: "shape", expected: self.n, got: shape.len() });
        }
        check_determined(obs, known)?;
        let mut known_ids = known.ids().to_vec();
        known_ids.sort_unstable();
        let normal = match self.cache.take() {
            Some((ids, normal)) if ids == known_ids => normal,
            _ => Normal::new(self.n, &self.edges, &self.stencils, &known_ids)?,
        };
        let mut solver = Solver { normal, problem: Problem::new(self, obs, shape) };
        let failure = solver.minimise(shape, self.params);
        let Solver { normal, problem } = solver;
        let cost_after = problem.cost(shape);
        let residuals_px = problem.residuals_px(shape);
        let max_strain = problem.max_strain(shape);
        let outcome = RefineOutcome {
            iterations: problem.iterations,
            failure,
            cost_before: problem.cost_before,
            cost_after,
            residuals_px,
            max_strain,
            screened_out: 0,
        };
        self.cache = Some((known_ids, normal));
        Ok(outcome)
    }
}

/// Refuses fewer than 3 visible or known particles and particles all on one line of sight.
fn check_determined(obs: &Observations, known: &KnownPoints) -> Result<()> {
    let mut ids: Vec<usize> = obs.ids().iter().chain(known.ids()).copied().collect();
    ids.sort_unstable();
    ids.dedup();
    if ids.len() < 3 {
        return Err(Error::TooFewForRefinement { visible: obs.len(), known: known.len() });
    }
    // Every visible ray and every known point's direction from the camera centre.
    let directions = obs.rays().iter().copied().chain(known.points().iter().filter_map(|p| {
        let norm = p.norm();
        (norm > 0.0).then(|| p / norm)
    }));
    let mut first: Option<Vec3> = None;
    let mut spread = false;
    for d in directions {
        match first {
            None => first = Some(d),
            Some(f) => spread |= f.cross(&d).norm() > SAME_RAY_SIN,
        }
    }
    if spread {
        Ok(())
    } else {
        Err(Error::OneLineOfSight { particles: ids.len() })
    }
}
/// From-scratch inference with refinement: the matches that the [`Screen`]
/// flags are left out of the Particle-SfT start (when at least 3 visible or
/// known particles remain), then every match enters the refinement, where
/// the robust loss weighs them.
pub fn infer_refined(
    tracker: &mut Tracker,
    refiner: &mut Refiner,
    obs: &Observations,
    known: &KnownPoints,
    params: &TrackerParams,
    stop: StopCheck<'_>,
) -> Result<(TrackOutcome, RefineOutcome)> {
    check_determined(obs, known)?;
    let w = refiner.scale.matrix();
    let pixels: Vec<Vector2<f64>> = obs.rays().iter().map(|l| w * Vector2::new(l.x / l.z, l.y / l.z)).collect();
    let inlier = refiner.screen.inliers(obs.ids(), &pixels);
    let screened_out = inlier.iter().filter(|&&keep| !keep).count();
    let kept = || obs.ids().iter().zip(obs.rays()).zip(&inlier).filter(|(_, &keep)| keep).map(|(pair, _)| pair);
    let subset =
        Observations::new(kept().map(|(&i, _)| i).collect(), &kept().map(|(_, &l)| l).collect::<Vec<_>>(), refiner.n)?;
    let start_obs = if screened_out > 0 && check_determined(&subset, known).is_ok() { &subset } else { obs };
    let outcome = tracker.infer_from_scratch_with_stop(start_obs, known, params, stop)?;
    let mut refined = refine_tracked(tracker, refiner, obs, known)?;
    refined.screened_out = if std::ptr::eq(start_obs, obs) { 0 } else { screened_out };
    Ok((outcome, refined))
}

/// Refines the tracker's stored shape (the result of its last call) and
/// stores the refined shape when the refinement converged.
pub fn refine_tracked(
    tracker: &mut Tracker,
    refiner: &mut Refiner,
    obs: &Observations,
    known: &KnownPoints,
) -> Result<RefineOutcome> {
    let mut shape = tracker.shape().to_vec();
    let outcome = refiner.refine(&mut shape, obs, known)?;
    if outcome.converged() {
        tracker.reset(&shape)?;
    }
    Ok(outcome)
}
