//! Benchmarks of the maximum-likelihood refinement (`pbd_core::refine`).
//!
//! * `refine/alone/N`: [`Refiner::refine`] from the Particle-SfT shape of a
//!   sheet rolled on a cylinder (1/r = 5 /m, 0.5 m away), every particle seen
//!   with 1 px noise (seed 100), N = 90 (9 x 10; the start is Particle-SfT with
//!   the Python API's budget) and 10,000 (100 x 100; 300 Particle-SfT iterations).
//! * `refine/from_scratch_90`: [`infer_refined`] (screen + Particle-SfT +
//!   refinement) on the 90-particle sheet.
//!
//! Run: `cargo bench -p pbd_core --bench refine`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use pbd_core::refine::{infer_refined, PixelScale, RefineParams, Refiner};
use pbd_core::tracker::NEVER_STOP;
use pbd_core::{KnownPoints, Observations, Template, Tracker, TrackerParams, Vec3};

#[path = "../tests/common/mod.rs"]
mod common;
use common::{bend, observe, rng, F_PX};

struct Scene {
    template: Template,
    obs: Observations,
    start: Vec<Vec3>,
}

/// The from-scratch budget of the Python API (`init_max_iters`, `init_eps`).
fn scratch_params() -> TrackerParams {
    TrackerParams { max_iters: 20_000, eps_m: 1e-7, ..TrackerParams::default() }
}

/// The scene; the start is Particle-SfT with `start_iters` iterations.
fn scene(rows: usize, cols: usize, start_iters: usize) -> Scene {
    let template = Template::grid(rows, cols, 0.297, 0.210, 1.0).expect("grid");
    let truth = bend(template.rest(), 5.0, 0.5);
    let ids: Vec<usize> = (0..template.len()).collect();
    let obs = observe(&truth, &ids, 1.0, &mut rng(100));
    let mut tracker = Tracker::new(&template, TrackerParams::default()).expect("tracker");
    let params = TrackerParams { max_iters: start_iters, ..scratch_params() };
    tracker.infer_from_scratch(&obs, &KnownPoints::default(), &params).expect("inferred");
    Scene { start: tracker.shape().to_vec(), template, obs }
}

fn refiner(template: &Template) -> Refiner {
    Refiner::new(template, PixelScale::new(F_PX, F_PX, 0.0).expect("scale"), RefineParams::default()).expect("refiner")
}

fn alone(c: &mut Criterion) {
    let mut group = c.benchmark_group("refine/alone");
    for (rows, cols, start_iters) in [(9, 10, 20_000), (100, 100, 300)] {
        let s = scene(rows, cols, start_iters);
        let mut r = refiner(&s.template);
        let mut shape = s.start.clone();
        group.bench_function(format!("{}", rows * cols), |b| {
            b.iter(|| {
                shape.copy_from_slice(&s.start);
                black_box(r.refine(&mut shape, &s.obs, &KnownPoints::default()).expect("refined"))
            });
        });
    }
    group.finish();
}

fn from_scratch(c: &mut Criterion) {
    let s = scene(9, 10, 20_000);
    let mut r = refiner(&s.template);
    let mut tracker = Tracker::new(&s.template, TrackerParams::default()).expect("tracker");
    let params = scratch_params();
    c.bench_function("refine/from_scratch_90", |b| {
        b.iter(|| black_box(infer_refined(&mut tracker, &mut r, &s.obs, &KnownPoints::default(), &params, NEVER_STOP)));
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = alone, from_scratch
}
criterion_main!(benches);
