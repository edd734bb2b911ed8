//! Template edges, colouring (vertex-disjoint and complete) and eq. (2).

mod common;

use std::collections::HashSet;

use pbd_core::{Constraints, Template, Vec3};

#[test]
fn grid_has_the_expected_edges() {
    let t = Template::grid(3, 3, 0.2, 0.2, 0.5).unwrap();
    // 12 grid edges + 4 diagonals.
    assert_eq!(t.edges_a().len(), 16);
    let a: HashSet<[usize; 2]> = t.edges_a().iter().copied().collect();
    for &[i, j] in t.edges_b() {
        assert!(!a.contains(&[i, j]), "B edge ({i},{j}) is also an A edge");
        let shares = (0..t.len()).any(|k| a.contains(&[i.min(k), i.max(k)]) && a.contains(&[j.min(k), j.max(k)]));
        assert!(shares, "B edge ({i},{j}) has no common neighbour");
    }
}

#[test]
fn colouring_is_vertex_disjoint_and_complete() {
    for t in [common::a4_grid(), Template::grid(100, 100, 1.0, 1.0, 1.0).unwrap()] {
        let c = Constraints::from_template(&t);
        assert_eq!(c.len(), t.edges_a().len() + t.edges_b().len());
        let mut seen = HashSet::new();
        for g in c.groups() {
            let mut touched = HashSet::new();
            for k in g.clone() {
                let [i, j] = c.pair(k);
                assert!(touched.insert(i) && touched.insert(j), "group shares a particle");
                assert!(seen.insert([i, j]), "constraint coloured twice");
            }
        }
        let all: HashSet<[usize; 2]> = t.edges_a().iter().chain(t.edges_b()).copied().collect();
        assert_eq!(seen, all);
    }
}

#[test]
fn projection_restores_rest_lengths() {
    let t = common::a4_grid();
    let c = Constraints::from_template(&t);
    let mut r = common::rng(3);
    let mut x: Vec<Vec3> = t
        .rest()
        .iter()
        .map(|p| p + Vec3::new(common::uniform(&mut r, -0.01, 0.01), common::uniform(&mut r, -0.01, 0.01), 0.0))
        .collect();
    let before = c.rms_violation(&x);
    for _ in 0..200 {
        c.project(&mut x);
    }
    let after = c.rms_violation(&x);
    assert!(before > 1e-3, "perturbation too small: {before}");
    assert!(after < 1e-6, "rest lengths not restored: {after} m");
}

#[test]
fn one_projection_halves_the_gap_of_an_isolated_pair() {
    let rest = vec![Vec3::zeros(), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)];
    let c = Constraints::from_pairs(&rest, &[([0, 1], 1.0)]);
    let mut x = vec![Vec3::zeros(), Vec3::new(2.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)];
    c.project(&mut x);
    // eq. (2) with s = 1, α = 0.5: each particle moves half the excess; length back to 1.
    assert!((x[0] - Vec3::new(0.5, 0.0, 0.0)).norm() < 1e-15);
    assert!((x[1] - Vec3::new(1.5, 0.0, 0.0)).norm() < 1e-15);
    let weak = Constraints::from_pairs(&rest, &[([0, 1], 0.5)]);
    let mut y = vec![Vec3::zeros(), Vec3::new(2.0, 0.0, 0.0), Vec3::zeros()];
    weak.project(&mut y);
    assert!(((y[1] - y[0]).norm() - 1.5).abs() < 1e-15, "strength 0.5 closes half the gap");
}

#[test]
fn parallel_and_serial_passes_agree() {
    let t = Template::grid(100, 100, 1.0, 1.0, 1.0).unwrap();
    let c = Constraints::from_template(&t);
    let start = common::bend(t.rest(), 1.5, 1.0);
    let (mut a, mut b) = (start.clone(), start);
    for _ in 0..3 {
        c.project_with_threshold(&mut a, usize::MAX);
        c.project_with_threshold(&mut b, 1);
    }
    assert_eq!(a, b, "vertex-disjoint groups make the parallel pass exact");
}
