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
//! * `big`: a 100 x 100 grid (10,000 particles), 100 iterations (ε = 0):
//!   `parallel` with the default rayon thread count (the loop on persistent
//!   threads with a spin barrier), `parallel_in_pool` the same call made from
//!   a rayon worker, and `serial` inside a one-thread pool. Target: <= 35 ms
//!   with both cores.
//!
//! Run: `cargo bench -p pbd_core --bench tracker`.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use pbd_core::{KnownPoints, Observations, Template, Tracker, TrackerParams, Vec3};
use rand::{rngs::StdRng, SeedableRng};

#[path = "../tests/common/mod.rs"]
mod common;
use common::bend;

const FRAMES: usize = 100;
const MAX_CURVATURE: f64 = 8.0;
const DEPTH_M: f64 = 0.5;
const VISIBLE: usize = 3;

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

    group.finish();
}

criterion_group!(benches, tracking, big);
criterion_main!(benches);
