//! The issue-13 engine figures in thread CPU time, for a machine shared with
//! other jobs: wall time there counts the time the thread waits for a core,
//! CPU time (`CLOCK_THREAD_CPUTIME_ID`) does not (it still includes the cache
//! and core contention of the neighbours).
//!
//! * `projection/N`: one serial pass of eq. (2) over every constraint of an
//!   N-particle grid (`project_packed(x, 1, usize::MAX)`), jittered rest
//!   shape; printed per projection (time / number of constraints): the
//!   kernel cost per constraint projection of issue 13;
//! * `iteration/80_all_visible`: Algorithm 1 on the 10 x 8 sheet, every
//!   particle visible, 2 solver passes, 100 iterations (ε = 0), per iteration;
//! * `iteration/10000_1_thread`: the 100 x 100 grid, 3 visible particles,
//!   two gripped patches, 100 iterations, in a 1-thread rayon pool, per
//!   iteration (the `tracker` bench's `big/10000_particles_threads/1`).
//!
//! * `skeleton/N` (AVX-512 only): the kernel's loads and stores of a pass in
//!   group order without its arithmetic (the floor that memory traffic sets
//!   without the lone thread's cache blocking);
//! * with `CPU_TIME_SWEEP=1`: `projection/N` for grids of 400 to 40,000
//!   particles instead of the iterations (how the cost per projection grows
//!   as the particles leave the L1 and L2 caches).
//!
//! Each figure is the median over 21 samples of at least 5 ms each, after a
//! warm-up; wall time is printed beside it. Run:
//! `cargo bench -p pbd_core --bench cpu_time`.

use std::hint::black_box;
use std::time::Instant;

use pbd_core::packed::{pack, Packed};
use pbd_core::{Constraints, KnownPoints, Observations, Template, Tracker, TrackerParams, Vec3};
use rand::{rngs::StdRng, Rng, SeedableRng};

#[path = "../tests/common/mod.rs"]
mod common;
use common::bend;

const SAMPLES: usize = 21;
const MIN_SAMPLE_S: f64 = 0.005;

/// CPU time of the calling thread, seconds.
fn thread_cpu_s() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid clock id and a valid out-pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &raw mut t) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median CPU and wall seconds per call of `f` divided by `units`.
fn measure(name: &str, units: f64, unit: &str, mut f: impl FnMut()) {
    let start = thread_cpu_s();
    let mut calls = 0_usize;
    while thread_cpu_s() - start < 0.2 || calls < 3 {
        f();
        calls += 1;
    }
    let per_sample = ((MIN_SAMPLE_S / ((thread_cpu_s() - start) / calls as f64)).ceil() as usize).max(1);
    let (mut cpu, mut wall) = (Vec::new(), Vec::new());
    for _ in 0..SAMPLES {
        let (c0, w0) = (thread_cpu_s(), Instant::now());
        for _ in 0..per_sample {
            f();
        }
        let scale = 1e9 / (per_sample as f64 * units);
        cpu.push((thread_cpu_s() - c0) * scale);
        wall.push(w0.elapsed().as_secs_f64() * scale);
    }
    println!("{name:<28} {:>10.3} ns/{unit} CPU  {:>10.3} ns/{unit} wall", median(cpu), median(wall));
}

fn grid(rows: usize, cols: usize) -> Template {
    Template::grid(rows, cols, 0.297, 0.210, 1.0).expect("valid grid")
}

fn projection(rows: usize, cols: usize) {
    let t = grid(rows, cols);
    let c = Constraints::from_template(&t);
    let mut rng = StdRng::seed_from_u64(1);
    let x: Vec<Vec3> = t
        .rest()
        .iter()
        .map(|p| p + Vec3::from_fn(|_, _| rng.random_range(-0.002..0.002)) + Vec3::new(0.0, 0.0, 0.5))
        .collect();
    let mut packed = vec![Packed::default(); x.len()];
    pack(&x, &mut packed);
    measure(&format!("projection/{}", t.len()), c.len() as f64, "projection", || {
        c.project_packed(black_box(&mut packed), 1, usize::MAX);
    });
    #[cfg(target_arch = "x86_64")]
    if pbd_core::packed::Kernel::active() == pbd_core::packed::Kernel::Avx512 {
        let steps = skeleton::steps(&c);
        measure(&format!("skeleton/{}", t.len()), c.len() as f64, "projection", || {
            // SAFETY: AVX-512 is available; the steps' particles are in bounds and distinct within a step.
            unsafe { skeleton::pass(black_box(&mut packed), &steps) };
        });
    }
}

/// The AVX-512 kernel's memory traffic without its arithmetic: per step of 8
/// constraints the same 16 loads, 8 inserts, 8 extracts and 16 stores (each
/// pair's particles swapped), group after group; a group's tail is left out.
#[cfg(target_arch = "x86_64")]
mod skeleton {
    use std::arch::x86_64::{
        _mm256_load_pd, _mm256_store_pd, _mm512_castpd256_pd512, _mm512_castpd512_pd256, _mm512_extractf64x4_pd,
        _mm512_insertf64x4,
    };

    use pbd_core::packed::Packed;
    use pbd_core::Constraints;

    /// Every group's full steps of 8 pairs of particle indices.
    pub fn steps(c: &Constraints) -> Vec<[[usize; 2]; 8]> {
        let mut steps = Vec::new();
        for g in c.groups() {
            let ks: Vec<usize> = g.clone().collect();
            steps.extend(ks.chunks_exact(8).map(|s| std::array::from_fn(|k| c.pair(s[k]))));
        }
        steps
    }

    /// One pass of the skeleton.
    ///
    /// # Safety
    /// AVX-512 F is available; the indices are in bounds and distinct within a step.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn pass(x: &mut [Packed], steps: &[[[usize; 2]; 8]]) {
        let x = x.as_mut_ptr().cast::<f64>();
        for s in steps {
            let at = |k: usize, side: usize| x.wrapping_add(4 * s[k][side]);
            // SAFETY: guaranteed by the caller; particles are 32-byte aligned.
            unsafe {
                for m in [0, 1, 4, 5] {
                    let a = _mm512_insertf64x4::<1>(
                        _mm512_castpd256_pd512(_mm256_load_pd(at(m, 0))),
                        _mm256_load_pd(at(m + 2, 0)),
                    );
                    let b = _mm512_insertf64x4::<1>(
                        _mm512_castpd256_pd512(_mm256_load_pd(at(m, 1))),
                        _mm256_load_pd(at(m + 2, 1)),
                    );
                    _mm256_store_pd(at(m, 0), _mm512_castpd512_pd256(b));
                    _mm256_store_pd(at(m + 2, 0), _mm512_extractf64x4_pd::<1>(b));
                    _mm256_store_pd(at(m, 1), _mm512_castpd512_pd256(a));
                    _mm256_store_pd(at(m + 2, 1), _mm512_extractf64x4_pd::<1>(a));
                }
            }
        }
    }
}

fn observe(truth: &[Vec3], ids: Vec<usize>) -> Observations {
    let rays: Vec<Vec3> = ids.iter().map(|&i| truth[i]).collect();
    Observations::new(ids, &rays, truth.len()).expect("valid observations")
}

fn iterations(name: &str, rows: usize, cols: usize, visible: Vec<usize>, known_ids: &[usize]) {
    let template = grid(rows, cols);
    let params = TrackerParams { max_iters: 100, solver_iters: 2, eps_m: 0.0, damping: 0.2 };
    let mut tracker = Tracker::new(&template, params).expect("tracker");
    let truth = bend(template.rest(), 8.0, 0.5);
    let start = bend(template.rest(), 0.0, 0.5);
    let obs = observe(&truth, visible);
    let known = KnownPoints::new(known_ids.to_vec(), known_ids.iter().map(|&i| truth[i]).collect(), truth.len())
        .expect("known points");
    // Measured on the pool's thread, so that its CPU time is the one counted.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    pool.install(|| {
        measure(name, 100.0, "iteration", || {
            tracker.reset(&start).expect("reset");
            let out = tracker.track(&obs, &known).expect("track");
            assert_eq!(out.iterations, 100);
            black_box(out);
        });
    });
}

fn main() {
    println!("kernel: {:?}; load average {}", pbd_core::packed::Kernel::active(), load());
    projection(8, 10);
    if std::env::var_os("CPU_TIME_SWEEP").is_some() {
        for side in [20, 32, 45, 64, 90, 128, 200] {
            projection(side, side);
        }
        return;
    }
    projection(100, 100);
    iterations("iteration/80_all_visible", 8, 10, (0..80).collect(), &[]);
    let patches: Vec<usize> = [0, 98]
        .into_iter()
        .flat_map(|c0| [49 * 100 + c0, 49 * 100 + c0 + 1, 50 * 100 + c0, 50 * 100 + c0 + 1])
        .collect();
    let mut rng = StdRng::seed_from_u64(3);
    let mut visible = rand::seq::index::sample(&mut rng, 10_000, 3).into_vec();
    visible.sort_unstable();
    iterations("iteration/10000_1_thread", 100, 100, visible, &patches);
    println!("load average {}", load());
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg").map(|s| s.split(' ').next().unwrap_or("?").to_owned()).unwrap_or_default()
}
