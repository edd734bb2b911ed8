//! Rigid transforms: validation of 4x4 matrices, the pose error (t, θu) and
//! its linear saturation.
//!
//! A pose error between frames e and t is the pair (t, θu) with
//! `e_from_t = [exp([θu]×) | t]`; θu is the rotation vector (axis u, angle θ
//! in [0, π]), the logarithm of the rotation.

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};

use crate::error::{Error, Result};
use crate::template::Vec3;

/// Tolerance on ‖RᵀR - I‖ and |det R - 1| for a 4x4 to count as rigid.
pub const RIGID_TOL: f64 = 1e-6;

/// Converts a 4x4 homogeneous matrix into an isometry, refusing anything that
/// is not a proper rigid transform.
pub fn isometry_from_matrix(m: &Matrix4<f64>, what: &str) -> Result<Isometry3<f64>> {
    let fail = |reason: &str| Error::NotRigid { what: what.to_owned(), reason: reason.to_owned() };
    if m.iter().any(|v| !v.is_finite()) {
        return Err(fail("it contains NaN or inf"));
    }
    let last = m.row(3);
    if last[0] != 0.0 || last[1] != 0.0 || last[2] != 0.0 || (last[3] - 1.0).abs() > RIGID_TOL {
        return Err(fail("its last row is not [0, 0, 0, 1]"));
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    if (r.transpose() * r - Matrix3::identity()).norm() > RIGID_TOL {
        return Err(fail("its rotation block is not orthonormal"));
    }
    if r.determinant() < 0.0 {
        return Err(fail("its rotation block is a reflection (det = -1)"));
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = Vec3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Isometry3::from_parts(Translation3::from(t), rotation))
}

/// The pose error (t, θu) of `e_from_t`.
pub fn pose_error(e_from_t: &Isometry3<f64>) -> (Vec3, Vec3) {
    (e_from_t.translation.vector, e_from_t.rotation.scaled_axis())
}

/// The transform with pose error (t, θu): the inverse of [`pose_error`].
/// Refuses non-finite input and rotation vectors beyond [`MAX_ROTATION_RAD`].
pub fn from_pose_error(t: &Vec3, theta_u: &Vec3) -> Result<Isometry3<f64>> {
    let fail = |reason: String| Error::NotRigid { what: "pose error (t, theta*u)".into(), reason };
    if !t.iter().chain(theta_u.iter()).all(|v| v.is_finite()) {
        return Err(fail("it contains NaN or inf".into()));
    }
    if theta_u.norm() > MAX_ROTATION_RAD {
        return Err(fail(format!("|theta*u| = {:e} rad exceeds {MAX_ROTATION_RAD:e} rad", theta_u.norm())));
    }
    Ok(Isometry3::from_parts(Translation3::from(*t), UnitQuaternion::from_scaled_axis(*theta_u)))
}

/// Largest rotation vector [`from_pose_error`] accepts: beyond it the angle
/// modulo 2π has lost its precision.
pub const MAX_ROTATION_RAD: f64 = 1e6;

/// Linear saturation: scales (t, θu) by one factor so that |t| ≤ `max_step_m`
/// and |θu| ≤ `max_step_rad`, keeping the direction of the motion.
pub fn saturate(t: &Vec3, theta_u: &Vec3, max_step_m: f64, max_step_rad: f64) -> (Vec3, Vec3) {
    let ratio = |norm: f64, max: f64| if norm > max { max / norm } else { 1.0 };
    let scale = ratio(t.norm(), max_step_m).min(ratio(theta_u.norm(), max_step_rad));
    (t * scale, theta_u * scale)
}
