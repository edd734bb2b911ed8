//! Wall time of `Template::from_points` (Delaunay, sliver peeling, constraint
//! graph) on random points in a 1 m square; a timing example, not a benchmark.
//!
//! Run: `cargo run --release -p pbd_core --example from_points_time -- [points]`
//! (under `/usr/bin/time -v` for the CPU time).

use std::time::Instant;

use pbd_core::{Template, Vec3};
use rand::{rngs::StdRng, Rng, SeedableRng};

fn main() {
    let n: usize = std::env::args().nth(1).map_or(1_000_000, |s| s.parse().expect("points"));
    let mut rng = StdRng::seed_from_u64(100);
    let rest: Vec<Vec3> = (0..n).map(|_| Vec3::new(rng.random(), rng.random(), 0.0)).collect();
    let started = Instant::now();
    let template = Template::from_points(rest, 0.5).expect("template");
    println!(
        "{n} points: {} triangles, {} A, {} B constraints in {:.2} s",
        template.triangles().len(),
        template.edges_a().len(),
        template.edges_b().len(),
        started.elapsed().as_secs_f64()
    );
}
