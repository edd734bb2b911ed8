//! Rigid Procrustes superimposition (Kabsch).
//!
//! Finds the rotation R and translation t minimising Σ_j |R s_j + t - d_j|²
//! for source points s_j and target points d_j. With centred sets s̃, d̃ and
//! H = Σ s̃_j d̃_jᵀ = U Σ Vᵀ, the minimiser is R = V diag(1, 1, det(V Uᵀ)) Uᵀ
//! (the diagonal fixes a reflection) and t = d̄ - R s̄.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

use crate::template::Vec3;

/// Relative size of the second principal extent below which a point set is
/// considered collinear.
const COLLINEAR_TOL: f64 = 1e-9;

/// Why a rigid fit is impossible.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitFailure {
    /// The two sets differ in size.
    LengthMismatch,
    /// Fewer than 3 points.
    TooFew,
    /// The source points are (nearly) on one line: the rotation about it is free.
    Collinear,
    /// A coordinate is NaN or infinite, or so large that the fit overflows.
    NonFinite,
}

impl FitFailure {
    /// A sentence for error messages.
    pub fn describe(self) -> &'static str {
        match self {
            Self::LengthMismatch => "source and target point counts differ",
            Self::TooFew => "fewer than 3 particles",
            Self::Collinear => "its particles are collinear (fewer than 3 non-collinear particles)",
            Self::NonFinite => "a coordinate is NaN, infinite or too large to fit",
        }
    }
}

/// Checks that `points` has at least 3 non-collinear members.
pub fn check_spans_plane(points: &[Vec3]) -> Result<(), FitFailure> {
    if points.len() < 3 {
        return Err(FitFailure::TooFew);
    }
    if points.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(FitFailure::NonFinite);
    }
    let centroid = points.iter().sum::<Vec3>() / points.len() as f64;
    let scatter: Matrix3<f64> = points.iter().map(|p| (p - centroid) * (p - centroid).transpose()).sum();
    let mut ev = scatter.symmetric_eigenvalues();
    ev.as_mut_slice().sort_by(|a, b| b.total_cmp(a));
    if ev[0] <= 0.0 || ev[1] <= COLLINEAR_TOL * ev[0] {
        return Err(FitFailure::Collinear);
    }
    Ok(())
}

/// The rigid transform `target_from_source` that best maps `source` onto `target`.
pub fn rigid_fit(source: &[Vec3], target: &[Vec3]) -> Result<Isometry3<f64>, FitFailure> {
    if source.len() != target.len() {
        return Err(FitFailure::LengthMismatch);
    }
    if source.iter().chain(target).any(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(FitFailure::NonFinite);
    }
    check_spans_plane(source)?;
    let n = source.len() as f64;
    let (cs, ct) = (source.iter().sum::<Vec3>() / n, target.iter().sum::<Vec3>() / n);
    let h: Matrix3<f64> = source.iter().zip(target).map(|(s, t)| (s - cs) * (t - ct).transpose()).sum();
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u.expect("computed"), svd.v_t.expect("computed"));
    let v = v_t.transpose();
    let det = (v * u.transpose()).determinant();
    let fix = Matrix3::from_diagonal(&Vec3::new(1.0, 1.0, det.signum()));
    let rotation = Rotation3::from_matrix_unchecked(v * fix * u.transpose());
    let rotation = UnitQuaternion::from_rotation_matrix(&rotation);
    let translation = ct - rotation * cs;
    let fit = Isometry3::from_parts(Translation3::from(translation), rotation);
    if fit.to_homogeneous().iter().all(|v| v.is_finite()) {
        Ok(fit)
    } else {
        Err(FitFailure::NonFinite)
    }
}
