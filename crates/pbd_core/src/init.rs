//! The start of from-scratch inference: the maximum-depth shape.
//!
//! Under an isometry, the 3D distance of two particles never exceeds their
//! geodesic distance, which for a flat (developable) template is the rest
//! distance g_ij. A particle at depth d on its unit line of sight l_i is at
//! least d·sin θ_ij from the line of sight l_j, so d ≤ g_ij / sin θ_ij for
//! every other visible j (Perriollat et al., IJCV 2011). A known particle p_k
//! bounds d by the far intersection of the ray with the sphere |x - p_k| = g_ik.
//! Each visible particle is put at the smallest of its bounds: the deepest
//! position the template allows. This start lies on the true side of every
//! bend, so the iterations do not fall into the mirrored (concave/convex) shape.
//! Particles that are neither visible nor known are placed by the rigid
//! motion that best carries the rest shape onto the placed ones.

use crate::error::{Error, Result};
use crate::procrustes::rigid_fit;
use crate::template::Vec3;
use crate::tracker::{KnownPoints, Observations};

/// Pairs whose lines of sight are closer than this (radians) give no bound.
const MIN_SIN_ANGLE: f64 = 1e-9;
/// At most this many partners bound each particle (evenly strided beyond it).
const MAX_PARTNERS: usize = 2048;
/// Partners per block of the vectorised bound.
const LANES: usize = 8;

/// The partners' rest points and lines of sight, structure of arrays in
/// blocks of [`LANES`] (the last padded with zero rays, which give no bound).
struct Block {
    rest: [[f64; LANES]; 3],
    ray: [[f64; LANES]; 3],
}

fn blocks(rest: &[Vec3], ids: &[usize], rays: &[Vec3], stride: usize) -> Vec<Block> {
    let partners: Vec<(Vec3, Vec3)> = ids.iter().zip(rays).step_by(stride).map(|(&j, l)| (rest[j], *l)).collect();
    partners
        .chunks(LANES)
        .map(|chunk| {
            let mut b = Block { rest: [[0.0; LANES]; 3], ray: [[0.0; LANES]; 3] };
            for (k, (r, l)) in chunk.iter().enumerate() {
                for c in 0..3 {
                    (b.rest[c][k], b.ray[c][k]) = (r[c], l[c]);
                }
            }
            b
        })
        .collect()
}

/// min over the partners j of g_ij² / sin² θ_ij (the square of the smallest
/// pair bound), over pairs with sin θ_ij > [`MIN_SIN_ANGLE`] (which leaves
/// out i itself); infinity when none bounds.
#[allow(clippy::inline_always)] // so that each caller's target features apply to the loop
#[inline(always)]
fn min_bound_sq_body(blocks: &[Block], ri: &Vec3, li: &Vec3) -> f64 {
    let min_sin_sq = MIN_SIN_ANGLE * MIN_SIN_ANGLE;
    let mut best = [f64::INFINITY; LANES];
    for b in blocks {
        for (k, best) in best.iter_mut().enumerate() {
            let g = [ri.x - b.rest[0][k], ri.y - b.rest[1][k], ri.z - b.rest[2][k]];
            let (lx, ly, lz) = (b.ray[0][k], b.ray[1][k], b.ray[2][k]);
            let c = [li.y * lz - li.z * ly, li.z * lx - li.x * lz, li.x * ly - li.y * lx];
            let (g2, s2) = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2], c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
            let q = if s2 > min_sin_sq { g2 / s2 } else { f64::INFINITY };
            *best = if q < *best { q } else { *best };
        }
    }
    best.into_iter().fold(f64::INFINITY, f64::min)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq")]
fn min_bound_sq_avx512(blocks: &[Block], ri: &Vec3, li: &Vec3) -> f64 {
    min_bound_sq_body(blocks, ri, li)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn min_bound_sq_avx2(blocks: &[Block], ri: &Vec3, li: &Vec3) -> f64 {
    min_bound_sq_body(blocks, ri, li)
}

/// [`min_bound_sq_body`] compiled for the best instruction set of this CPU.
fn min_bound_sq(blocks: &[Block], ri: &Vec3, li: &Vec3) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::packed::Kernel;
        match Kernel::active() {
            // SAFETY (both): the CPU has these features (Kernel::active only picks supported paths).
            Kernel::Avx512 => return unsafe { min_bound_sq_avx512(blocks, ri, li) },
            Kernel::Avx2 => return unsafe { min_bound_sq_avx2(blocks, ri, li) },
            Kernel::Portable => {}
        }
    }
    min_bound_sq_body(blocks, ri, li)
}

/// The maximum-depth start shape. Each visible particle is bounded by the
/// same evenly strided set of at most `MAX_PARTNERS` (2,048) visible partners, so
/// the cost is linear in the number of visible particles (times 2,048 at
/// most); the bound is evaluated as min g²/sin² (no square root or
/// division per pair besides one division, vectorised, on every rayon
/// thread), the same minimum as min g/sin up to rounding.
pub fn max_depth_start(rest: &[Vec3], obs: &Observations, known: &KnownPoints) -> Result<Vec<Vec3>> {
    use rayon::prelude::*;
    let (ids, rays) = (obs.ids(), obs.rays());
    let partners = blocks(rest, ids, rays, ids.len().div_ceil(MAX_PARTNERS).max(1));
    let depth_of = |(&i, li): (&usize, &Vec3)| {
        let pair = min_bound_sq(&partners, &rest[i], li).sqrt();
        let known_bounds = known.ids().iter().zip(known.points()).map(|(&k, p)| {
            let (g, along) = ((rest[i] - rest[k]).norm(), li.dot(p));
            along + (g * g - (p - li * along).norm_squared()).max(0.0).sqrt()
        });
        let depth = known_bounds.fold(pair, f64::min);
        depth.is_finite().then_some(depth)
    };
    // The same depths either way (each is computed alone); serial in a forked child of a
    // process that started rayon's pool, where a parallel iterator would wait forever.
    let depths: Vec<Option<f64>> = if crate::parallel::global_pool_alive() {
        ids.par_iter().zip(rays).map(depth_of).collect()
    } else {
        ids.iter().zip(rays).map(depth_of).collect()
    };
    let mut placed: Vec<(usize, Vec3)> = Vec::with_capacity(ids.len() + known.len());
    for ((&i, li), depth) in ids.iter().zip(rays).zip(depths) {
        if let Some(depth) = depth {
            placed.push((i, li * depth));
        }
    }
    let bounded = placed.len();
    let mut is_known = vec![false; rest.len()];
    known.ids().iter().for_each(|&k| is_known[k] = true);
    placed.retain(|&(i, _)| !is_known[i]);
    placed.extend(known.ids().iter().copied().zip(known.points().iter().copied()));
    let source: Vec<Vec3> = placed.iter().map(|&(i, _)| rest[i]).collect();
    let target: Vec<Vec3> = placed.iter().map(|&(_, p)| p).collect();
    let pose = rigid_fit(&source, &target).map_err(|why| {
        // 80 matches on one pixel read "fewer than 3 particles": say how many had a depth bound
        Error::Underdetermined(format!(
            "from-scratch inference needs at least 3 visible or known particles that are not on one line ({}; \
             {bounded} of the {} visible particles have a finite maximum depth: lines of sight that coincide \
             bound none)",
            why.describe(),
            ids.len()
        ))
    })?;
    let mut shape: Vec<Vec3> = rest.iter().map(|p| pose * nalgebra::Point3::from(*p)).map(|p| p.coords).collect();
    for (i, p) in placed {
        shape[i] = p;
    }
    Ok(shape)
}
