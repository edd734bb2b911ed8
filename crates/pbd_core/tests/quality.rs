//! Fit quality: zero on an exact fit, the right angle, length error and behind-camera count on bad ones.

mod common;

use common::*;
use pbd_core::{fit_quality, Constraints, KnownPoints, Observations, Vec3};

#[test]
fn an_exact_fit_has_zero_error() {
    let t = a4_grid();
    let all: Vec<usize> = (0..t.len()).collect();
    let flat = bend(t.rest(), 0.0, 0.5);
    let obs = observe(&flat, &all, 0.0, &mut rng(0));
    let q = fit_quality(&flat, &obs, &KnownPoints::default(), &Constraints::from_template(&t));
    assert_eq!((q.matches, q.behind_camera), (t.len(), 0));
    assert!(q.reprojection_max_rad < 1e-12 && q.strain_max < 1e-12, "{q:?}");
    // bent around a cylinder: the arcs keep their lengths, the chords (the mesh edges) shrink by < 0.5 %
    let bent = bend(t.rest(), 5.0, 0.5);
    let q = fit_quality(
        &bent,
        &observe(&bent, &all, 0.0, &mut rng(0)),
        &KnownPoints::default(),
        &Constraints::from_template(&t),
    );
    assert!(q.reprojection_max_rad < 1e-12 && q.strain_max > 1e-3 && q.strain_max < 5e-3, "{q:?}");
}

#[test]
fn measures_angles_lengths_and_particles_behind_the_camera() {
    let t = a4_grid();
    let mut shape = bend(t.rest(), 0.0, 0.5);
    // match 0 seen 0.01 rad off its particle
    let x0 = shape[0];
    let axis = nalgebra::Unit::new_normalize(x0.cross(&Vec3::z()));
    let off = nalgebra::Rotation3::from_axis_angle(&axis, 0.01) * x0;
    let obs = Observations::new(vec![0, 1], &[off, shape[1]], t.len()).unwrap();
    // particle 79 (a corner) moved behind the camera
    shape[79].z = -0.1;
    let q = fit_quality(&shape, &obs, &KnownPoints::default(), &Constraints::from_template(&t));
    assert!((q.reprojection_max_rad - 0.01).abs() < 1e-12, "{q:?}");
    assert!((q.reprojection_rms_rad - 0.01 / 2f64.sqrt()).abs() < 1e-12, "{q:?}");
    assert_eq!((q.matches, q.behind_camera), (2, 1));
    let constraints = Constraints::from_template(&t);
    let worst = (0..constraints.len())
        .filter(|&k| constraints.strength(k) >= 1.0 && constraints.pair(k).contains(&79))
        .map(|k| {
            let [i, j] = constraints.pair(k);
            ((shape[i] - shape[j]).norm() / constraints.rest_length(k) - 1.0).abs()
        })
        .fold(0.0, f64::max);
    assert!(worst > 1.0 && (q.strain_max - worst).abs() < 1e-12, "{q:?} vs {worst}");
}

#[test]
fn no_matches_give_zero_reprojection_error() {
    let t = a4_grid();
    let obs = Observations::new(vec![], &[], t.len()).unwrap();
    let q = fit_quality(t.rest(), &obs, &KnownPoints::default(), &Constraints::from_template(&t));
    assert_eq!((q.matches, q.reprojection_rms_rad, q.reprojection_max_rad, q.strain_max), (0, 0.0, 0.0, 0.0));
    assert_eq!(q.behind_camera, t.len()); // the rest shape lies in z = 0
}

#[test]
fn a_matched_known_particle_off_its_line_of_sight_is_measured_and_an_unmatched_one_is_not() {
    let t = a4_grid();
    let shape = bend(t.rest(), 5.0, 0.5);
    // every particle matched on its exact line of sight
    let obs =
        Observations::new((0..t.len()).collect(), &shape.iter().map(Vec3::normalize).collect::<Vec<_>>(), t.len())
            .unwrap();
    // particle 3 known 0.02 rad off its match's line of sight, particle 7 known where it is
    let axis = nalgebra::Unit::new_normalize(shape[3].cross(&Vec3::x()));
    let off = nalgebra::Rotation3::from_axis_angle(&axis, 0.02) * shape[3];
    let known = KnownPoints::new(vec![7, 3], vec![shape[7], off], t.len()).unwrap();
    let q = fit_quality(&shape, &obs, &known, &Constraints::from_template(&t));
    assert_eq!((q.known_matched, q.known_worst), (2, Some(3)));
    assert!((q.known_reprojection_max_rad - 0.02).abs() < 1e-12, "{q:?}");
    // every particle known, particle 3 off
    let many = KnownPoints::new(
        (0..t.len()).collect(),
        shape.iter().enumerate().map(|(i, p)| if i == 3 { off } else { *p }).collect(),
        t.len(),
    )
    .unwrap();
    let q = fit_quality(&shape, &obs, &many, &Constraints::from_template(&t));
    assert_eq!((q.known_matched, q.known_worst), (t.len(), Some(3)));
    assert!((q.known_reprojection_max_rad - 0.02).abs() < 1e-12, "{q:?}");
    // known but not matched: nothing measured
    let unmatched = Observations::new(vec![0, 1], &obs.rays()[..2], t.len()).unwrap();
    let q = fit_quality(&shape, &unmatched, &known, &Constraints::from_template(&t));
    assert_eq!((q.known_matched, q.known_reprojection_max_rad, q.known_worst), (0, 0.0, None));
}
