//! Shape tracking, Algorithm 1 (improved Particle-SfT), and the from-scratch
//! inference of the first frame.

use std::sync::atomic::{AtomicU64, Ordering};

use crate::constraints::Constraints;
use crate::error::{check_finite, check_ids, Error, Result};
use crate::init::max_depth_start;
use crate::packed::{pack, unpack, Packed};
use crate::parallel::{self, SharedParticles};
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
        if self.max_iters == 0 {
            return Err(Error::OutOfRange { name: "max_iters", value: 0.0, range: ">= 1" });
        }
        if self.solver_iters == 0 {
            return Err(Error::OutOfRange { name: "solver_iters", value: 0.0, range: ">= 1" });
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

    fn pin(&self, x: &mut [Packed]) {
        for (&i, p) in self.ids.iter().zip(&self.points) {
            x[i] = Packed::new(p); // Alg. 1 l.7
        }
    }
}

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
}

impl Tracker {
    /// A tracker for the template, starting from its rest shape.
    pub fn new(template: &Template, params: TrackerParams) -> Result<Self> {
        params.validate()?;
        let n = template.len();
        Ok(Self {
            constraints: Constraints::from_template(template),
            init_constraints: Constraints::from_template(&template.with_bending(DEFAULT_INIT_BENDING)?),
            rest: template.rest().to_vec(),
            params,
            work: Workspace {
                backup: template.rest().to_vec(),
                shape: template.rest().to_vec(),
                x: vec![Packed::default(); n],
                predicted: vec![Packed::default(); n],
                velocity: vec![Packed::default(); n],
            },
        })
    }

    /// Sets β of the from-scratch inference (see [`DEFAULT_INIT_BENDING`]).
    pub fn set_init_bending(&mut self, template: &Template, bending: f64) -> Result<()> {
        self.init_constraints = Constraints::from_template(&template.with_bending(bending)?);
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
        self.check_sizes(obs, known)?;
        let p = self.params;
        self.work.backup.copy_from_slice(&self.work.shape);
        let outcome = self.work.iterate(&self.constraints, obs, known, &p);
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
        params.validate()?;
        self.check_sizes(obs, known)?;
        let start = max_depth_start(&self.rest, obs, known)?;
        self.work.backup.copy_from_slice(&self.work.shape);
        let mut best: Option<(f64, TrackOutcome, Vec<Vec3>)> = None;
        for candidate in [mirror_through_best_plane(&start), start] {
            self.work.shape.copy_from_slice(&candidate);
            let outcome = self.work.iterate(&self.init_constraints, obs, known, params);
            let cost = fit_cost(&self.work.shape, obs, &self.constraints);
            let cost = if cost.is_finite() { cost } else { f64::INFINITY };
            if best.as_ref().is_none_or(|b| cost <= b.0) {
                best = Some((cost, outcome, self.work.shape.clone()));
            }
        }
        let (_, outcome, shape) = best.expect("two starts were tried");
        self.work.shape.copy_from_slice(&shape);
        self.work.finite_or_restore(outcome)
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
    /// `outcome` when the shape is finite; otherwise the previous shape is
    /// restored and the divergence reported.
    fn finite_or_restore(&mut self, outcome: TrackOutcome) -> Result<TrackOutcome> {
        if self.shape.iter().all(|p| p.iter().all(|v| v.is_finite())) {
            return Ok(outcome);
        }
        self.shape.copy_from_slice(&self.backup);
        Err(Error::Diverged { iterations: outcome.iterations })
    }

    /// The iteration loop of Algorithm 1, serial or on every rayon thread
    /// (see [`Constraints::is_parallel`]). Allocation-free inside the loop.
    fn iterate(
        &mut self,
        constraints: &Constraints,
        obs: &Observations,
        known: &KnownPoints,
        params: &TrackerParams,
    ) -> TrackOutcome {
        pack(&self.shape, &mut self.x);
        let (iterations, residual_m) = if constraints.is_parallel() {
            self.iterate_parallel(constraints, obs, known, params)
        } else {
            self.iterate_serial(constraints, obs, known, params)
        };
        unpack(&self.x, &mut self.shape);
        let converged = residual_m <= params.eps_m;
        let flipped = known.is_empty() && self.flip_if_behind();
        TrackOutcome { iterations, residual_m, converged, flipped }
    }

    fn iterate_serial(
        &mut self,
        constraints: &Constraints,
        obs: &Observations,
        known: &KnownPoints,
        params: &TrackerParams,
    ) -> (usize, f64) {
        let keep = 1.0 - params.damping;
        self.velocity.fill(Packed::default()); // Alg. 1 l.1
        let (mut iterations, mut residual) = (0, f64::INFINITY);
        while iterations < params.max_iters {
            for ((p, x), v) in self.predicted.iter_mut().zip(&self.x).zip(&self.velocity) {
                *p = x.add_scaled(v, keep); // l.3
            }
            for (&i, l) in obs.ids.iter().zip(&obs.rays) {
                self.predicted[i] = self.predicted[i].onto_ray(l); // l.4, eq. (3)
            }
            for _ in 0..params.solver_iters {
                constraints.project_packed(&mut self.predicted, 1, usize::MAX); // l.6, eq. (2)
                known.pin(&mut self.predicted); // l.7
            }
            let mut sum_sq = 0.0;
            for ((x, v), p) in self.x.iter_mut().zip(&mut self.velocity).zip(&self.predicted) {
                *v = p.sub(x); // l.9
                sum_sq += v.norm_squared();
                *x = *p; // l.10
            }
            iterations += 1;
            residual = (sum_sq / self.x.len() as f64).sqrt();
            if residual <= params.eps_m {
                break; // l.12
            }
        }
        (iterations, residual)
    }

    /// [`Self::iterate_serial`] on every rayon thread: each thread owns a
    /// contiguous range of particles for the per-particle lines and a chunk
    /// of every colour group; spin barriers separate the steps. Same shape
    /// bit for bit; only the summation order of RMS(v) differs.
    fn iterate_parallel(
        &mut self,
        constraints: &Constraints,
        obs: &Observations,
        known: &KnownPoints,
        params: &TrackerParams,
    ) -> (usize, f64) {
        let n = self.x.len();
        let keep = 1.0 - params.damping;
        let (xs, ps, vs) = (
            SharedParticles::new(&mut self.x),
            SharedParticles::new(&mut self.predicted),
            SharedParticles::new(&mut self.velocity),
        );
        // Two sets of per-thread partial sums of |v|², alternating between
        // iterations, so that no barrier is needed after reading them.
        let threads = rayon::current_num_threads();
        let partial: Vec<AtomicU64> = (0..2 * threads).map(|_| AtomicU64::new(0)).collect();
        // SAFETY (every access below): between two barriers a thread writes only
        // particles of its own range `own` or of its own chunk of one group.
        parallel::broadcast(|t, barrier| unsafe {
            let own = parallel::chunk(0..n, t, barrier.threads());
            own.clone().for_each(|i| *vs.get(i) = Packed::default()); // l.1
            let (mut iterations, mut residual) = (0, f64::INFINITY);
            while iterations < params.max_iters {
                for i in own.clone() {
                    *ps.get(i) = xs.get(i).add_scaled(vs.get(i), keep); // l.3
                }
                for (&i, l) in obs.ids.iter().zip(&obs.rays).filter(|(i, _)| own.contains(i)) {
                    *ps.get(i) = ps.get(i).onto_ray(l); // l.4
                }
                barrier.wait();
                for _ in 0..params.solver_iters {
                    constraints.project_chunks(ps, t, barrier); // l.6
                    for (&i, p) in known.ids.iter().zip(&known.points).filter(|(i, _)| own.contains(i)) {
                        *ps.get(i) = Packed::new(p); // l.7
                    }
                    barrier.wait();
                }
                let mut sum_sq = 0.0;
                for i in own.clone() {
                    let v = ps.get(i).sub(xs.get(i));
                    *vs.get(i) = v; // l.9
                    sum_sq += v.norm_squared();
                    *xs.get(i) = *ps.get(i); // l.10
                }
                let sums = &partial[(iterations % 2) * threads..][..threads];
                sums[t].store(sum_sq.to_bits(), Ordering::Relaxed);
                barrier.wait();
                let total: f64 = sums.iter().map(|s| f64::from_bits(s.load(Ordering::Relaxed))).sum();
                iterations += 1;
                residual = (total / n as f64).sqrt();
                if residual <= params.eps_m {
                    break; // l.12, the same decision on every thread
                }
            }
            (iterations, residual)
        })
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
