//! Synthetic scenes shared by the integration tests: a grid bent around a
//! cylinder (an exact isometry of the plane) in front of a pinhole camera.
#![allow(dead_code, missing_docs)]

use pbd_core::{Observations, Template, Vec3};
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

pub const F_PX: f64 = 600.0;
pub const CX: f64 = 320.0;
pub const CY: f64 = 240.0;

/// The paper-sized sheet: 10 x 8 particles, 0.297 x 0.210 m.
pub fn a4_grid() -> Template {
    Template::grid(8, 10, 0.297, 0.210, 1.0).unwrap()
}

/// Rolls the flat rest shape (z = 0) around an axis parallel to y with signed
/// curvature `kappa` (1/m; > 0 bends the edges away from the camera), then
/// moves it `depth` metres in front of the camera.
pub fn bend(rest: &[Vec3], kappa: f64, depth: f64) -> Vec<Vec3> {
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

/// Pixels of the points (ideal pinhole, f = 600 px, 640 x 480) with Gaussian noise.
pub fn project(points: &[Vec3], sigma_px: f64, rng: &mut StdRng) -> Vec<[f64; 2]> {
    let noise = Normal::new(0.0, sigma_px.max(1e-300)).unwrap();
    points
        .iter()
        .map(|p| {
            let (u, v) = (F_PX * p.x / p.z + CX, F_PX * p.y / p.z + CY);
            if sigma_px > 0.0 {
                [u + noise.sample(rng), v + noise.sample(rng)]
            } else {
                [u, v]
            }
        })
        .collect()
}

pub fn rays(pixels: &[[f64; 2]]) -> Vec<Vec3> {
    pixels.iter().map(|q| Vec3::new((q[0] - CX) / F_PX, (q[1] - CY) / F_PX, 1.0).normalize()).collect()
}

pub fn observe(points: &[Vec3], ids: &[usize], sigma_px: f64, rng: &mut StdRng) -> Observations {
    let seen: Vec<Vec3> = ids.iter().map(|&i| points[i]).collect();
    Observations::new(ids.to_vec(), &rays(&project(&seen, sigma_px, rng)), points.len()).unwrap()
}

pub fn rmse(a: &[Vec3], b: &[Vec3]) -> f64 {
    (a.iter().zip(b).map(|(p, q)| (p - q).norm_squared()).sum::<f64>() / a.len() as f64).sqrt()
}

pub fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

pub fn random_ids(n: usize, count: usize, rng: &mut StdRng) -> Vec<usize> {
    rand::seq::index::sample(rng, n, count).into_vec()
}

pub fn uniform(rng: &mut StdRng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}
