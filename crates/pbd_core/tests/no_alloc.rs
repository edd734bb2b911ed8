//! The iteration loop of Algorithm 1 does not allocate.
//!
//! A counting global allocator wraps `System` and counts the allocations
//! (alloc, alloc_zeroed, realloc) made by the current thread while counting
//! is switched on. The inputs (`Observations`, `KnownPoints`, shapes) allocate
//! when they are built, so they are built first and only the calls under test
//! are counted. The 80-particle template is far below `PARALLEL_THRESHOLD`,
//! so every group runs on the calling thread and the count covers all the work.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use pbd_core::constraints::PARALLEL_THRESHOLD;
use pbd_core::{Constraints, KnownPoints, Observations, Template, Tracker, TrackerParams, Vec3};

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn note() {
    // try_with: the allocator may run while thread-locals are being torn down.
    let on = COUNTING.try_with(Cell::get).unwrap_or(false);
    if on {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: forwards every call to `System` unchanged; the bookkeeping uses
// const-initialised thread-locals, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs `f` and returns its result with the number of allocations it made on this thread.
fn allocations<R>(f: impl FnOnce() -> R) -> (R, usize) {
    ALLOCATIONS.with(|n| n.set(0));
    COUNTING.with(|c| c.set(true));
    let out = f();
    COUNTING.with(|c| c.set(false));
    (out, ALLOCATIONS.with(Cell::get))
}

/// The rest shape rolled around an axis parallel to y, 0.5 m in front of the camera.
fn bend(rest: &[Vec3], kappa: f64) -> Vec<Vec3> {
    rest.iter()
        .map(|p| {
            let r = 1.0 / kappa;
            Vec3::new(r * (p.x / r).sin(), p.y, r * (1.0 - (p.x / r).cos()) + 0.5)
        })
        .collect()
}

/// One frame of the tracking benchmark on the 10 x 8 A4 grid: the flat start,
/// 3 visible particles and two gripped 2 x 2 patches on the bent truth.
fn frame(kappa: f64, visible: [usize; 3]) -> (Template, Vec<Vec3>, Observations, KnownPoints) {
    let template = Template::grid(8, 10, 0.297, 0.210, 1.0).unwrap();
    let n = template.len();
    let start: Vec<Vec3> = template.rest().iter().map(|p| p + Vec3::new(0.0, 0.0, 0.5)).collect();
    let truth = bend(template.rest(), kappa);
    let rays: Vec<Vec3> = visible.iter().map(|&i| truth[i]).collect();
    let obs = Observations::new(visible.to_vec(), &rays, n).unwrap();
    let gripped = vec![30, 31, 40, 41, 38, 39, 48, 49];
    let points = gripped.iter().map(|&i| truth[i]).collect();
    let known = KnownPoints::new(gripped, points, n).unwrap();
    (template, start, obs, known)
}

#[test]
fn counter_sees_allocations() {
    let (v, count) = allocations(|| std::hint::black_box(vec![1u8; 16]));
    assert_eq!(v.len(), 16);
    assert!(count >= 1, "the counting allocator is not installed");
}

#[test]
fn track_does_not_allocate_after_the_first_call() {
    let (template, start, obs, known) = frame(6.0, [5, 27, 62]);
    assert!(Constraints::from_template(&template).groups().iter().all(|g| g.len() < PARALLEL_THRESHOLD));
    let mut tracker = Tracker::new(&template, TrackerParams::default()).unwrap();
    tracker.reset(&start).unwrap();
    let first = tracker.track(&obs, &known).unwrap();
    assert!(first.iterations > 1);
    for _ in 0..5 {
        let (out, count) = allocations(|| {
            tracker.reset(&start).unwrap();
            tracker.track(&obs, &known).unwrap()
        });
        assert_eq!(count, 0, "Tracker::reset + Tracker::track allocated {count} times");
        assert_eq!(out, first);
    }
}

#[test]
fn fixed_budget_iterations_do_not_allocate() {
    let (template, start, obs, known) = frame(8.0, [3, 44, 71]);
    let params = TrackerParams { max_iters: 500, eps_m: 0.0, ..TrackerParams::default() };
    let mut tracker = Tracker::new(&template, params).unwrap();
    tracker.reset(&start).unwrap();
    tracker.track(&obs, &known).unwrap();
    let (out, count) = allocations(|| tracker.track(&obs, &known).unwrap());
    assert_eq!(out.iterations, 500);
    assert_eq!(count, 0, "500 iterations allocated {count} times");
}

#[test]
fn serial_projection_does_not_allocate() {
    let (template, start, ..) = frame(4.0, [0, 1, 2]);
    let c = Constraints::from_template(&template);
    // The allocation-free form works on packed particles (`project` on plain
    // positions packs them into a fresh buffer, by design).
    let mut x = vec![pbd_core::packed::Packed::default(); start.len()];
    pbd_core::packed::pack(&start, &mut x);
    let ((), count) = allocations(|| {
        for _ in 0..10 {
            c.project_packed(&mut x, 1, pbd_core::constraints::PARALLEL_THRESHOLD);
            c.project_packed(&mut x, 2, usize::MAX);
        }
    });
    assert_eq!(count, 0, "projection allocated {count} times");
}

#[test]
fn refinement_steps_do_not_allocate() {
    // A refinement allocates a fixed number of times per call (its problem data
    // and outcome), the same for 2 steps as for a run to convergence: the
    // Levenberg-Marquardt loop itself does not allocate.
    // Both solvers: a Cholesky factorisation per step (80 particles) and conjugate gradients
    // (1,225 particles, above the refinement's SPLIT_ABOVE).
    use pbd_core::refine::{PixelScale, RefineParams, Refiner};
    for (rows, cols, min_steps) in [(8, 10, 10), (35, 35, 6)] {
        let template = Template::grid(rows, cols, 0.297, 0.210, 1.0).unwrap();
        let truth = bend(template.rest(), 5.0);
        let ids: Vec<usize> = (0..template.len()).collect();
        let obs = Observations::new(ids, &truth, template.len()).unwrap();
        let start = bend(template.rest(), 4.0);
        let scale = PixelScale::new(600.0, 600.0, 0.0).unwrap();
        let mut counts = Vec::new();
        for max_iters in [2, 200] {
            let mut refiner =
                Refiner::new(&template, scale, RefineParams { max_iters, ..RefineParams::default() }).unwrap();
            let mut shape = start.clone();
            refiner.refine(&mut shape, &obs, &KnownPoints::default()).unwrap(); // builds the sparse structure
            shape.copy_from_slice(&start);
            let (out, count) = allocations(|| refiner.refine(&mut shape, &obs, &KnownPoints::default()).unwrap());
            counts.push((out.iterations, count));
        }
        assert!(counts[1].0 >= min_steps && counts[0].0 == 2, "{rows} x {cols}: {counts:?}");
        assert_eq!(counts[0].1, counts[1].1, "{rows} x {cols}: (steps, allocations): {counts:?}");
    }
}
