//! Particles padded to four doubles, and the projection kernel of eq. (2)
//! on them.
//!
//! A particle is stored as `[x, y, z, 0]`, 32-byte aligned, so that one
//! 256-bit load or store moves a whole particle.
//!
//! ## The kernel without square root or division
//! With d = x_i - x_j and r = 1/|d|, eq. (2) is Δx_i = -f d, Δx_j = +f d with
//! f = s α (|d| - l)/|d| = s α (1 - l r). r comes from an estimate refined by
//! Newton steps for 1/√σ (σ = |d|²): r ← r (3/2 - σ/2 · r²), each of which
//! squares the relative error (e' = -3/2 e² - 1/2 e³), three FMA-unit
//! instructions instead of the divider's ~20-cycle sqrt and division.
//! * portable and AVX2+FMA: the estimate is the bit trick
//!   r₀ = bits⁻¹(0x5FE6EB50C7B537A9 - bits(σ)/2) (relative error < 3.5 %),
//!   then 4 steps: 3.5e-2 → 1.8e-3 → 5e-6 → 4e-11 → 2e-21, below rounding;
//! * AVX-512 (F + VL + DQ): `vrsqrt14pd` (relative error |δ| < 2⁻¹⁴), then
//!   one Newton step r₁ = r₀ (3/2 - σ/2 · r₀²), folded into f as
//!   f = g - (g l r₀)(3/2 - (σ/2) r₀²) (g = s α): a multiply, an FMA and the
//!   final FMA after the estimate, the shortest chain to f, which sets the
//!   pass time (each colour group waits for the previous one's stores).
//!
//! **Why one step is exact enough on AVX-512.** The step leaves
//! r₁ = r (1 - 3/2 δ² - 1/2 δ³): always at or below 1/|d|, by less than
//! 3/2 · 2⁻²⁸ ≈ 5.6e-9 relative. f = s α (1 - l r₁) is then the exact
//! correction of eq. (2) for a rest length l' = l r₁ |d| ∈ [l (1 - 5.6e-9), l]
//! (l' depends on |d| only through the estimate, which is the same for a
//! given |d|², so it is a fixed, deterministic perturbation of l): every
//! constraint is held at most 5.6 nm per metre short of its rest length, 0.17 nm
//! on the 10 x 8 A4 sheet's 3 cm edges, 1.7 nm across the sheet: 10⁴ below
//! the tracker's default ε (1e-5 m RMS velocity), 10⁵ below what 1 px means at
//! 0.5 m. A third-order correction (the previous kernel: r to within a few ulp)
//! cost two more FMAs and 5 cycles on that chain, 10-12 % of the projection
//! time (benches/README.md). The two other paths keep full precision.
//!
//! Portable and AVX2 give r = 1/|d| to within a few ulp, so f matches the
//! sqrt/divide form to within rounding: |Δf| ≲ 4 ε s α for the same inputs;
//! on AVX-512 |Δf| ≤ s α (l/|d|) 5.6e-9 + rounding, so a projection moves a
//! particle by at most s α l · 5.6e-9 more or less than the sqrt/divide form
//! (tested). The AVX2
//! path performs exactly the portable path's operations in the same order
//! (|d|² as (d_x² + d_y²) + (d_z² + 0), the same FMAs), so the two agree bit
//! for bit. Results are deterministic for a given path and thread count:
//! every constraint goes through the same operations whether it falls in a
//! full vector step or in a group's tail (tested for every split). Constraints shorter than √(1e-300) m have no
//! direction and are skipped (as before: |d| = 0 was skipped). The path is
//! chosen at run time from the CPU's features ([`Kernel::active`]).

use crate::template::Vec3;

/// One particle, `[x, y, z, 0]`, metres.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(32))]
pub struct Packed(pub [f64; 4]);

impl Packed {
    /// Packs a position.
    #[inline]
    pub fn new(v: &Vec3) -> Self {
        Self([v.x, v.y, v.z, 0.0])
    }

    /// The position.
    #[inline]
    pub fn vec3(&self) -> Vec3 {
        Vec3::new(self.0[0], self.0[1], self.0[2])
    }

    /// `self + other * k`, lane by lane.
    #[inline]
    #[must_use]
    pub fn add_scaled(&self, other: &Self, k: f64) -> Self {
        Self(std::array::from_fn(|c| self.0[c] + other.0[c] * k))
    }

    /// `self - other`, lane by lane.
    #[inline]
    #[must_use]
    pub fn sub(&self, other: &Self) -> Self {
        Self(std::array::from_fn(|c| self.0[c] - other.0[c]))
    }

    /// Squared length, summed as (x² + y²) + (z² + 0²).
    #[inline]
    pub fn norm_squared(&self) -> f64 {
        let [x, y, z, w] = self.0;
        (x * x + y * y) + (z * z + w * w)
    }

    /// The foot of the perpendicular on the unit line of sight `l`, eq. (3).
    #[inline]
    #[must_use]
    pub fn onto_ray(&self, l: &Vec3) -> Self {
        let along = l.x * self.0[0] + l.y * self.0[1] + l.z * self.0[2];
        Self([l.x * along, l.y * along, l.z * along, 0.0])
    }
}

/// Copies positions into packed particles (same length).
pub fn pack(src: &[Vec3], dst: &mut [Packed]) {
    dst.iter_mut().zip(src).for_each(|(d, s)| *d = Packed::new(s));
}

/// Copies packed particles back into positions (same length).
pub fn unpack(src: &[Packed], dst: &mut [Vec3]) {
    dst.iter_mut().zip(src).for_each(|(d, s)| *d = s.vec3());
}

/// |d|² at or below this (m²) gives no direction: the constraint is skipped.
const MIN_SQUARED_LENGTH: f64 = 1e-300;
/// The bit-trick estimate of 1/√σ for doubles (Lomont's constant).
const RSQRT_MAGIC: u64 = 0x5FE6_EB50_C7B5_37A9;

/// Which implementation of the kernel runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// Scalar code, any CPU.
    Portable,
    /// Four constraints per step, x86-64 with AVX2 and FMA.
    Avx2,
    /// Eight constraints per step, x86-64 with AVX-512 F, VL and DQ.
    Avx512,
}

impl Kernel {
    /// The fastest kernel this CPU supports.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx512f") && has!("avx512vl") && has!("avx512dq") {
                return Self::Avx512;
            }
            if has!("avx2") && has!("fma") {
                return Self::Avx2;
            }
        }
        Self::Portable
    }

    /// Whether this CPU can run `self`.
    pub fn is_supported(self) -> bool {
        matches!(
            (self, Self::detect()),
            (Self::Portable, _) | (Self::Avx2, Self::Avx2 | Self::Avx512) | (Self::Avx512, Self::Avx512)
        )
    }

    /// The kernel the solver uses: [`Self::detect`], unless the environment
    /// variable `PBD_CORE_KERNEL` (read once) names a supported slower one
    /// (`portable`, `avx2`; for benchmarks and tests of the other paths).
    pub fn active() -> Self {
        static ACTIVE: std::sync::OnceLock<Kernel> = std::sync::OnceLock::new();
        *ACTIVE.get_or_init(|| {
            let wanted = match std::env::var("PBD_CORE_KERNEL").as_deref() {
                Ok("portable") => Some(Self::Portable),
                Ok("avx2") => Some(Self::Avx2),
                Ok("avx512") => Some(Self::Avx512),
                _ => None,
            };
            wanted.filter(|k| k.is_supported()).unwrap_or_else(Self::detect)
        })
    }

    /// Eq. (2) on constraints of one colour group with gain s·α, with this
    /// kernel. Constraint k joins the particles at `x` + `offsets[k][0]` and
    /// `x` + `offsets[k][1]` doubles ([`offset`]: 4 times the particle index,
    /// so that an address is one scaled-index load) and has rest length `rest[k]`.
    ///
    /// # Safety
    /// The CPU supports `self` ([`Self::is_supported`]); `x` points to
    /// particles covering every offset; the pairs are vertex-disjoint and no
    /// other thread touches their particles meanwhile.
    #[inline]
    pub(crate) unsafe fn project(self, x: *mut Packed, offsets: &[[u32; 2]], rest: &[f64], gain: f64) {
        let x = x.cast::<f64>();
        match self {
            // SAFETY (all three): forwarded from the caller.
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => unsafe { avx512::project_range(x, offsets, rest, gain) },
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => unsafe { avx2::project_range(x, offsets, rest, gain) },
            _ => unsafe { project_scalar(x, offsets, rest, gain) },
        }
    }
}

/// The kernels' address of particle `index`: its offset in doubles from the
/// first particle.
///
/// # Panics
/// If the offset does not fit in a `u32` (more than 2³⁰ particles).
pub(crate) fn offset(index: usize) -> u32 {
    u32::try_from(4 * index).expect("at most 2^30 particles")
}

/// Eq. (2) on constraints of one colour group with gain s·α, with
/// [`Kernel::active`].
///
/// # Safety
/// As [`Kernel::project`] without the CPU condition.
#[inline]
pub(crate) unsafe fn project_range(x: *mut Packed, offsets: &[[u32; 2]], rest: &[f64], gain: f64) {
    // SAFETY: the active kernel is supported; the rest is the caller's.
    unsafe { Kernel::active().project(x, offsets, rest, gain) };
}

/// Eq. (2) on `pieces` in order, each (group, range of constraints) with
/// the group's gain, with [`Kernel::active`]: one dispatch for all of them,
/// and on AVX-512 one loop that keeps the kernel's constants in registers.
///
/// # Safety
/// As [`Kernel::project`] without the CPU condition, for every piece; the
/// ranges lie within `offsets` and `rest`, the groups within `gains`.
pub(crate) unsafe fn project_pieces(
    x: *mut Packed,
    offsets: &[[u32; 2]],
    rest: &[f64],
    pieces: &[(usize, std::ops::Range<usize>)],
    gains: &[f64],
) {
    let kernel = Kernel::active();
    #[cfg(target_arch = "x86_64")]
    if kernel == Kernel::Avx512 {
        // SAFETY: supported; the rest is the caller's.
        return unsafe { avx512::project_pieces(x.cast(), offsets, rest, pieces, gains) };
    }
    for (g, r) in pieces {
        // SAFETY: supported; the rest is the caller's.
        unsafe { kernel.project(x, &offsets[r.clone()], &rest[r.clone()], gains[*g]) };
    }
}

/// The particle at `offset` doubles from `x`.
///
/// # Safety
/// In bounds and not aliased while the reference lives.
#[inline]
#[allow(clippy::cast_ptr_alignment)] // x is a particle and offsets are multiples of 4 doubles: 32-byte aligned
unsafe fn at<'a>(x: *mut f64, offset: u32) -> &'a mut Packed {
    // SAFETY: guaranteed by the caller; particles are 32-byte aligned, offsets multiples of 4.
    unsafe { &mut *x.add(offset as usize).cast::<Packed>() }
}

/// The portable kernel, one constraint at a time.
///
/// # Safety
/// As [`Kernel::project`].
unsafe fn project_scalar(x: *mut f64, offsets: &[[u32; 2]], rest: &[f64], gain: f64) {
    for (&[i, j], &l) in offsets.iter().zip(rest) {
        // SAFETY: guaranteed by the caller (i != j within a group).
        unsafe { project_pair(at(x, i), at(x, j), l, gain) };
    }
}

/// 1/√σ for σ > [`MIN_SQUARED_LENGTH`]: bit-trick estimate and 4 Newton steps.
#[inline]
fn inv_sqrt(sq: f64) -> f64 {
    let half = 0.5 * sq;
    let mut r = f64::from_bits(RSQRT_MAGIC.wrapping_sub(sq.to_bits() >> 1));
    for _ in 0..4 {
        r *= (-half).mul_add(r * r, 1.5);
    }
    r
}

/// Eq. (2) on one pair: Δx_i = -f d, Δx_j = +f d, f = s α (1 - l/|d|).
#[inline]
fn project_pair(a: &mut Packed, b: &mut Packed, rest: f64, gain: f64) {
    let d = a.sub(b);
    let sq = d.norm_squared();
    if sq > MIN_SQUARED_LENGTH {
        let f = (-(gain * rest)).mul_add(inv_sqrt(sq), gain);
        *a = Packed(std::array::from_fn(|c| (-f).mul_add(d.0[c], a.0[c])));
        *b = Packed(std::array::from_fn(|c| f.mul_add(d.0[c], b.0[c])));
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::{
        __m256d, _mm256_add_pd, _mm256_and_pd, _mm256_castpd_si256, _mm256_castsi256_pd, _mm256_cmp_pd,
        _mm256_fmadd_pd, _mm256_fnmadd_pd, _mm256_hadd_pd, _mm256_load_pd, _mm256_loadu_pd, _mm256_mul_pd,
        _mm256_permute2f128_pd, _mm256_permute4x64_pd, _mm256_set1_epi64x, _mm256_set1_pd, _mm256_srli_epi64,
        _mm256_store_pd, _mm256_sub_epi64, _mm256_sub_pd, _CMP_GT_OQ,
    };

    use super::{at, project_pair, MIN_SQUARED_LENGTH, RSQRT_MAGIC};

    /// [`super::inv_sqrt`] on four lanes, the same operations.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn inv_sqrt(sq: __m256d) -> __m256d {
        let half = _mm256_mul_pd(_mm256_set1_pd(0.5), sq);
        let magic = _mm256_set1_epi64x(RSQRT_MAGIC as i64);
        let mut r = _mm256_castsi256_pd(_mm256_sub_epi64(magic, _mm256_srli_epi64::<1>(_mm256_castpd_si256(sq))));
        let three_halves = _mm256_set1_pd(1.5);
        for _ in 0..4 {
            r = _mm256_mul_pd(r, _mm256_fnmadd_pd(half, _mm256_mul_pd(r, r), three_halves));
        }
        r
    }

    /// [`super::Kernel::project`] with four constraints per step.
    ///
    /// # Safety
    /// AVX2 and FMA are available; otherwise as [`super::Kernel::project`].
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn project_range(x: *mut f64, offsets: &[[u32; 2]], rest: &[f64], gain: f64) {
        let (quads, tail) = offsets.as_chunks::<4>();
        let (rest4, rest_tail) = rest.as_chunks::<4>();
        let g = _mm256_set1_pd(gain);
        let tiny = _mm256_set1_pd(MIN_SQUARED_LENGTH);
        // No closures in here: they would not inherit the target features.
        for (q, l) in quads.iter().zip(rest4) {
            // SAFETY: the 8 particles are distinct, in bounds and 32-byte aligned (guaranteed by the caller).
            unsafe {
                let at = |k: usize, side: usize| x.add(q[k][side] as usize);
                let (i0, j0, i1, j1) = (at(0, 0), at(0, 1), at(1, 0), at(1, 1));
                let (i2, j2, i3, j3) = (at(2, 0), at(2, 1), at(3, 0), at(3, 1));
                let (a0, b0, a1, b1) = (_mm256_load_pd(i0), _mm256_load_pd(j0), _mm256_load_pd(i1), _mm256_load_pd(j1));
                let (a2, b2, a3, b3) = (_mm256_load_pd(i2), _mm256_load_pd(j2), _mm256_load_pd(i3), _mm256_load_pd(j3));
                let (d0, d1) = (_mm256_sub_pd(a0, b0), _mm256_sub_pd(a1, b1));
                let (d2, d3) = (_mm256_sub_pd(a2, b2), _mm256_sub_pd(a3, b3));
                // (dx² + dy², ...) pairwise, then (dx² + dy²) + (dz² + 0) per constraint
                let t0 = _mm256_hadd_pd(_mm256_mul_pd(d0, d0), _mm256_mul_pd(d1, d1));
                let t1 = _mm256_hadd_pd(_mm256_mul_pd(d2, d2), _mm256_mul_pd(d3, d3));
                let sq = _mm256_add_pd(_mm256_permute2f128_pd(t0, t1, 0x20), _mm256_permute2f128_pd(t0, t1, 0x31));
                let gl = _mm256_mul_pd(g, _mm256_loadu_pd(l.as_ptr()));
                let f = _mm256_fnmadd_pd(gl, inv_sqrt(sq), g);
                let f = _mm256_and_pd(f, _mm256_cmp_pd(sq, tiny, _CMP_GT_OQ));
                let (f0, f1) = (_mm256_permute4x64_pd(f, 0x00), _mm256_permute4x64_pd(f, 0x55));
                let (f2, f3) = (_mm256_permute4x64_pd(f, 0xAA), _mm256_permute4x64_pd(f, 0xFF));
                _mm256_store_pd(i0, _mm256_fnmadd_pd(f0, d0, a0));
                _mm256_store_pd(j0, _mm256_fmadd_pd(f0, d0, b0));
                _mm256_store_pd(i1, _mm256_fnmadd_pd(f1, d1, a1));
                _mm256_store_pd(j1, _mm256_fmadd_pd(f1, d1, b1));
                _mm256_store_pd(i2, _mm256_fnmadd_pd(f2, d2, a2));
                _mm256_store_pd(j2, _mm256_fmadd_pd(f2, d2, b2));
                _mm256_store_pd(i3, _mm256_fnmadd_pd(f3, d3, a3));
                _mm256_store_pd(j3, _mm256_fmadd_pd(f3, d3, b3));
            }
        }
        for (&[i, j], &l) in tail.iter().zip(rest_tail) {
            // SAFETY: guaranteed by the caller (i != j within a group).
            unsafe { project_pair(at(x, i), at(x, j), l, gain) };
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::{
        __m256d, __m512d, _mm256_add_pd, _mm256_fmadd_pd, _mm256_fnmadd_pd, _mm256_load_pd, _mm256_loadu_pd,
        _mm256_mul_pd, _mm256_permute2f128_pd, _mm256_permute4x64_pd, _mm256_set1_pd, _mm256_store_pd, _mm256_sub_pd,
        _mm256_unpackhi_pd, _mm256_unpacklo_pd, _mm512_add_pd, _mm512_castpd256_pd512, _mm512_castpd512_pd256,
        _mm512_cmp_pd_mask, _mm512_extractf64x4_pd, _mm512_fmadd_pd, _mm512_fnmadd_pd, _mm512_insertf64x4,
        _mm512_loadu_pd, _mm512_maskz_fnmadd_pd, _mm512_mul_pd, _mm512_permutexvar_pd, _mm512_rsqrt14_pd,
        _mm512_set1_pd, _mm512_setr_epi64, _mm512_shuffle_f64x2, _mm512_sub_pd, _mm512_unpackhi_pd, _mm512_unpacklo_pd,
        _mm512_zextpd128_pd512, _mm512_zextpd256_pd512, _mm_cvtsd_f64, _mm_loadu_pd, _mm_mul_pd, _mm_rsqrt14_sd,
        _mm_set1_pd, _mm_set_sd, _mm_setzero_pd, _CMP_GT_OQ,
    };

    use super::{at, Packed, MIN_SQUARED_LENGTH};

    /// [`super::Kernel::project`] with eight constraints per step, then the
    /// last `len % 8` four, two and one at a time ([`quad`], [`pair`],
    /// [`single`]), each with the same operations in the same order
    /// (`vrsqrt14sd` is `vrsqrt14pd` on one lane), so that a constraint's
    /// result does not depend on where a group is split between threads.
    ///
    /// # Safety
    /// AVX-512 F, VL and DQ are available; otherwise as [`super::Kernel::project`].
    #[inline]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
    pub(super) unsafe fn project_range(x: *mut f64, offsets: &[[u32; 2]], rest: &[f64], gain: f64) {
        let (octs, tail) = offsets.as_chunks::<8>();
        let (rest8, rest_tail) = rest.as_chunks::<8>();
        for (o, l) in octs.iter().zip(rest8) {
            // SAFETY: 16 distinct, aligned particles no other thread touches (guaranteed by the caller).
            unsafe { step(x, o, l, gain) };
        }
        let (quads, singles) = tail.as_chunks::<4>();
        let (rest4, rest_singles) = rest_tail.as_chunks::<4>();
        for (o, l) in quads.iter().zip(rest4) {
            // SAFETY: 8 distinct, aligned particles no other thread touches (guaranteed by the caller).
            unsafe { quad(x, o, l, gain) };
        }
        let (pairs, singles) = singles.as_chunks::<2>();
        let (rest2, rest_singles) = rest_singles.as_chunks::<2>();
        for (o, l) in pairs.iter().zip(rest2) {
            // SAFETY: 4 distinct, aligned particles no other thread touches (guaranteed by the caller).
            unsafe { pair(x, o, l, gain) };
        }
        for (&[i, j], &l) in singles.iter().zip(rest_singles) {
            // SAFETY: distinct, in bounds, not touched by another thread (guaranteed by the caller).
            unsafe { single(at(x, i), at(x, j), l, gain) };
        }
    }

    /// [`super::project_pieces`] on AVX-512.
    ///
    /// # Safety
    /// AVX-512 F, VL and DQ are available; otherwise as [`super::project_pieces`].
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
    pub(super) unsafe fn project_pieces(
        x: *mut f64,
        offsets: &[[u32; 2]],
        rest: &[f64],
        pieces: &[(usize, std::ops::Range<usize>)],
        gains: &[f64],
    ) {
        for (g, r) in pieces {
            // SAFETY: forwarded from the caller.
            unsafe { project_range(x, &offsets[r.clone()], &rest[r.clone()], gains[*g]) };
        }
    }

    /// f = s α (1 - l r₁) of eq. (2) for eight constraints from σ = |d|² and
    /// s α l, r₁ the estimate of 1/|d| after one Newton step (the module docs
    /// say why one is enough); 0 where σ ≤ [`MIN_SQUARED_LENGTH`] (no direction).
    /// Written as g - (g l r₀)(3/2 - (σ/2) r₀²), so that three dependent
    /// operations follow the estimate.
    #[inline]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
    fn factor(sq: __m512d, gl: __m512d, g: __m512d) -> __m512d {
        let r0 = _mm512_rsqrt14_pd(sq);
        let t = _mm512_fnmadd_pd(_mm512_mul_pd(_mm512_set1_pd(0.5), sq), _mm512_mul_pd(r0, r0), _mm512_set1_pd(1.5));
        let a = _mm512_mul_pd(gl, r0);
        let valid = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(sq, _mm512_set1_pd(MIN_SQUARED_LENGTH));
        _mm512_maskz_fnmadd_pd(valid, a, t, g)
    }

    /// [`factor`] on one constraint: the same operations on one lane.
    #[inline]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
    fn factor_one(sq: f64, gl: f64, g: f64) -> f64 {
        let r0 = _mm_cvtsd_f64(_mm_rsqrt14_sd(_mm_setzero_pd(), _mm_set_sd(sq)));
        let t = (-(0.5 * sq)).mul_add(r0 * r0, 1.5);
        let a = gl * r0;
        if sq > MIN_SQUARED_LENGTH {
            (-a).mul_add(t, g)
        } else {
            0.0
        }
    }

    /// One constraint with the operations of [`step`].
    #[inline]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
    fn single(a: &mut Packed, b: &mut Packed, rest: f64, gain: f64) {
        let [x, y, z, w] = a.sub(b).0;
        let f = factor_one(y.mul_add(y, x * x) + w.mul_add(w, z * z), gain * rest, gain);
        let d = [x, y, z, w];
        *a = Packed(std::array::from_fn(|c| (-f).mul_add(d[c], a.0[c])));
        *b = Packed(std::array::from_fn(|c| f.mul_add(d[c], b.0[c])));
    }

    /// Four constraints of a group's tail with the operations of [`step`] on
    /// one particle per 256-bit register (the same result for each
    /// constraint; about half the instructions of four [`single`]s).
    ///
    /// # Safety
    /// AVX-512 F, VL and DQ are available; the 8 particles are distinct,
    /// in bounds and 32-byte aligned.
    #[inline]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
    unsafe fn quad(x: *mut f64, o: &[[u32; 2]; 4], l: &[f64; 4], gain: f64) {
        let at = |k: usize, side: usize| x.wrapping_add(o[k][side] as usize);
        // SAFETY: guaranteed by the caller.
        unsafe {
            let a: [__m256d; 4] = std::array::from_fn(|k| _mm256_load_pd(at(k, 0)));
            let b: [__m256d; 4] = std::array::from_fn(|k| _mm256_load_pd(at(k, 1)));
            let d: [__m256d; 4] = std::array::from_fn(|k| _mm256_sub_pd(a[k], b[k]));
            // [dx, dx', dz, dz'] and [dy, dy', 0, 0]: (dx² + dy², ...) and (dz² + 0², ...) as in `step`.
            let sum = |u: __m256d, v: __m256d| {
                let (lo, hi) = (_mm256_unpacklo_pd(u, v), _mm256_unpackhi_pd(u, v));
                _mm256_fmadd_pd(hi, hi, _mm256_mul_pd(lo, lo))
            };
            let (s01, s23) = (sum(d[0], d[1]), sum(d[2], d[3]));
            let sq = _mm256_add_pd(_mm256_permute2f128_pd::<0x20>(s01, s23), _mm256_permute2f128_pd::<0x31>(s01, s23));
            let gl = _mm256_mul_pd(_mm256_set1_pd(gain), _mm256_loadu_pd(l.as_ptr()));
            // The upper lanes are zero: no direction, f = 0 there.
            let f = factor(_mm512_zextpd256_pd512(sq), _mm512_zextpd256_pd512(gl), _mm512_set1_pd(gain));
            let f = _mm512_castpd512_pd256(f);
            let spread = [
                _mm256_permute4x64_pd::<0x00>(f),
                _mm256_permute4x64_pd::<0x55>(f),
                _mm256_permute4x64_pd::<0xAA>(f),
                _mm256_permute4x64_pd::<0xFF>(f),
            ];
            for k in 0..4 {
                _mm256_store_pd(at(k, 0), _mm256_fnmadd_pd(spread[k], d[k], a[k]));
            }
            for k in 0..4 {
                _mm256_store_pd(at(k, 1), _mm256_fmadd_pd(spread[k], d[k], b[k]));
            }
        }
    }

    /// Two constraints with the operations of [`quad`] (and of [`step`]).
    ///
    /// # Safety
    /// AVX-512 F, VL and DQ are available; the 4 particles are distinct,
    /// in bounds and 32-byte aligned.
    #[inline]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
    unsafe fn pair(x: *mut f64, o: &[[u32; 2]; 2], l: &[f64; 2], gain: f64) {
        let at = |k: usize, side: usize| x.wrapping_add(o[k][side] as usize);
        // SAFETY: guaranteed by the caller.
        unsafe {
            let a: [__m256d; 2] = std::array::from_fn(|k| _mm256_load_pd(at(k, 0)));
            let b: [__m256d; 2] = std::array::from_fn(|k| _mm256_load_pd(at(k, 1)));
            let d: [__m256d; 2] = std::array::from_fn(|k| _mm256_sub_pd(a[k], b[k]));
            let (lo, hi) = (_mm256_unpacklo_pd(d[0], d[1]), _mm256_unpackhi_pd(d[0], d[1]));
            let s = _mm256_fmadd_pd(hi, hi, _mm256_mul_pd(lo, lo));
            // (xy + zw, xy' + zw', zw + xy, zw' + xy'): |d|² of both in the low lanes (addition commutes).
            let sq = _mm256_add_pd(s, _mm256_permute2f128_pd::<0x01>(s, s));
            let gl = _mm_mul_pd(_mm_set1_pd(gain), _mm_loadu_pd(l.as_ptr()));
            let f = factor(_mm512_zextpd256_pd512(sq), _mm512_zextpd128_pd512(gl), _mm512_set1_pd(gain));
            let f = _mm512_castpd512_pd256(f);
            let spread = [_mm256_permute4x64_pd::<0x00>(f), _mm256_permute4x64_pd::<0x55>(f)];
            for k in 0..2 {
                _mm256_store_pd(at(k, 0), _mm256_fnmadd_pd(spread[k], d[k], a[k]));
                _mm256_store_pd(at(k, 1), _mm256_fmadd_pd(spread[k], d[k], b[k]));
            }
        }
    }

    /// The constraint in the low half of register `m` of a step; constraint
    /// `low(m) + 2` is in its high half.
    const fn low(m: usize) -> usize {
        m + 2 * (m / 2)
    }

    /// One step of eight constraints between the particles at `x + o[k][0]`
    /// and `x + o[k][1]` (offsets in doubles), two constraints per 512-bit
    /// register: register m holds constraints [`low`]`(m)` and `low(m) + 2`
    /// (0 and 2, 1 and 3, 4 and 6, 5 and 7), so that |d|² comes out in
    /// constraint order. (Tried: one particle per 256-bit register, |d|²
    /// gathered into one 512-bit register and f broadcast back from memory,
    /// which avoids the inserts and extracts: 12 % slower at 10,000
    /// particles; the loads of step k + 1 issued before the stores of step k
    /// (software pipelining): 15 % slower; the tail as one more step padded
    /// with zero-length pairs instead of [`single`]: no faster; prefetching
    /// the particles of a later step: 5-10 % slower. benches/README.md has
    /// where the time goes.)
    ///
    /// # Safety
    /// AVX-512 F, VL and DQ are available; the 16 particles are distinct,
    /// in bounds and 32-byte aligned.
    #[inline]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
    unsafe fn step(x: *mut f64, o: &[[u32; 2]; 8], l: &[f64; 8], gain: f64) {
        let g = _mm512_set1_pd(gain);
        let at = |k: usize, side: usize| x.wrapping_add(o[k][side] as usize);
        // SAFETY: guaranteed by the caller.
        unsafe {
            let mut a = [_mm512_set1_pd(0.0); 4];
            let mut b = [_mm512_set1_pd(0.0); 4];
            let mut d = [_mm512_set1_pd(0.0); 4];
            for m in 0..4 {
                let c = low(m);
                let lo = _mm512_castpd256_pd512(_mm256_load_pd(at(c, 0)));
                a[m] = _mm512_insertf64x4::<1>(lo, _mm256_load_pd(at(c + 2, 0)));
                let lo = _mm512_castpd256_pd512(_mm256_load_pd(at(c, 1)));
                b[m] = _mm512_insertf64x4::<1>(lo, _mm256_load_pd(at(c + 2, 1)));
                d[m] = _mm512_sub_pd(a[m], b[m]);
            }
            // Per 128-bit lane, two constraints: [dx, dx'] and [dy, dy'], or [dz, dz'] and [0, 0];
            // dx² + dy² and dz² + 0² as one multiply and one FMA.
            let sum = |u: __m512d, v: __m512d| {
                let (lo, hi) = (_mm512_unpacklo_pd(u, v), _mm512_unpackhi_pd(u, v));
                _mm512_fmadd_pd(hi, hi, _mm512_mul_pd(lo, lo))
            };
            let (s01, s23) = (sum(d[0], d[1]), sum(d[2], d[3]));
            let xy = _mm512_shuffle_f64x2::<0b10_00_10_00>(s01, s23);
            let zw = _mm512_shuffle_f64x2::<0b11_01_11_01>(s01, s23);
            let sq = _mm512_add_pd(xy, zw);
            let gl = _mm512_mul_pd(g, _mm512_loadu_pd(l.as_ptr()));
            let f = factor(sq, gl, g);
            let spread = |c: i64| _mm512_permutexvar_pd(_mm512_setr_epi64(c, c, c, c, c + 2, c + 2, c + 2, c + 2), f);
            let mut na = [_mm512_set1_pd(0.0); 4];
            let mut nb = [_mm512_set1_pd(0.0); 4];
            for m in 0..4 {
                let fm = spread(low(m) as i64);
                (na[m], nb[m]) = (_mm512_fnmadd_pd(fm, d[m], a[m]), _mm512_fmadd_pd(fm, d[m], b[m]));
            }
            // Each side in constraint order. The j offsets are read again (volatile, so that they are
            // not kept in registers since the loads): 8 offsets stay live across the arithmetic
            // instead of 16, which leaves no spills, whose stores competed with the particles' 16
            // for the one store per cycle.
            for m in [0, 2] {
                let c = low(m);
                _mm256_store_pd(at(c, 0), _mm512_castpd512_pd256(na[m]));
                _mm256_store_pd(at(c + 1, 0), _mm512_castpd512_pd256(na[m + 1]));
                _mm256_store_pd(at(c + 2, 0), _mm512_extractf64x4_pd::<1>(na[m]));
                _mm256_store_pd(at(c + 3, 0), _mm512_extractf64x4_pd::<1>(na[m + 1]));
            }
            let j = |k: usize| x.wrapping_add(std::ptr::read_volatile(&raw const o[k][1]) as usize);
            for m in [0, 2] {
                let c = low(m);
                _mm256_store_pd(j(c), _mm512_castpd512_pd256(nb[m]));
                _mm256_store_pd(j(c + 1), _mm512_castpd512_pd256(nb[m + 1]));
                _mm256_store_pd(j(c + 2), _mm512_extractf64x4_pd::<1>(nb[m]));
                _mm256_store_pd(j(c + 3), _mm512_extractf64x4_pd::<1>(nb[m + 1]));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Kernel, Packed};

    /// 77 disjoint pairs (9 steps of 8 and a tail of 5 for AVX-512, 19 steps of 4 and 1 for AVX2),
    /// lengths and rest lengths varied, one zero-length pair.
    fn case() -> (Vec<Packed>, Vec<[u32; 2]>, Vec<f64>) {
        let mut start: Vec<Packed> = (0..154)
            .map(|i| {
                let t = f64::from(i);
                Packed([0.01 * t, (0.37 * t).sin() * 0.02, 0.5 + (0.11 * t).cos() * 0.01, 0.0])
            })
            .collect();
        start[31] = start[30]; // pair 15 has no direction: skipped
        let pairs: Vec<[u32; 2]> = (0..77).map(|k| [2 * k, 2 * k + 1]).collect();
        let rest: Vec<f64> = (0..77).map(|k| 0.005 + 0.0003 * f64::from(k)).collect();
        (start, pairs, rest)
    }

    /// The case projected by `kernel`, the constraints split into calls of
    /// `chunk` constraints each (as threads split a group).
    fn run_in_chunks(kernel: Kernel, chunk: usize) -> Option<Vec<Packed>> {
        if !kernel.is_supported() {
            return None;
        }
        let (mut x, pairs, rest) = case();
        let offsets: Vec<[u32; 2]> = pairs.iter().map(|p| p.map(|i| super::offset(i as usize))).collect();
        for (o, l) in offsets.chunks(chunk).zip(rest.chunks(chunk)) {
            // SAFETY: supported; pairs are disjoint and in bounds; Vec<Packed> is 32-byte aligned.
            unsafe { kernel.project(x.as_mut_ptr(), o, l, 0.35) };
        }
        assert!(x.iter().all(|p| p.0[3] == 0.0), "{kernel:?}: the padding lane stays zero");
        Some(x)
    }

    fn run(kernel: Kernel) -> Option<Vec<Packed>> {
        run_in_chunks(kernel, usize::MAX)
    }

    /// Each constraint gives the same result whether it falls in a full
    /// step of a vector kernel or in its tail, wherever a group is split.
    #[test]
    fn results_do_not_depend_on_where_a_group_is_split() {
        for kernel in [Kernel::Portable, Kernel::Avx2, Kernel::Avx512] {
            if let Some(whole) = run(kernel) {
                for chunk in [1, 3, 5, 9, 13] {
                    assert_eq!(run_in_chunks(kernel, chunk).unwrap(), whole, "{kernel:?}, chunks of {chunk}");
                }
            }
        }
    }

    /// The sqrt/divide form of eq. (2), the reference for every kernel.
    fn reference() -> Vec<Packed> {
        let (mut x, pairs, rest) = case();
        for (&[i, j], &l) in pairs.iter().zip(&rest) {
            let (a, b) = (x[i as usize].vec3(), x[j as usize].vec3());
            let d = a - b;
            let len = d.norm();
            if len > 0.0 {
                let f = 0.35 * (len - l) / len;
                x[i as usize] = Packed::new(&(a - d * f));
                x[j as usize] = Packed::new(&(b + d * f));
            }
        }
        x
    }

    /// Largest coordinate difference, in units of the positions' ulp (|x| < 1 m).
    fn max_ulps(a: &[Packed], b: &[Packed]) -> f64 {
        let diff = a.iter().zip(b).flat_map(|(p, q)| (0..4).map(move |c| (p.0[c] - q.0[c]).abs()));
        diff.fold(0.0, f64::max) / f64::EPSILON
    }

    #[test]
    fn avx2_and_portable_kernels_agree_bit_for_bit() {
        if let Some(avx2) = run(Kernel::Avx2) {
            assert_eq!(avx2, run(Kernel::Portable).unwrap());
        }
    }

    /// Portable and AVX2 are the sqrt/divide projection to within rounding: 2
    /// ulp of a unit position (4.4e-16 m) here, where one projection moves a
    /// particle by up to 0.35 |d| ≈ 4 mm. AVX-512 (one Newton step) moves each
    /// particle of a pair with rest length l to within s α l · 3/2 · 2⁻²⁸ of it,
    /// plus the same rounding (the module docs).
    #[test]
    fn every_kernel_matches_the_sqrt_divide_form() {
        let reference = reference();
        for kernel in [Kernel::Portable, Kernel::Avx2] {
            if let Some(x) = run(kernel) {
                let ulps = max_ulps(&x, &reference);
                assert!(ulps <= 2.0, "{kernel:?}: {ulps} ulp from the sqrt/divide form");
            }
        }
        if let Some(x) = run(Kernel::Avx512) {
            let (_, pairs, rest) = case();
            for (&[i, j], &l) in pairs.iter().zip(&rest) {
                let bound = 0.35 * l * 1.5 * 2f64.powi(-28) + 2.0 * f64::EPSILON;
                for p in [i, j].map(|k| k as usize) {
                    let off = max_ulps(&x[p..=p], &reference[p..=p]) * f64::EPSILON;
                    assert!(
                        off <= bound,
                        "Avx512: particle {p} is {off:e} m from the sqrt/divide form (bound {bound:e})"
                    );
                }
            }
        }
    }

    #[test]
    fn inverse_square_root_is_exact_to_an_ulp_over_the_range() {
        for e in (-299..=300).step_by(7) {
            for m in [1.0, 1.37, 2.0, 3.99, 7.1] {
                let sq = m * 10f64.powi(e);
                let r = super::inv_sqrt(sq);
                let exact = 1.0 / sq.sqrt();
                assert!((r - exact).abs() <= 2.0 * f64::EPSILON * exact, "1/sqrt({sq}) = {r}, not {exact}");
            }
        }
    }
}
