//! Benchmarks of the constraint-projection kernel of eq. (2).
//!
//! * `projection`: one full pass over every constraint of a grid template
//!   (10 x 8 = 80 and 100 x 100 = 10,000 particles), serial
//!   (`project_with_threshold(usize::MAX)`) and, at 10,000 particles, with the
//!   default threshold, with every group split (from the main thread and from
//!   a pool worker), and the same with each colour group sorted by particle
//!   index (`sorted/*`, bit-identical results). The throughput is the
//!   number of constraints, so criterion's `elem/s` reads as projections per
//!   second: ns per projection = 1e9 / (elem/s). Target: <= 2 ns on one core.
//! * `threshold`: where rayon starts to pay off. `threshold/grid/*` times one
//!   pass over grids of growing size serial vs every group parallel;
//!   `threshold/group/*` times a single colour group of K vertex-disjoint
//!   local constraints in particle order, which is exactly the quantity
//!   `PARALLEL_THRESHOLD` is compared with; `threshold/group_unsorted/*` is
//!   the same group in random order, where the two threads' chunks write the
//!   same cache lines (false sharing). `threshold/grid_sorted/*` is the grid
//!   with each colour group sorted by particle index (see
//!   `sorted_within_groups`), the layout the core should use. `parallel` calls
//!   the pass from the main thread, as `Tracker::track` does today (every
//!   parallel group is injected into the pool and the caller blocks on a
//!   latch); `parallel_in_pool` runs the passes on a rayon worker (every
//!   parallel group is a cheap `join`), as it would if the tracker ran its
//!   loop inside the pool.
//!
//! Run: `cargo bench -p pbd_core --bench kernels` (add `-- threshold` or
//! `-- projection` to select one group).

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use pbd_core::{Constraints, Template, Vec3};
use rand::{rngs::StdRng, seq::SliceRandom, Rng, SeedableRng};

/// A4-sized grid with `rows x cols` particles, β = 1.
fn grid(rows: usize, cols: usize) -> Template {
    Template::grid(rows, cols, 0.297, 0.210, 1.0).expect("valid grid")
}

/// The rest shape moved 0.5 m in front of the camera and jittered by up to
/// `amp` metres per coordinate, so that every constraint is violated.
fn jittered(rest: &[Vec3], amp: f64, rng: &mut StdRng) -> Vec<Vec3> {
    rest.iter()
        .map(|p| {
            let noise =
                Vec3::new(rng.random_range(-amp..amp), rng.random_range(-amp..amp), rng.random_range(-amp..amp));
            p + noise + Vec3::new(0.0, 0.0, 0.5)
        })
        .collect()
}

/// One colour group of `k` vertex-disjoint constraints over `2k` particles:
/// constraint m joins particles 2m and 2m + 1 (local, like mesh edges).
/// `sorted`: in particle order, so that each thread's contiguous chunk writes
/// its own range of the particle array; otherwise in random order, so that
/// the chunks of the two threads write the same cache lines (false sharing).
/// Returns the constraints and a violated start shape.
fn single_group(k: usize, sorted: bool, rng: &mut StdRng) -> (Constraints, Vec<Vec3>) {
    let rest: Vec<Vec3> = (0..2 * k).map(|i| Vec3::new(0.001 * i as f64, rng.random(), rng.random())).collect();
    let mut pairs: Vec<([usize; 2], f64)> = (0..k).map(|m| ([2 * m, 2 * m + 1], 1.0)).collect();
    if !sorted {
        pairs.shuffle(rng);
    }
    let c = Constraints::from_pairs(&rest, &pairs);
    assert_eq!(c.groups().len(), 1, "disjoint pairs form one colour group");
    let x = jittered(&rest, 0.0005, rng);
    (c, x)
}

/// The same constraints and colour groups as `c`, with each group's
/// constraints sorted by their smaller particle index, so that the chunks
/// that the threads get write disjoint ranges of the particle array. Within a
/// vertex-disjoint group the order does not change the result (checked).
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
    let mut a = jittered(rest, 0.002, &mut StdRng::seed_from_u64(9));
    let mut b = a.clone();
    c.project_with_threshold(&mut a, usize::MAX);
    sorted.project_with_threshold(&mut b, 0);
    assert!(a == b, "sorting within groups changed the result");
    sorted
}

/// Times `iters` passes run on a rayon worker thread, so that a parallel
/// group is a hot-path `join` instead of an injection from outside the pool.
fn in_pool(iters: u64, c: &Constraints, x: &mut [Vec3], threshold: usize) -> Duration {
    rayon::scope(|_| {
        let start = Instant::now();
        for _ in 0..iters {
            c.project_with_threshold(black_box(&mut *x), threshold);
        }
        start.elapsed()
    })
}

fn projection(crit: &mut Criterion) {
    let mut rng = StdRng::seed_from_u64(1);
    let mut group = crit.benchmark_group("projection");
    group.warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3));
    for (rows, cols) in [(8, 10), (100, 100)] {
        let t = grid(rows, cols);
        let c = Constraints::from_template(&t);
        let mut x = jittered(t.rest(), 0.002, &mut rng);
        let n = t.len();
        group.throughput(Throughput::Elements(c.len() as u64));
        group.bench_function(BenchmarkId::new("serial", n), |b| {
            b.iter(|| c.project_with_threshold(black_box(&mut x), usize::MAX));
        });
        if n >= 10_000 {
            group.bench_function(BenchmarkId::new("default_threshold", n), |b| {
                b.iter(|| c.project(black_box(&mut x)));
            });
            group.bench_function(BenchmarkId::new("all_parallel", n), |b| {
                b.iter(|| c.project_with_threshold(black_box(&mut x), 0));
            });
            group.bench_function(BenchmarkId::new("all_parallel_in_pool", n), |b| {
                b.iter_custom(|iters| in_pool(iters, &c, &mut x, 0));
            });
            let sorted = sorted_within_groups(t.rest(), &c);
            group.bench_function(BenchmarkId::new("sorted/serial", n), |b| {
                b.iter(|| sorted.project_with_threshold(black_box(&mut x), usize::MAX));
            });
            group.bench_function(BenchmarkId::new("sorted/all_parallel", n), |b| {
                b.iter(|| sorted.project_with_threshold(black_box(&mut x), 0));
            });
            group.bench_function(BenchmarkId::new("sorted/all_parallel_in_pool", n), |b| {
                b.iter_custom(|iters| in_pool(iters, &sorted, &mut x, 0));
            });
        }
    }
    group.finish();
}

fn threshold(crit: &mut Criterion) {
    let mut rng = StdRng::seed_from_u64(2);
    let mut group = crit.benchmark_group("threshold");
    group.warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_millis(1500));
    // Grids: the largest colour groups hold about n / 2 constraints.
    for side in [20, 32, 45, 64, 90, 128] {
        let t = grid(side, side);
        let c = Constraints::from_template(&t);
        let mut x = jittered(t.rest(), 0.002 * 10.0 / side as f64, &mut rng);
        let n = t.len();
        group.throughput(Throughput::Elements(c.len() as u64));
        group.bench_function(BenchmarkId::new("grid/serial", n), |b| {
            b.iter(|| c.project_with_threshold(black_box(&mut x), usize::MAX));
        });
        group.bench_function(BenchmarkId::new("grid/parallel", n), |b| {
            b.iter(|| c.project_with_threshold(black_box(&mut x), 0));
        });
        group.bench_function(BenchmarkId::new("grid/parallel_in_pool", n), |b| {
            b.iter_custom(|iters| in_pool(iters, &c, &mut x, 0));
        });
        let sorted = sorted_within_groups(t.rest(), &c);
        group.bench_function(BenchmarkId::new("grid_sorted/parallel_in_pool", n), |b| {
            b.iter_custom(|iters| in_pool(iters, &sorted, &mut x, 0));
        });
    }
    // One group of exactly k constraints: the unit of PARALLEL_THRESHOLD.
    for k in [256, 512, 1024, 2048, 4096, 8192, 16384] {
        let (c, mut x) = single_group(k, true, &mut rng);
        group.throughput(Throughput::Elements(k as u64));
        group.bench_function(BenchmarkId::new("group/serial", k), |b| {
            b.iter(|| c.project_with_threshold(black_box(&mut x), usize::MAX));
        });
        group.bench_function(BenchmarkId::new("group/parallel", k), |b| {
            b.iter(|| c.project_with_threshold(black_box(&mut x), 0));
        });
        group.bench_function(BenchmarkId::new("group/parallel_in_pool", k), |b| {
            b.iter_custom(|iters| in_pool(iters, &c, &mut x, 0));
        });
    }
    // The same group with its constraints in random order: false sharing.
    for k in [4096, 16384] {
        let (c, mut x) = single_group(k, false, &mut rng);
        group.throughput(Throughput::Elements(k as u64));
        group.bench_function(BenchmarkId::new("group_unsorted/parallel_in_pool", k), |b| {
            b.iter_custom(|iters| in_pool(iters, &c, &mut x, 0));
        });
    }
    group.finish();
}

criterion_group!(benches, projection, threshold);
criterion_main!(benches);
