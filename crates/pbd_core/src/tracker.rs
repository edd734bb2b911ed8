//! Shape tracking, Algorithm 1 (improved Particle-SfT), and the from-scratch
//! inference of the first frame.

use std::sync::atomic::{AtomicU64, Ordering};

use crate::constraints::Constraints;
use crate::error::{check_finite, check_ids, Error, Result};
use crate::init::max_depth_start;
use crate::pace::Pacer;
use crate::packed::{pack, unpack, Packed};
use crate::parallel::{self, Halt, SharedParticles, Team};
use crate::template::{Template, Vec3};

/// Parameters of Algorithm 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    /// maxIters: iteration budget per frame.
    pub max_iters: usize,
    /// solverIters: passes of the deformation constraints per iteration.
    pub solver_iters: usize,
    /// ε: stop when RMS(v) ≤ ε (metres).
    pub eps_m: f64,
    /// μ in [0, 1): damping of the particle velocities.
    pub damping: f64,
}

impl Default for TrackerParams {
    /// The paper's values (section IV-A).
    fn default() -> Self {
        Self { max_iters: 2000, solver_iters: 2, eps_m: 1e-5, damping: 0.2 }
    }
}

impl TrackerParams {
    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_ITERS).contains(&self.max_iters) {
            let value = self.max_iters as f64;
            return Err(Error::OutOfRange { name: "max_iters", value, range: "1 ..= 10,000,000" });
        }
        if !(1..=MAX_SOLVER_ITERS).contains(&self.solver_iters) {
            let value = self.solver_iters as f64;
            return Err(Error::OutOfRange { name: "solver_iters", value, range: "1 ..= 10,000" });
        }
        if !(self.eps_m.is_finite() && self.eps_m >= 0.0) {
            return Err(Error::OutOfRange { name: "eps", value: self.eps_m, range: "finite, >= 0 m" });
        }
        if !(0.0..1.0).contains(&self.damping) {
            return Err(Error::OutOfRange { name: "damping", value: self.damping, range: "[0, 1)" });
        }
        Ok(())
    }
}

/// The image evidence of one frame: visible particles and their unit lines of sight.
#[derive(Debug, Clone, Default)]
pub struct Observations {
    ids: Vec<usize>,
    rays: Vec<Vec3>,
}

impl Observations {
    /// Validates ids (in range, unique) and rays (finite, non-zero, in front of
    /// the camera: z > 0) and normalises the rays.
    pub fn new(ids: Vec<usize>, rays: &[Vec3], n_particles: usize) -> Result<Self> {
        if ids.len() != rays.len() {
            return Err(Error::ShapeMismatch { what: "lines of sight", expected: ids.len(), got: rays.len() });
        }
        check_ids("visible ids", &ids, n_particles)?;
        check_finite("lines of sight", rays.iter().flat_map(|r| r.iter().copied()))?;
        let mut unit = Vec::with_capacity(rays.len());
        for (index, r) in rays.iter().enumerate() {
            // Scaled by the largest component first, so that huge (finite) directions do not overflow.
            let largest = r.amax();
            if largest < f64::MIN_POSITIVE {
                return Err(Error::BadRay { index, reason: "zero-length direction" });
            }
            if r.z <= 0.0 {
                return Err(Error::BadRay { index, reason: "points behind the camera (z <= 0)" });
            }
            let scaled = r / largest;
            unit.push(scaled / scaled.norm());
        }
        Ok(Self { ids, rays: unit })
    }

    /// Visible particle ids.
    pub fn ids(&self) -> &[usize] {
        &self.ids
    }

    /// Unit lines of sight, camera frame.
    pub fn rays(&self) -> &[Vec3] {
        &self.rays
    }

    /// Number of visible particles.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// True when no particle is visible.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }
}

/// Particles whose positions are known (held by grippers), camera frame, metres.
#[derive(Debug, Clone, Default)]
pub struct KnownPoints {
    ids: Vec<usize>,
    points: Vec<Vec3>,
}

impl KnownPoints {
    /// Validates ids (in range, unique) and points (finite).
    pub fn new(ids: Vec<usize>, points: Vec<Vec3>, n_particles: usize) -> Result<Self> {
        if ids.len() != points.len() {
            return Err(Error::ShapeMismatch { what: "known points", expected: ids.len(), got: points.len() });
        }
        check_ids("known_ids", &ids, n_particles)?;
        check_finite("known points", points.iter().flat_map(|p| p.iter().copied()))?;
        Ok(Self { ids, points })
    }

    /// Known particle ids.
    pub fn ids(&self) -> &[usize] {
        &self.ids
    }

    /// Their positions.
    pub fn points(&self) -> &[Vec3] {
        &self.points
    }

    /// Number of known particles.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// True when none is known.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Pins the known particles in `range` (Alg. 1 l.7); `x` holds the particles of `range`.
    fn pin_range(&self, x: &mut [Packed], range: std::ops::Range<usize>) {
        for (&i, p) in self.ids.iter().zip(&self.points).filter(|(i, _)| range.contains(i)) {
            x[i - range.start] = Packed::new(p);
        }
    }
}

/// Asked by a long call between iterations whether to stop (for example the
/// Python binding's Ctrl-C check). Called on the calling thread only.
pub type StopCheck<'a> = &'a (dyn Fn() -> bool + Sync);

/// A [`StopCheck`] that never stops.
pub const NEVER_STOP: StopCheck<'static> = &|| false;

/// The largest `max_iters` accepted (a budget beyond it is a mistake; a long
/// call can be stopped anyway, see [`StopCheck`]).
pub const MAX_ITERS: usize = 10_000_000;
/// The largest `solver_iters` accepted.
pub const MAX_SOLVER_ITERS: usize = 10_000;

/// β of the B-constraints during from-scratch inference. B-constraints keep
/// the flat rest distances of second-order neighbours, which shrink under an
/// isometric bend, so a stiff prior biases a bent sheet toward a flatter,
/// deeper shape; a weak one lets pixel noise crumple it. 0.4 balances the two
/// (measured on cylinder bends with 0-1 px noise and on the Kinect paper
/// sequence; see the README).
pub const DEFAULT_INIT_BENDING: f64 = 0.4;

/// How well a shape explains the image and the template: the sum of squared
/// distances of the visible particles to their lines of sight plus the sum of
/// squared violations of the A-constraints (metres squared).
pub fn fit_cost(shape: &[Vec3], obs: &Observations, constraints: &Constraints) -> f64 {
    let off_ray: f64 =
        obs.ids.iter().zip(&obs.rays).map(|(&i, l)| (shape[i] - l * l.dot(&shape[i])).norm_squared()).sum();
    let stretch: f64 = (0..constraints.len())
        .filter(|&k| constraints.strength(k) >= 1.0)
        .map(|k| {
            let [i, j] = constraints.pair(k);
            ((shape[i] - shape[j]).norm() - constraints.rest_length(k)).powi(2)
        })
        .sum();
    off_ray + stretch
}

/// Reflects a shape through its least-squares plane: the same outline with
/// the opposite buckle.
fn mirror_through_best_plane(shape: &[Vec3]) -> Vec<Vec3> {
    let centroid = shape.iter().sum::<Vec3>() / shape.len() as f64;
    let scatter: nalgebra::Matrix3<f64> = shape.iter().map(|p| (p - centroid) * (p - centroid).transpose()).sum();
    let eig = scatter.symmetric_eigen();
    let normal: Vec3 = eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned();
    shape.iter().map(|p| p - normal * (2.0 * (p - centroid).dot(&normal))).collect()
}

/// What one call of the tracker did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackOutcome {
    /// Iterations used.
    pub iterations: usize,
    /// RMS(v) of the last iteration, metres.
    pub residual_m: f64,
    /// RMS(v) ≤ ε was reached within maxIters.
    pub converged: bool,
    /// The shape was behind the camera and was mirrored through the centre (Alg. 1 l.13-14).
    pub flipped: bool,
}

/// Algorithm 1 with its workspace: the current shape, x̂ and v are
/// allocated once, so a tracking call does not allocate.
#[derive(Debug, Clone)]
pub struct Tracker {
    constraints: Constraints,
    init_constraints: Constraints,
    rest: Vec<Vec3>,
    params: TrackerParams,
    work: Workspace,
}

/// The particle state of Algorithm 1: x, x̂ and v.
#[derive(Debug, Clone)]
struct Workspace {
    /// The stored shape before the current call, put back if the call diverges.
    backup: Vec<Vec3>,
    /// The stored shape; the loop runs on its packed copy `x`.
    shape: Vec<Vec3>,
    /// x, x̂ and v of Algorithm 1 as packed particles (see [`crate::packed`]).
    x: Vec<Packed>,
    predicted: Vec<Packed>,
    velocity: Vec<Packed>,
    /// How the loop's team has been keeping pace (see [`crate::pace`]).
    pacer: Pacer,
}

impl Tracker {
    /// A tracker for the template, starting from its rest shape.
    pub fn new(template: &Template, params: TrackerParams) -> Result<Self> {
        Self::new_with_stop(template, params, NEVER_STOP)
    }

    /// [`Self::new`] that asks `stop` now and then and returns
    /// [`Error::Interrupted`] when it says yes (the colouring of a
    /// million-particle template takes seconds).
    pub fn new_with_stop(template: &Template, params: TrackerParams, stop: StopCheck<'_>) -> Result<Self> {
        Self::with_init_bending_with_stop(template, params, DEFAULT_INIT_BENDING, stop)
    }

    /// [`Self::new_with_stop`] then [`Self::set_init_bending_with_stop`],
    /// without colouring the default β's constraints only to replace them,
    /// and with one colouring in all when `init_bending` is the template's β.
    pub fn with_init_bending_with_stop(
        template: &Template,
        params: TrackerParams,
        init_bending: f64,
        stop: StopCheck<'_>,
    ) -> Result<Self> {
        params.validate()?;
        let n = template.len();
        let init = template.with_bending(init_bending)?;
        let constraints = Constraints::from_template_with_stop(template, stop)?;
        let init_constraints = if init_bending.to_bits() == template.bending().to_bits() {
            constraints.clone()
        } else {
            Constraints::from_template_with_stop(&init, stop)?
        };
        Ok(Self {
            constraints,
            init_constraints,
            rest: template.rest().to_vec(),
            params,
            work: Workspace {
                backup: template.rest().to_vec(),
                shape: template.rest().to_vec(),
                x: vec![Packed::default(); n],
                predicted: vec![Packed::default(); n],
                velocity: vec![Packed::default(); n],
                pacer: Pacer::default(),
            },
        })
    }

    /// Sets β of the from-scratch inference (see [`DEFAULT_INIT_BENDING`]).
    pub fn set_init_bending(&mut self, template: &Template, bending: f64) -> Result<()> {
        self.set_init_bending_with_stop(template, bending, NEVER_STOP)
    }

    /// [`Self::set_init_bending`] that can be stopped as [`Self::new_with_stop`]
    /// (the tracker is unchanged then).
    pub fn set_init_bending_with_stop(&mut self, template: &Template, bending: f64, stop: StopCheck<'_>) -> Result<()> {
        self.init_constraints = Constraints::from_template_with_stop(&template.with_bending(bending)?, stop)?;
        Ok(())
    }

    /// The current (last tracked) shape.
    pub fn shape(&self) -> &[Vec3] {
        &self.work.shape
    }

    /// The parameters.
    pub fn params(&self) -> TrackerParams {
        self.params
    }

    /// The coloured constraints.
    pub fn constraints(&self) -> &Constraints {
        &self.constraints
    }

    /// Replaces the stored shape (the warm start of the next frame).
    pub fn reset(&mut self, shape: &[Vec3]) -> Result<()> {
        let n = self.rest.len();
        if shape.len() != n {
            return Err(Error::ShapeMismatch { what: "shape", expected: n, got: shape.len() });
        }
        check_finite("shape", shape.iter().flat_map(|p| p.iter().copied()))?;
        self.work.shape.copy_from_slice(shape);
        Ok(())
    }

    /// Algorithm 1: warm-started from the stored shape, pulled onto the lines
    /// of sight, held to the template and pinned at the known particles.
    pub fn track(&mut self, obs: &Observations, known: &KnownPoints) -> Result<TrackOutcome> {
        self.track_with_stop(obs, known, NEVER_STOP)
    }

    /// [`Self::track`] that asks `stop` after every iteration whether to give
    /// up; when it says yes, the stored shape is left as it was and
    /// [`Error::Interrupted`] is returned.
    pub fn track_with_stop(
        &mut self,
        obs: &Observations,
        known: &KnownPoints,
        stop: StopCheck<'_>,
    ) -> Result<TrackOutcome> {
        self.check_sizes(obs, known)?;
        let p = self.params;
        self.work.backup.copy_from_slice(&self.work.shape);
        let outcome = self.work.iterate(&self.constraints, obs, known, &p, stop, Run::FRESH);
        self.work.finite_or_restore(outcome)
    }

    /// Standard Particle-SfT for the first frame, with no previous shape:
    /// starts from the maximum-depth shape (see [`crate::init`]) and from its
    /// mirror image through its best-fit plane (the other buckle of a sheet
    /// whose ends are held), keeps the result that best fits the lines of
    /// sight and the template ([`fit_cost`]), and runs the
    /// iterations of Algorithm 1 under `params` (typically a larger budget
    /// and a smaller ε than per-frame tracking).
    pub fn infer_from_scratch(
        &mut self,
        obs: &Observations,
        known: &KnownPoints,
        params: &TrackerParams,
    ) -> Result<TrackOutcome> {
        self.infer_from_scratch_with_stop(obs, known, params, NEVER_STOP)
    }

    /// [`Self::infer_from_scratch`] that can be stopped as in [`Self::track_with_stop`].
    pub fn infer_from_scratch_with_stop(
        &mut self,
        obs: &Observations,
        known: &KnownPoints,
        params: &TrackerParams,
        stop: StopCheck<'_>,
    ) -> Result<TrackOutcome> {
        params.validate()?;
        self.check_sizes(obs, known)?;
        let start = max_depth_start(&self.rest, obs, known)?;
        self.work.backup.copy_from_slice(&self.work.shape);
        let mirrored = mirror_through_best_plane(&start);
        self.work.shape.copy_from_slice(&start);
        let first = self.work.iterate(&self.init_constraints, obs, known, params, stop, Run::FRESH);
        let first = match first {
            Ok(o) => (self.cost(obs), o, self.work.shape.clone()),
            Err(e) => return self.work.restore(e),
        };
        self.work.shape.copy_from_slice(&mirrored);
        let second = match self.run_mirror(obs, known, params, stop, first.0) {
            Ok(o) => (self.cost(obs), o),
            Err(e) => return self.work.restore(e),
        };
        if second.0 >= first.0 {
            self.work.shape.copy_from_slice(&first.2); // ties go to the maximum-depth start
            return self.work.finite_or_restore(Ok(first.1));
        }
        self.work.finite_or_restore(Ok(second.1))
    }

    /// [`fit_cost`] of the stored shape, infinity when it is not finite.
    fn cost(&self, obs: &Observations) -> f64 {
        let cost = fit_cost(&self.work.shape, obs, &self.constraints);
        if cost.is_finite() {
            cost
        } else {
            f64::INFINITY
        }
    }

    /// Runs the mirrored start in doubling chunks (64, 128, ... iterations;
    /// resumed exactly, as one run) and gives up on it as soon as it has not
    /// converged and fits worse than the maximum-depth start's result
    /// (`to_beat`): the mirrored buckle is the rare winner, and running it
    /// to the whole budget cost 99 % of the time of a 10,000-particle
    /// inference. Where it wins, it fits better at every check on the way.
    fn run_mirror(
        &mut self,
        obs: &Observations,
        known: &KnownPoints,
        params: &TrackerParams,
        stop: StopCheck<'_>,
        to_beat: f64,
    ) -> Result<TrackOutcome> {
        let (mut used, mut chunk) = (0, 64);
        loop {
            let budget = TrackerParams { max_iters: chunk.min(params.max_iters - used), ..*params };
            let last = used + budget.max_iters == params.max_iters;
            let mode = Run { resume: used > 0, finish: false };
            let out = self.work.iterate(&self.init_constraints, obs, known, &budget, stop, mode)?;
            used += out.iterations;
            if out.converged || last || self.cost(obs) > to_beat {
                let flipped = known.is_empty() && self.work.flip_if_behind();
                return Ok(TrackOutcome { iterations: used, flipped, ..out });
            }
            chunk *= 2;
        }
    }

    fn check_sizes(&self, obs: &Observations, known: &KnownPoints) -> Result<()> {
        let n = self.rest.len();
        let too_big = obs.ids.iter().chain(&known.ids).find(|&&i| i >= n);
        match too_big {
            Some(&id) => Err(Error::IdOutOfRange { what: "particle ids", id: id as i64, n }),
            None => Ok(()),
        }
    }
}

impl Workspace {
    /// `outcome` when it is a finite shape; otherwise the previous shape is
    /// restored and the divergence (or the interruption) reported.
    fn finite_or_restore(&mut self, outcome: Result<TrackOutcome>) -> Result<TrackOutcome> {
        match outcome {
            Ok(o) if self.shape.iter().all(|p| p.iter().all(|v| v.is_finite())) => Ok(o),
            Ok(o) => self.restore(Error::Diverged { iterations: o.iterations }),
            Err(e) => self.restore(e),
        }
    }

    /// Puts the shape before the call back and returns `error`.
    fn restore<T>(&mut self, error: Error) -> Result<T> {
        self.shape.copy_from_slice(&self.backup);
        Err(error)
    }

    /// The iteration loop of Algorithm 1 on a team of threads: one thread
    /// below the size threshold ([`Constraints::is_parallel`]), else every
    /// rayon thread, paced (see [`crate::pace`]). Allocation-free for one thread.
    fn iterate(
        &mut self,
        constraints: &Constraints,
        obs: &Observations,
        known: &KnownPoints,
        params: &TrackerParams,
        stop: StopCheck<'_>,
        mode: Run,
    ) -> Result<TrackOutcome> {
        pack(&self.shape, &mut self.x);
        let threads = if constraints.is_parallel() { crate::parallel::global_pool_threads() } else { 1 };
        let state = LoopState {
            x: SharedParticles::new(&mut self.x),
            predicted: SharedParticles::new(&mut self.predicted),
            velocity: SharedParticles::new(&mut self.velocity),
            partial: std::array::from_fn(|_| AtomicU64::new(0)),
            constraints,
            obs,
            known,
            params,
            mode,
        };
        let ran = parallel::run_paced_team(threads, &mut self.pacer, |team| state.run(team, stop));
        let (iterations, residual_m) = match ran {
            Ok(done) => done,
            Err(Halt::Interrupted) => return Err(Error::Interrupted),
            Err(Halt::Panicked) => unreachable!("run_team re-raises a worker's panic"),
        };
        unpack(&self.x, &mut self.shape);
        let converged = residual_m <= params.eps_m;
        let flipped = mode.finish && known.is_empty() && self.flip_if_behind();
        Ok(TrackOutcome { iterations, residual_m, converged, flipped })
    }

    /// Alg. 1 l.13-14: a shape whose centroid is behind the camera is mirrored.
    fn flip_if_behind(&mut self) -> bool {
        let mean_z = self.shape.iter().map(|p| p.z).sum::<f64>() / self.shape.len() as f64;
        if mean_z < 0.0 {
            self.shape.iter_mut().for_each(|p| *p = -*p);
        }
        mean_z < 0.0
    }
}

/// How a call of the loop starts and ends.
#[derive(Debug, Clone, Copy)]
struct Run {
    /// Continue from the velocities and prediction the previous call left
    /// (its shape unchanged since), as if the loop had not stopped.
    resume: bool,
    /// Apply Alg. 1 l.13-14 (mirror a shape behind the camera) at the end.
    finish: bool,
}

impl Run {
    const FRESH: Self = Self { resume: false, finish: true };
}

/// x, x̂ and v of Algorithm 1 shared by a team of threads, the per-part
/// partial sums of |v|² (two sets, alternating between iterations, so that
/// no barrier is needed after reading them) and the loop's inputs.
struct LoopState<'a> {
    x: SharedParticles<Packed>,
    predicted: SharedParticles<Packed>,
    velocity: SharedParticles<Packed>,
    partial: [AtomicU64; 2 * parallel::MAX_TEAM],
    constraints: &'a Constraints,
    obs: &'a Observations,
    known: &'a KnownPoints,
    params: &'a TrackerParams,
    mode: Run,
}

impl LoopState<'_> {
    /// The loop of Algorithm 1 for one thread of `team`. With one thread it
    /// is the serial loop; the shape is the same bit for bit for every team
    /// size (a group's constraints touch disjoint particles), only the
    /// summation order of RMS(v) differs. The leader may run stretches of
    /// iterations alone ([`crate::pace`]) while the others sit them out; it
    /// then sums RMS(v) over the same parts, so the pacing never changes a
    /// result. Lines 9-10 of one iteration are fused with line 3 of the next
    /// (one sweep over the particles).
    fn run(&self, team: &Team<'_>, stop: StopCheck<'_>) -> std::result::Result<(usize, f64), Halt> {
        let (mut iterations, mut residual) = (0, f64::INFINITY);
        while iterations < self.params.max_iters {
            let skipped = team.sit_out(iterations)?;
            if skipped == 0 {
                self.step(team, iterations)?;
                team.end_iteration(iterations)?;
            }
            iterations += skipped.max(1);
            residual = self.residual(team, iterations - 1);
            if residual <= self.params.eps_m {
                break; // l.12, the same decision on every thread
            }
            if team.thread() == 0 && stop() {
                return Err(team.halt(Halt::Interrupted));
            }
        }
        team.finish()?;
        Ok((iterations, residual))
    }

    /// Iteration `k` (l.1 and l.3 first when k = 0 and the call is fresh)
    /// on this thread's particles and chunks of every colour group
    /// ([`Team::own`]), barriers between the steps, up to the partial sums
    /// of |v|², one per part ([`Team::parts`]).
    fn step(&self, team: &Team<'_>, k: usize) -> std::result::Result<(), Halt> {
        let n = self.constraints.n_particles();
        let own = team.own(0..n);
        // SAFETY (every slice below): x, x̂ and v of `own` are touched by this
        // thread only between two barriers (the kernel writes other threads'
        // particles only between them too); the slices do not outlive them.
        let predicted = || unsafe { self.predicted.slice(own.clone()) };
        if k == 0 && !self.mode.resume {
            unsafe { self.velocity.slice(own.clone()) }.fill(Packed::default()); // l.1
            predicted().copy_from_slice(unsafe { self.x.slice(own.clone()) }); // l.3 with v = 0
        } // else v and x̂ are where the previous iteration (or call) left them
        let p = predicted();
        for (&i, l) in self.obs.ids.iter().zip(&self.obs.rays).filter(|(i, _)| own.contains(i)) {
            p[i - own.start] = p[i - own.start].onto_ray(l); // l.4, eq. (3)
        }
        team.wait()?;
        for _ in 0..self.params.solver_iters {
            self.constraints.project_chunks(self.predicted, team)?; // l.6, eq. (2)
            self.known.pin_range(predicted(), own.clone()); // l.7
            team.wait()?;
        }
        let keep = 1.0 - self.params.damping;
        let sums = &self.partial[(k % 2) * team.threads()..][..team.threads()];
        for part in team.parts() {
            let r = team.part(0..n, part);
            let (x, v, p) =
                unsafe { (self.x.slice(r.clone()), self.velocity.slice(r.clone()), self.predicted.slice(r)) };
            sums[part].store(advance(x, v, p, keep).to_bits(), Ordering::Relaxed);
            // l.9-10, then l.3
        }
        Ok(())
    }

    /// RMS(v) of iteration `k` from its partial sums, added in part order.
    fn residual(&self, team: &Team<'_>, k: usize) -> f64 {
        let sums = &self.partial[(k % 2) * team.threads()..][..team.threads()];
        let total: f64 = sums.iter().map(|s| f64::from_bits(s.load(Ordering::Relaxed))).sum();
        (total / self.constraints.n_particles() as f64).sqrt()
    }
}

/// v = x̂ - x (l.9), x = x̂ (l.10), then the next prediction x̂ = x + (1-μ) v
/// (l.3); returns Σ|v|². Where the kernel is vectorised (x86-64 with AVX2),
/// the same code compiled for AVX2: one 256-bit load or store per particle
/// instead of two 128-bit ones, the same bits (Rust neither fuses nor
/// reorders floating-point operations, so the sum keeps its order).
fn advance(x: &mut [Packed], v: &mut [Packed], p: &mut [Packed], keep: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if crate::packed::Kernel::active() != crate::packed::Kernel::Portable {
        // SAFETY: the AVX2 and AVX-512 kernels are active only where AVX2 is available.
        return unsafe { advance_avx2(x, v, p, keep) };
    }
    advance_lanes(x, v, p, keep)
}

/// [`advance`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn advance_avx2(x: &mut [Packed], v: &mut [Packed], p: &mut [Packed], keep: f64) -> f64 {
    advance_lanes(x, v, p, keep)
}

/// The body of [`advance`].
#[inline(always)] // into `advance_avx2`, to be compiled for AVX2 there
#[allow(clippy::inline_always)]
fn advance_lanes(x: &mut [Packed], v: &mut [Packed], p: &mut [Packed], keep: f64) -> f64 {
    let mut sum_sq = 0.0;
    for ((x, v), p) in x.iter_mut().zip(v.iter_mut()).zip(p.iter_mut()) {
        *v = p.sub(x);
        sum_sq += v.norm_squared();
        *x = *p;
        *p = p.add_scaled(v, keep);
    }
    sum_sq
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicUsize, Ordering};

    use super::{KnownPoints, Observations, Tracker, TrackerParams, NEVER_STOP};
    use crate::pace::{Pacer, Policy};
    use crate::{Error, Template, Vec3};

    /// A 60 x 60 grid (threaded), 5 particles seen and 4 pinned on a bent truth, from flat.
    fn case(params: TrackerParams) -> (Tracker, Vec<Vec3>, Observations, KnownPoints) {
        let t = Template::grid(60, 60, 0.6, 0.6, 1.0).unwrap();
        assert!(crate::Constraints::from_template(&t).is_parallel(), "big enough to thread");
        let bent = |p: &Vec3, k: f64| Vec3::new(p.x, p.y, 0.8 + k * p.x * p.x);
        let truth: Vec<Vec3> = t.rest().iter().map(|p| bent(p, 1.5)).collect();
        let ids = vec![7, 500, 1801, 2222, 3500];
        let obs = Observations::new(ids.clone(), &ids.iter().map(|&i| truth[i]).collect::<Vec<_>>(), t.len()).unwrap();
        let pins = vec![0, 1, 60, 61];
        let known = KnownPoints::new(pins.clone(), pins.iter().map(|&i| truth[i]).collect(), t.len()).unwrap();
        let mut tracker = Tracker::new(&t, params).unwrap();
        tracker.reset(&t.rest().iter().map(|p| bent(p, 0.0)).collect::<Vec<_>>()).unwrap();
        (tracker, truth, obs, known)
    }

    #[test]
    fn building_with_the_init_bending_equals_setting_it_after() {
        for beta in [1.0, 0.4, 0.7] {
            let t = Template::grid(9, 7, 0.3, 0.2, beta).unwrap();
            for init in [super::DEFAULT_INIT_BENDING, beta, 0.25, 1.0] {
                let mut expected = Tracker::new(&t, TrackerParams::default()).unwrap();
                expected.set_init_bending(&t, init).unwrap();
                let built =
                    Tracker::with_init_bending_with_stop(&t, TrackerParams::default(), init, NEVER_STOP).unwrap();
                assert_eq!(built.constraints, expected.constraints, "β {beta}, init β {init}");
                assert_eq!(built.init_constraints, expected.init_constraints, "β {beta}, init β {init}");
                assert_eq!(
                    built.init_constraints == built.constraints,
                    init.to_bits() == beta.to_bits(),
                    "β {beta}, init β {init}"
                );
            }
        }
        let bad = Tracker::with_init_bending_with_stop(
            &Template::grid(3, 3, 0.1, 0.1, 1.0).unwrap(),
            TrackerParams::default(),
            0.0,
            NEVER_STOP,
        );
        assert!(matches!(bad, Err(Error::OutOfRange { name: "bending (beta)", .. })), "{bad:?}");
    }

    /// Two calls (the second from the first's shape) on `threads` threads
    /// with `policy`: iterations, residual bits and shape of each.
    fn two_calls(threads: usize, policy: Policy, params: TrackerParams) -> Vec<(usize, u64, Vec<Vec3>)> {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let (mut tracker, _, obs, known) = case(params);
        tracker.work.pacer = Pacer::new(policy);
        pool.install(|| {
            (0..2)
                .map(|_| {
                    let out = tracker.track(&obs, &known).unwrap();
                    (out.iterations, out.residual_m.to_bits(), tracker.shape().to_vec())
                })
                .collect()
        })
    }

    #[test]
    fn the_leader_running_alone_changes_no_bit() {
        // 45 = 6 x (2 + 5) + 3: the first call ends inside a solo stretch,
        // the second starts in one.
        let fixed = TrackerParams { max_iters: 45, eps_m: 0.0, ..TrackerParams::default() };
        let alternate = Policy::Alternate { team: 2, solo: 5 };
        let team_only = Policy::Alternate { team: u32::MAX, solo: 1 };
        // ε = RMS(v) of iteration 31, the 3rd of a stretch of 7: the loop stops inside a solo stretch.
        let eps_m = f64::from_bits(two_calls(2, team_only, TrackerParams { max_iters: 31, ..fixed })[0].1);
        let converging = TrackerParams { eps_m, ..fixed };
        for params in [fixed, converging] {
            let paced = two_calls(2, alternate, params);
            assert_eq!(paced, two_calls(2, team_only, params), "team and leader alone give the same bits");
            if params.eps_m == 0.0 {
                // (1 thread sums RMS(v) in another order: it may stop one iteration apart at ε > 0)
                let serial = two_calls(1, Policy::Adaptive, params);
                for (s, p) in serial.iter().zip(&paced) {
                    assert_eq!((s.0, &s.2), (p.0, &p.2), "and the serial shape");
                }
            }
        }
        let stopped = two_calls(2, alternate, converging)[0].0;
        assert!(stopped <= 31 && (stopped - 1) % 7 >= 2, "stopped after {stopped} iterations, inside a solo stretch");
    }

    #[test]
    fn a_stop_while_the_leader_runs_alone_stops_the_team() {
        let params = TrackerParams { max_iters: 1000, eps_m: 0.0, ..TrackerParams::default() };
        let (mut tracker, _, obs, known) = case(params);
        tracker.work.pacer = Pacer::new(Policy::Alternate { team: 2, solo: 5 });
        let before = tracker.shape().to_vec();
        let calls = AtomicUsize::new(0);
        let stop = || calls.fetch_add(1, Ordering::Relaxed) == 4; // after iteration 4, run alone
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let out = pool.install(|| tracker.track_with_stop(&obs, &known, &stop));
        assert!(matches!(out, Err(Error::Interrupted)), "{out:?}");
        assert_eq!(calls.load(Ordering::Relaxed), 5);
        assert_eq!(tracker.shape(), &before[..], "the shape before the call is kept");
    }
}
