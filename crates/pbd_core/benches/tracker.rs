//! Benchmarks of Algorithm 1 (`Tracker::track`).
//!
//! * `tracking`: the synthetic tracking sequence of
//!   `shapeservo.evaluation.eval_tracking` redone in Rust: a 10 x 8 A4 grid
//!   (β = 1) bent around a cylinder from flat to κ = 8 /m over 100 frames,
//!   0.5 m in front of the camera, two gripped 2 x 2 patches at known
//!   positions, 3 random visible particles per frame, the paper's parameters
//!   (maxIters 2000, solverIters 2, ε = 1e-5 m, μ = 0.2). The sequence is
//!   tracked once to record each frame's warm start; a benchmark then resets
//!   the tracker to that warm start and tracks the frame.
//!   - `tracking/sequence`: all 100 frames per iteration (elem/s = frames/s:
//!     the mean frame time);
//!   - `tracking/median_frame`: the frame with the median iteration count;
//!   - `tracking/iterations_80`: 100 iterations with ε = 0 on one frame
//!     (elem/s = iterations/s);
//!   - before criterion runs, the per-frame median over the sequence is
//!     measured directly and printed (target: <= 1 ms).
//! * `big`: a 100 x 100 grid (10,000 particles), 100 iterations (ε = 0),
//!   with the default rayon pool called from the main thread as today
//!   (`parallel`), the same call made from a worker of the pool
//!   (`parallel_in_pool`: every parallel group is then a hot-path `join`
//!   instead of an injection plus a blocking latch) and inside a one-thread
//!   pool (`serial`). `suggested_sorted_in_pool` times a copy of the loop
//!   (checked bit for bit against `Tracker::track`) with the two changes the
//!   benchmarks point to: colour groups sorted by particle index (no false
//!   sharing between the threads' chunks) and the whole loop run on a pool
//!   worker, threshold 1024; `suggested_barrier_sorted` the same loop on
//!   persistent threads (one per core) that each own a chunk of every group
//!   and meet at a spin barrier after each group (also checked bit for bit).
//!   Target: <= 35 ms with both cores.
//!
//! Run: `cargo bench -p pbd_core --bench tracker`.

use std::hint::black_box;
use std::ops::Range;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use pbd_core::{Constraints, KnownPoints, Observations, Template, Tracker, TrackerParams, Vec3};
use rand::{rngs::StdRng, SeedableRng};

const FRAMES: usize = 100;
const MAX_CURVATURE: f64 = 8.0;
const DEPTH_M: f64 = 0.5;
const VISIBLE: usize = 3;

/// Rolls the flat rest shape around an axis parallel to y with curvature
/// `kappa` (1/m), `depth` metres in front of the camera (an exact isometry).
fn bend(rest: &[Vec3], kappa: f64, depth: f64) -> Vec<Vec3> {
    rest.iter()
        .map(|p| {
            let (x, z) = if kappa.abs() < 1e-12 {
                (p.x, 0.0)
            } else {
                let r = 1.0 / kappa;
                (r * (p.x / r).sin(), r * (1.0 - (p.x / r).cos()))
            };
            Vec3::new(x, p.y, z + depth)
        })
        .collect()
}

/// Ids of the 2 x 2 patches at the middle of the left and right edges.
fn patches(rows: usize, cols: usize) -> Vec<usize> {
    let r0 = (rows - 2) / 2;
    [0, cols - 2]
        .into_iter()
        .flat_map(|c0| (0..2).flat_map(move |r| (0..2).map(move |c| (r0 + r) * cols + c0 + c)))
        .collect()
}

/// Noise-free observations of `ids` on `truth` (lines of sight through the points).
fn observe(truth: &[Vec3], mut ids: Vec<usize>) -> Observations {
    ids.sort_unstable();
    let rays: Vec<Vec3> = ids.iter().map(|&i| truth[i]).collect();
    Observations::new(ids, &rays, truth.len()).expect("valid observations")
}

fn known(truth: &[Vec3], ids: &[usize]) -> KnownPoints {
    let points = ids.iter().map(|&i| truth[i]).collect();
    KnownPoints::new(ids.to_vec(), points, truth.len()).expect("valid known points")
}

/// One prepared frame: its inputs and the warm start the sequence gave it.
struct Frame {
    obs: Observations,
    known: KnownPoints,
    warm: Vec<Vec3>,
    iterations: usize,
}

/// The 100-frame sequence, tracked once to record the warm starts.
fn sequence(tracker: &mut Tracker, template: &Template) -> Vec<Frame> {
    let (rows, cols) = (8, 10);
    let mut rng = StdRng::seed_from_u64(0);
    let gripped = patches(rows, cols);
    let n = template.len();
    let first = bend(template.rest(), 0.0, DEPTH_M);
    let init = TrackerParams { max_iters: 20_000, eps_m: 1e-7, ..tracker.params() };
    tracker
        .infer_from_scratch(&observe(&first, (0..n).collect()), &KnownPoints::default(), &init)
        .expect("first frame");
    (0..FRAMES)
        .map(|k| {
            let kappa = MAX_CURVATURE * k as f64 / (FRAMES - 1) as f64;
            let truth = bend(template.rest(), kappa, DEPTH_M);
            let ids = rand::seq::index::sample(&mut rng, n, VISIBLE).into_vec();
            let obs = observe(&truth, ids);
            let known = known(&truth, &gripped);
            let warm = tracker.shape().to_vec();
            let out = tracker.track(&obs, &known).expect("track");
            Frame { obs, known, warm, iterations: out.iterations }
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len().is_multiple_of(2) {
        0.5 * (v[m - 1] + v[m])
    } else {
        v[m]
    }
}

/// Per-frame time (median of `repeats` runs of each frame), then the median
/// and maximum over the frames, in microseconds.
fn direct_frame_times(tracker: &mut Tracker, frames: &[Frame], repeats: usize) -> (f64, f64) {
    let per_frame: Vec<f64> = frames
        .iter()
        .map(|f| {
            let runs = (0..repeats)
                .map(|_| {
                    tracker.reset(&f.warm).expect("reset");
                    let start = Instant::now();
                    black_box(tracker.track(&f.obs, &f.known).expect("track"));
                    start.elapsed().as_secs_f64() * 1e6
                })
                .collect();
            median(runs)
        })
        .collect();
    let max = per_frame.iter().copied().fold(0.0, f64::max);
    (median(per_frame), max)
}

fn tracking(crit: &mut Criterion) {
    let template = Template::grid(8, 10, 0.297, 0.210, 1.0).expect("A4 grid");
    let mut tracker = Tracker::new(&template, TrackerParams::default()).expect("tracker");
    let frames = sequence(&mut tracker, &template);
    let iterations: Vec<f64> = frames.iter().map(|f| f.iterations as f64).collect();
    let total: f64 = iterations.iter().sum();
    let median_iters = median(iterations.clone());
    let (median_us, max_us) = direct_frame_times(&mut tracker, &frames, 15);
    eprintln!(
        "tracking sequence ({FRAMES} frames, 80 particles): iterations median {median_iters}, \
         mean {:.1}, max {}; per-frame time median {median_us:.1} us, max {max_us:.1} us \
         (target: median <= 1000 us)",
        total / FRAMES as f64,
        iterations.iter().copied().fold(0.0, f64::max),
    );

    let mut group = crit.benchmark_group("tracking");
    group.warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    group.throughput(Throughput::Elements(FRAMES as u64));
    group.bench_function("sequence", |b| {
        b.iter(|| {
            for f in &frames {
                tracker.reset(&f.warm).expect("reset");
                black_box(tracker.track(&f.obs, &f.known).expect("track"));
            }
        });
    });

    let mid = frames
        .iter()
        .min_by(|a, b| {
            (a.iterations as f64 - median_iters).abs().total_cmp(&(b.iterations as f64 - median_iters).abs())
        })
        .expect("frames");
    group.throughput(Throughput::Elements(1));
    group.bench_function(BenchmarkId::new("median_frame", mid.iterations), |b| {
        b.iter(|| {
            tracker.reset(&mid.warm).expect("reset");
            black_box(tracker.track(&mid.obs, &mid.known).expect("track"))
        });
    });

    let fixed = TrackerParams { max_iters: 100, eps_m: 0.0, ..TrackerParams::default() };
    let mut fixed_tracker = Tracker::new(&template, fixed).expect("tracker");
    let f = &frames[FRAMES / 2];
    group.throughput(Throughput::Elements(100));
    group.bench_function("iterations_80", |b| {
        b.iter(|| {
            fixed_tracker.reset(&f.warm).expect("reset");
            black_box(fixed_tracker.track(&f.obs, &f.known).expect("track"))
        });
    });
    group.finish();
}

/// The constraints of `c` with each colour group sorted by smaller particle
/// index (same groups; within a vertex-disjoint group the order does not
/// change the result), so that each thread's chunk writes its own range of
/// the particle array.
fn sorted_within_groups(rest: &[Vec3], c: &Constraints) -> Constraints {
    let mut pairs = Vec::with_capacity(c.len());
    for g in c.groups() {
        let mut ks: Vec<usize> = g.clone().collect();
        ks.sort_by_key(|&k| c.pair(k)[0].min(c.pair(k)[1]));
        pairs.extend(ks.into_iter().map(|k| (c.pair(k), c.strength(k))));
    }
    let sorted = Constraints::from_pairs(rest, &pairs);
    let sizes = |c: &Constraints| c.groups().iter().map(ExactSizeIterator::len).collect::<Vec<_>>();
    assert_eq!(sizes(&sorted), sizes(c), "recolouring kept the groups");
    sorted
}

/// A line-by-line copy of the core's Algorithm 1 loop (`Workspace::iterate`,
/// known points given, so no flip) over explicit constraints and threshold:
/// used to time the loop with the constraint layout and threading that the
/// report suggests. Checked bit for bit against `Tracker::track`.
struct Emulated {
    shape: Vec<Vec3>,
    predicted: Vec<Vec3>,
    velocity: Vec<Vec3>,
}

impl Emulated {
    fn run(&mut self, c: &Constraints, threshold: usize, obs: &Observations, known: &KnownPoints, p: &TrackerParams) {
        let keep = 1.0 - p.damping;
        self.velocity.fill(Vec3::zeros());
        for _ in 0..p.max_iters {
            for ((q, x), v) in self.predicted.iter_mut().zip(&self.shape).zip(&self.velocity) {
                *q = x + v * keep;
            }
            for (&i, l) in obs.ids().iter().zip(obs.rays()) {
                self.predicted[i] = l * l.dot(&self.predicted[i]);
            }
            for _ in 0..p.solver_iters {
                c.project_with_threshold(&mut self.predicted, threshold);
                for (&i, q) in known.ids().iter().zip(known.points()) {
                    self.predicted[i] = *q;
                }
            }
            let mut sum_sq = 0.0;
            for ((x, v), q) in self.shape.iter_mut().zip(&mut self.velocity).zip(&self.predicted) {
                *v = q - *x;
                sum_sq += v.norm_squared();
                *x = *q;
            }
            if (sum_sq / self.shape.len() as f64).sqrt() <= p.eps_m {
                break;
            }
        }
    }
}

/// The constraints as plain arrays, for the barrier emulation below (the
/// core's kernel works on whole groups only).
struct Soa {
    first: Vec<u32>,
    second: Vec<u32>,
    rest: Vec<f64>,
    gain: Vec<f64>,
    groups: Vec<Range<usize>>,
}

impl Soa {
    fn new(c: &Constraints) -> Self {
        Self {
            first: (0..c.len()).map(|k| c.pair(k)[0] as u32).collect(),
            second: (0..c.len()).map(|k| c.pair(k)[1] as u32).collect(),
            rest: (0..c.len()).map(|k| c.rest_length(k)).collect(),
            gain: (0..c.len()).map(|k| c.strength(k) * pbd_core::constraints::ALPHA).collect(),
            groups: c.groups().to_vec(),
        }
    }

    /// Eq. (2) on the constraints in `range`, operation for operation as in
    /// the core's kernel.
    ///
    /// # Safety
    /// `x` points to every particle of the constraints, and no other thread
    /// touches the particles of these constraints meanwhile.
    unsafe fn project_range(&self, x: SharedParticles, range: Range<usize>) {
        for k in range {
            // SAFETY: guaranteed by the caller; indices come from a valid `Constraints`.
            unsafe {
                let pi = x.0.add(self.first[k] as usize);
                let pj = x.0.add(self.second[k] as usize);
                let d = *pi - *pj;
                let len = d.norm();
                if len > f64::MIN_POSITIVE {
                    let step = d * (self.gain[k] * (len - self.rest[k]) / len);
                    *pi -= step;
                    *pj += step;
                }
            }
        }
    }
}

#[derive(Clone, Copy)]
struct SharedParticles(*mut Vec3);
// SAFETY: the threads write disjoint particles between two barriers.
unsafe impl Send for SharedParticles {}
// SAFETY: as above.
unsafe impl Sync for SharedParticles {}

/// A sense-reversing spin barrier: a few hundred ns on two cores, where a
/// rayon join per group costs microseconds (and a sleeping worker's wake-up more).
struct SpinBarrier {
    arrived: AtomicUsize,
    generation: AtomicUsize,
    threads: usize,
}

impl SpinBarrier {
    fn wait(&self) {
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.threads {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.store(generation + 1, Ordering::Release);
        } else {
            while self.generation.load(Ordering::Acquire) == generation {
                std::hint::spin_loop();
            }
        }
    }
}

/// Algorithm 1 (as `Workspace::iterate`, known points given) on `threads`
/// persistent threads: each owns a contiguous range of particles for the
/// per-particle lines and a contiguous chunk of every colour group, with a
/// spin barrier after each group. Same shape bit for bit as `Tracker::track`
/// (only the residual's summation order differs). Returns the iterations.
#[allow(clippy::too_many_arguments)]
fn barrier_track(
    soa: &Soa,
    threads: usize,
    shape: &mut [Vec3],
    predicted: &mut [Vec3],
    velocity: &mut [Vec3],
    obs: &Observations,
    known: &KnownPoints,
    p: &TrackerParams,
) -> usize {
    let n = shape.len();
    let keep = 1.0 - p.damping;
    let (xs, ps, vs) = (
        SharedParticles(shape.as_mut_ptr()),
        SharedParticles(predicted.as_mut_ptr()),
        SharedParticles(velocity.as_mut_ptr()),
    );
    let barrier = SpinBarrier { arrived: AtomicUsize::new(0), generation: AtomicUsize::new(0), threads };
    let partial: Vec<AtomicU64> = (0..threads).map(|_| AtomicU64::new(0)).collect();
    let work = |t: usize| -> usize {
        let (xs, ps, vs) = (xs, ps, vs);
        let own = n * t / threads..n * (t + 1) / threads;
        let mut iterations = 0;
        // SAFETY (every block below): between two barriers, thread t writes
        // only particles of its own range or of its own chunk of one group.
        unsafe {
            for i in own.clone() {
                *vs.0.add(i) = Vec3::zeros();
            }
        }
        while iterations < p.max_iters {
            unsafe {
                for i in own.clone() {
                    *ps.0.add(i) = *xs.0.add(i) + *vs.0.add(i) * keep;
                }
                for (&i, l) in obs.ids().iter().zip(obs.rays()) {
                    if own.contains(&i) {
                        *ps.0.add(i) = l * l.dot(&*ps.0.add(i));
                    }
                }
            }
            barrier.wait();
            for _ in 0..p.solver_iters {
                for g in &soa.groups {
                    let chunk = g.start + g.len() * t / threads..g.start + g.len() * (t + 1) / threads;
                    unsafe { soa.project_range(ps, chunk) };
                    barrier.wait();
                }
                for (&i, q) in known.ids().iter().zip(known.points()) {
                    if own.contains(&i) {
                        unsafe { *ps.0.add(i) = *q };
                    }
                }
                barrier.wait();
            }
            let mut sum_sq = 0.0;
            unsafe {
                for i in own.clone() {
                    let v = *ps.0.add(i) - *xs.0.add(i);
                    *vs.0.add(i) = v;
                    sum_sq += v.norm_squared();
                    *xs.0.add(i) = *ps.0.add(i);
                }
            }
            partial[t].store(sum_sq.to_bits(), Ordering::Relaxed);
            barrier.wait();
            let total: f64 = partial.iter().map(|s| f64::from_bits(s.load(Ordering::Relaxed))).sum();
            iterations += 1;
            barrier.wait(); // everyone has read the partial sums
            if (total / n as f64).sqrt() <= p.eps_m {
                break;
            }
        }
        iterations
    };
    if threads == 1 {
        work(0)
    } else {
        std::thread::scope(|scope| {
            let work = &work;
            for t in 1..threads {
                scope.spawn(move || work(t));
            }
            work(0)
        })
    }
}

fn big(crit: &mut Criterion) {
    let (rows, cols) = (100, 100);
    let template = Template::grid(rows, cols, 0.297, 0.210, 1.0).expect("grid");
    let params = TrackerParams { max_iters: 100, solver_iters: 2, eps_m: 0.0, damping: 0.2 };
    let mut tracker = Tracker::new(&template, params).expect("tracker");
    let n = template.len();
    let truth = bend(template.rest(), MAX_CURVATURE, DEPTH_M);
    let start = bend(template.rest(), 0.0, DEPTH_M);
    let mut rng = StdRng::seed_from_u64(3);
    let obs = observe(&truth, rand::seq::index::sample(&mut rng, n, VISIBLE).into_vec());
    let known = known(&truth, &patches(rows, cols));
    let serial_pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("one-thread pool");

    let mut group = crit.benchmark_group("big");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    group.throughput(Throughput::Elements(100));
    let run = |tracker: &mut Tracker| {
        tracker.reset(&start).expect("reset");
        let out = tracker.track(&obs, &known).expect("track");
        assert_eq!(out.iterations, 100);
        black_box(out)
    };
    group.bench_function(BenchmarkId::new("parallel", rayon::current_num_threads()), |b| {
        b.iter(|| run(&mut tracker));
    });
    group.bench_function(BenchmarkId::new("parallel_in_pool", rayon::current_num_threads()), |b| {
        b.iter(|| rayon::scope(|_| run(&mut tracker)));
    });
    group.bench_function(BenchmarkId::new("serial", 1), |b| {
        b.iter(|| serial_pool.install(|| run(&mut tracker)));
    });

    // The suggested core changes, emulated: groups sorted by particle index
    // and the whole loop run on a worker of the pool (one injection per call,
    // not one per group and pass). Same result bit for bit.
    let sorted = sorted_within_groups(template.rest(), tracker.constraints());
    let mut emulated = Emulated { shape: start.clone(), predicted: start.clone(), velocity: start.clone() };
    tracker.reset(&start).expect("reset");
    tracker.track(&obs, &known).expect("track");
    emulated.run(&sorted, 1024, &obs, &known, &params);
    assert!(emulated.shape == tracker.shape(), "the emulated loop differs from Tracker::track");
    group.bench_function(BenchmarkId::new("suggested_sorted_in_pool", rayon::current_num_threads()), |b| {
        b.iter(|| {
            emulated.shape.copy_from_slice(&start);
            rayon::scope(|_| emulated.run(&sorted, 1024, &obs, &known, &params));
        });
    });

    // Persistent threads with a spin barrier per colour group, sorted groups.
    let soa = Soa::new(&sorted);
    let threads = std::thread::available_parallelism().map_or(2, usize::from).min(rayon::current_num_threads());
    let mut e = Emulated { shape: start.clone(), predicted: start.clone(), velocity: start.clone() };
    let iterations =
        barrier_track(&soa, threads, &mut e.shape, &mut e.predicted, &mut e.velocity, &obs, &known, &params);
    assert_eq!(iterations, 100);
    assert!(e.shape == tracker.shape(), "the barrier loop differs from Tracker::track");
    group.bench_function(BenchmarkId::new("suggested_barrier_sorted", threads), |b| {
        b.iter(|| {
            e.shape.copy_from_slice(&start);
            barrier_track(&soa, threads, &mut e.shape, &mut e.predicted, &mut e.velocity, &obs, &known, &params)
        });
    });
    group.finish();
}

criterion_group!(benches, tracking, big);
criterion_main!(benches);
