//! Algorithm 1 and the from-scratch inference on exact isometric bends.

mod common;

use common::*;
use pbd_core::{KnownPoints, Tracker, TrackerParams};

fn from_scratch(kappa: f64, sigma: f64, seed: u64) -> f64 {
    let t = a4_grid();
    let truth = bend(t.rest(), kappa, 0.5);
    let all: Vec<usize> = (0..t.len()).collect();
    let obs = observe(&truth, &all, sigma, &mut rng(seed));
    let mut tracker = Tracker::new(&t, TrackerParams::default()).unwrap();
    let params = TrackerParams { max_iters: 20_000, eps_m: 1e-7, ..TrackerParams::default() };
    let out = tracker.infer_from_scratch(&obs, &KnownPoints::default(), &params).unwrap();
    assert!(out.converged);
    rmse(tracker.shape(), &truth)
}

#[test]
fn from_scratch_recovers_cylinder_bends() {
    for kappa in [5.0, -5.0] {
        let e = from_scratch(kappa, 0.0, 0);
        assert!(e < 1e-3, "curvature {kappa}: RMSE {e} m");
    }
}

#[test]
fn tight_bends_do_not_mirror() {
    for kappa in [12.0, -12.0] {
        let e = from_scratch(kappa, 0.0, 0);
        let truth = bend(a4_grid().rest(), kappa, 0.5);
        let mirrored = bend(a4_grid().rest(), -kappa, 0.5);
        assert!(rmse(&truth, &mirrored) > 0.03);
        assert!(e < 3e-3, "curvature {kappa}: RMSE {e} m");
    }
}

#[test]
fn tracking_converges_and_warm_start_is_cheap() {
    let t = a4_grid();
    let mut r = rng(7);
    let patches: Vec<usize> = vec![30, 31, 40, 41, 38, 39, 48, 49];
    let mut tracker = Tracker::new(&t, TrackerParams::default()).unwrap();
    let first = bend(t.rest(), 0.0, 0.5);
    tracker.reset(&first).unwrap();
    let mut worst: f64 = 0.0;
    for k in 1..=30 {
        let truth = bend(t.rest(), f64::from(k) * 0.2, 0.5);
        let ids = random_ids(t.len(), 3, &mut r);
        let obs = observe(&truth, &ids, 0.0, &mut r);
        let known = KnownPoints::new(patches.clone(), patches.iter().map(|&i| truth[i]).collect(), t.len()).unwrap();
        let out = tracker.track(&obs, &known).unwrap();
        assert!(out.converged && out.iterations < 2000, "frame {k}: {out:?}");
        worst = worst.max(rmse(tracker.shape(), &truth));
    }
    assert!(worst < 5e-3, "worst RMSE {worst} m");
}

#[test]
fn a_shape_behind_the_camera_is_flipped() {
    let t = a4_grid();
    let truth = bend(t.rest(), 3.0, 0.5);
    let all: Vec<usize> = (0..t.len()).collect();
    let obs = observe(&truth, &all, 0.0, &mut rng(1));
    let mut tracker = Tracker::new(&t, TrackerParams::default()).unwrap();
    let behind: Vec<_> = truth.iter().map(|p| -p).collect();
    tracker.reset(&behind).unwrap();
    let out = tracker.track(&obs, &KnownPoints::default()).unwrap();
    assert!(out.flipped);
    assert!(rmse(tracker.shape(), &truth) < 2e-3);
}

#[test]
fn bad_parameters_are_refused() {
    let t = a4_grid();
    for (damping, eps) in [(1.0, 1e-5), (-0.1, 1e-5), (0.2, f64::NAN), (0.2, -1.0)] {
        let p = TrackerParams { damping, eps_m: eps, ..TrackerParams::default() };
        assert!(Tracker::new(&t, p).is_err(), "damping {damping} eps {eps}");
    }
}

#[test]
fn threaded_and_serial_tracking_agree() {
    let t = pbd_core::Template::grid(60, 60, 0.6, 0.6, 1.0).unwrap();
    assert!(pbd_core::Constraints::from_template(&t).is_parallel_with(1), "big enough to thread");
    let truth = bend(t.rest(), 3.0, 0.8);
    let ids = random_ids(t.len(), 5, &mut rng(2));
    let obs = observe(&truth, &ids, 0.0, &mut rng(3));
    let pins: Vec<usize> = vec![0, 1, 60, 61];
    let known = KnownPoints::new(pins.clone(), pins.iter().map(|&i| truth[i]).collect(), t.len()).unwrap();
    let params = TrackerParams { max_iters: 50, eps_m: 0.0, ..TrackerParams::default() };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut tracker = Tracker::new(&t, params).unwrap();
            tracker.reset(&bend(t.rest(), 0.0, 0.8)).unwrap();
            let out = tracker.track(&obs, &known).unwrap();
            (out.iterations, tracker.shape().to_vec())
        })
    };
    let (serial, threaded) = (run(1), run(2));
    assert_eq!(serial.0, threaded.0);
    assert_eq!(serial.1, threaded.1, "the threaded loop must give the serial shape bit for bit");
}
