//! Kabsch fit: exact recovery of random rigid motions, reflected sets, degeneracy.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use pbd_core::procrustes::{rigid_fit, FitFailure};
use pbd_core::Vec3;
use proptest::prelude::*;

fn apply(t: &Isometry3<f64>, p: &[Vec3]) -> Vec<Vec3> {
    p.iter().map(|v| (t * Point3::from(*v)).coords).collect()
}

proptest! {
    #[test]
    fn recovers_random_rigid_motions(
        pts in proptest::collection::vec(prop::array::uniform3(-1.0f64..1.0), 4..20),
        axis_angle in prop::array::uniform3(-3.0f64..3.0),
        shift in prop::array::uniform3(-2.0f64..2.0),
    ) {
        let source: Vec<Vec3> = pts.iter().map(|p| Vec3::from(*p)).collect();
        prop_assume!(pbd_core::procrustes::check_spans_plane(&source).is_ok());
        let truth = Isometry3::from_parts(Translation3::from(Vec3::from(shift)), UnitQuaternion::from_scaled_axis(Vec3::from(axis_angle)));
        let fit = rigid_fit(&source, &apply(&truth, &source)).unwrap();
        prop_assert!((fit.to_homogeneous() - truth.to_homogeneous()).abs().max() < 1e-8);
    }
}

#[test]
fn reflected_target_still_gives_a_rotation() {
    let source =
        vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 0.0, 1.0)];
    let mirrored: Vec<Vec3> = source.iter().map(|p| Vec3::new(-p.x, p.y, p.z)).collect();
    let fit = rigid_fit(&source, &mirrored).unwrap();
    let r = fit.rotation.to_rotation_matrix();
    assert!((r.matrix().determinant() - 1.0).abs() < 1e-12, "det(R) must be +1 (the diag(1,1,det) fix)");
    // The best proper rotation is worse than the (improper) mirror but still a least-squares optimum:
    let residual: f64 = apply(&fit, &source).iter().zip(&mirrored).map(|(a, b)| (a - b).norm_squared()).sum();
    assert!(residual > 0.1, "a rotation cannot reproduce a reflection, residual {residual}");
}

#[test]
fn planar_patch_is_enough_and_collinear_is_refused() {
    let planar = vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.02, 0.0, 0.0), Vec3::new(0.0, 0.02, 0.0)];
    let truth =
        Isometry3::from_parts(Translation3::new(0.1, 0.2, 0.5), UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0));
    let fit = rigid_fit(&planar, &apply(&truth, &planar)).unwrap();
    assert!((fit.to_homogeneous() - truth.to_homogeneous()).abs().max() < 1e-10);
    let line = vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.01, 0.0, 0.0), Vec3::new(0.02, 0.0, 0.0)];
    assert_eq!(rigid_fit(&line, &line), Err(FitFailure::Collinear));
    assert_eq!(rigid_fit(&line[..2], &line[..2]), Err(FitFailure::TooFew));
}
