//! Pose error (t, θu), its inverse, saturation and SE(3) validation.

use nalgebra::{Isometry3, Matrix4, Translation3, UnitQuaternion};
use pbd_core::se3::{from_pose_error, isometry_from_matrix, pose_error, saturate};
use pbd_core::Vec3;
use proptest::prelude::*;

proptest! {
    #[test]
    fn pose_error_inverts(t in prop::array::uniform3(-1.0f64..1.0), r in prop::array::uniform3(-1.7f64..1.7)) {
        let (t, r) = (Vec3::from(t), Vec3::from(r));
        prop_assume!(r.norm() < std::f64::consts::PI - 1e-3);
        let (t2, r2) = pose_error(&from_pose_error(&t, &r).unwrap());
        prop_assert!((t2 - t).norm() < 1e-12);
        prop_assert!((r2 - r).norm() < 1e-9);
    }

    #[test]
    fn saturation_bounds_and_keeps_direction(t in prop::array::uniform3(-1.0f64..1.0), r in prop::array::uniform3(-1.0f64..1.0)) {
        let (t, r) = (Vec3::from(t), Vec3::from(r));
        let (ts, rs) = saturate(&t, &r, 0.01, 0.05);
        prop_assert!(ts.norm() <= 0.01 + 1e-12 && rs.norm() <= 0.05 + 1e-12);
        let scale = ts.norm() / t.norm();
        prop_assert!((ts - t * scale).norm() < 1e-12 && (rs - r * scale).norm() < 1e-12);
    }
}

#[test]
fn small_errors_are_not_saturated() {
    let (t, r) = (Vec3::new(0.001, 0.0, 0.0), Vec3::new(0.0, 0.01, 0.0));
    assert_eq!(saturate(&t, &r, 0.01, 0.05), (t, r));
}

#[test]
fn refuses_non_rigid_matrices() {
    let good =
        Isometry3::from_parts(Translation3::new(0.1, 0.0, 0.4), UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3));
    assert!(isometry_from_matrix(&good.to_homogeneous(), "pose").is_ok());
    let mut scaled = good.to_homogeneous();
    scaled[(0, 0)] *= 1.1;
    assert!(isometry_from_matrix(&scaled, "pose").unwrap_err().to_string().contains("orthonormal"));
    let mirror = Matrix4::from_diagonal(&nalgebra::Vector4::new(-1.0, 1.0, 1.0, 1.0));
    assert!(isometry_from_matrix(&mirror, "pose").unwrap_err().to_string().contains("reflection"));
    let mut nan = good.to_homogeneous();
    nan[(1, 3)] = f64::NAN;
    assert!(isometry_from_matrix(&nan, "pose").unwrap_err().to_string().contains("NaN"));
}
