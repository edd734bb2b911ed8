//! Per-call time of 100 iterations of Algorithm 1 on a 100 x 100 grid on a
//! team of 1 and of 2 threads, alternating, median over the calls.
//!
//! Run: `cargo run --release -p pbd_core --example team_pace -- [calls]`
//! (start a busy loop pinned to one core beside it to see contention).

use std::time::Instant;

use pbd_core::{KnownPoints, Observations, Template, Tracker, TrackerParams, Vec3};

fn main() {
    let calls: usize = std::env::args().nth(1).map_or(15, |s| s.parse().expect("calls"));
    let (rows, cols) = (100, 100);
    let template = Template::grid(rows, cols, 0.297, 0.210, 1.0).expect("grid");
    let params = TrackerParams { max_iters: 100, solver_iters: 2, eps_m: 0.0, damping: 0.2 };
    let mut tracker = Tracker::new(&template, params).expect("tracker");
    let start: Vec<Vec3> = template.rest().iter().map(|p| Vec3::new(p.x, p.y, 0.5)).collect();
    let truth: Vec<Vec3> = template.rest().iter().map(|p| Vec3::new(p.x, p.y, 0.5 + 0.3 * p.x * p.x)).collect();
    let ids = vec![17, 4321, 9876];
    let rays: Vec<Vec3> = ids.iter().map(|&i| truth[i]).collect();
    let obs = Observations::new(ids, &rays, truth.len()).expect("obs");
    let known_ids: Vec<usize> = vec![0, 1, 100, 101, 98, 99, 198, 199];
    let known =
        KnownPoints::new(known_ids.clone(), known_ids.iter().map(|&i| truth[i]).collect(), truth.len()).expect("known");
    let pools: Vec<_> = [1, 2].map(|t| rayon::ThreadPoolBuilder::new().num_threads(t).build().expect("pool")).into();
    let mut times = [Vec::new(), Vec::new()];
    let mut shapes = [Vec::new(), Vec::new()];
    for call in 0..=calls {
        for (k, pool) in pools.iter().enumerate() {
            tracker.reset(&start).expect("reset");
            let t0 = Instant::now();
            pool.install(|| tracker.track(&obs, &known).expect("track"));
            if call > 0 {
                times[k].push(t0.elapsed().as_secs_f64() * 1e3);
            }
            shapes[k] = tracker.shape().to_vec();
        }
    }
    assert_eq!(shapes[0], shapes[1], "1 and 2 threads give the same shape");
    for (k, t) in times.iter_mut().enumerate() {
        t.sort_by(f64::total_cmp);
        println!(
            "{} thread(s): median {:7.2} ms/call  (min {:.2}, max {:.2})",
            k + 1,
            t[t.len() / 2],
            t[0],
            t[t.len() - 1]
        );
    }
}
