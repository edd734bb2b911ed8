//! The chord lengths of bent mesh edges.
//!
//! A mesh edge of a flat template is a straight segment of length l; an
//! isometric bend maps it onto a geodesic of the surface, of the same length
//! l, whose curvature in space is the normal curvature κ_n of the surface
//! along the edge. The straight edge of the bent mesh is that geodesic's
//! chord: c = 2 sin(κ_n l / 2) / κ_n = l (1 - κ_n² l² / 24 + …). Holding
//! the edge at l instead of c stretches a bent sheet (0.04 mm per edge on
//! an A4 10 x 8 grid at 1/r = 5 /m, a 0.2 mm bias of the fit).
//!
//! κ_n is estimated at each particle from the shape: a quadratic
//! x(u, v) = a + x_u u + x_v v + ½ (x_uu u² + 2 x_uv u v + x_vv v²) in the flat
//! template coordinates (u, v) is fitted by least squares to the particle and
//! its neighbours up to two edges away; with n the unit normal of x_u × x_v,
//! the second fundamental form is (n·x_uu, n·x_uv, n·x_vv) and
//! κ_n(t) = n·x_uu t_u² + 2 n·x_uv t_u t_v + n·x_vv t_v² along the edge's
//! template direction t. An edge takes the mean of its two ends. The fit is a
//! fixed linear map of the positions (computed once per template), so an
//! update costs one pass over the neighbourhoods. A template that is not flat
//! keeps its rest lengths (they are already chords of its rest shape).

use nalgebra::{DMatrix, Point2};

use crate::template::Vec3;

/// Relative edge-length difference between the rest shape and its flattening
/// above which the template counts as not flat.
const FLAT_TOLERANCE: f64 = 1e-9;

/// The least-squares quadratic fit at one particle.
#[derive(Debug, Clone)]
struct Fit {
    members: Vec<usize>,
    /// Per member, its weight in x_u, x_v, x_uu, x_uv, x_vv.
    weights: Vec<[f64; 5]>,
}

/// Chord lengths of the mesh edges of a bent shape (see the module docs).
#[derive(Debug, Clone)]
pub(super) struct Chords {
    /// None when the template is not flat (the rest lengths are kept).
    fits: Option<Vec<Option<Fit>>>,
    /// Per edge, (t_u², 2 t_u t_v, t_v²) of its unit template direction.
    directions: Vec<[f64; 3]>,
}

impl Chords {
    pub(super) fn new(flat: &[Point2<f64>], rest: &[Vec3], edges: &[[usize; 2]]) -> Self {
        let n = flat.len();
        let is_flat = edges.iter().all(|&[i, j]| {
            let l = (rest[i] - rest[j]).norm();
            ((flat[i] - flat[j]).norm() - l).abs() <= FLAT_TOLERANCE * l
        });
        let directions = edges
            .iter()
            .map(|&[i, j]| {
                let t = (flat[j] - flat[i]).normalize();
                [t.x * t.x, 2.0 * t.x * t.y, t.y * t.y]
            })
            .collect();
        let fits = is_flat.then(|| {
            let rings = two_rings(n, edges);
            (0..n).map(|i| fit(flat, i, &rings[i])).collect()
        });
        Self { fits, directions }
    }

    /// The target length of every edge at `shape`: the chord c_ij of its rest length l_ij.
    /// `forms` is scratch of one entry per particle (its second fundamental form, 1/m).
    pub(super) fn update(
        &self,
        shape: &[Vec3],
        edges: &[[usize; 2]],
        rest: &[f64],
        forms: &mut [[f64; 3]],
        targets: &mut [f64],
    ) {
        let Some(fits) = &self.fits else {
            targets.copy_from_slice(rest);
            return;
        };
        for (form, f) in forms.iter_mut().zip(fits) {
            *form = f.as_ref().map_or([0.0; 3], |f| f.form(shape));
        }
        for (((t, &[i, j]), &l), d) in targets.iter_mut().zip(edges).zip(rest).zip(&self.directions) {
            let normal = |f: &[f64; 3]| f[0] * d[0] + f[1] * d[1] + f[2] * d[2];
            let kappa = 0.5 * (normal(&forms[i]) + normal(&forms[j]));
            let half = 0.5 * kappa * l;
            *t = if half.abs() < 1e-4 { l * (1.0 - half * half / 6.0) } else { l * half.sin() / half };
        }
    }
}

impl Fit {
    /// (n·x_uu, n·x_uv, n·x_vv) of the fitted quadratic.
    fn form(&self, shape: &[Vec3]) -> [f64; 3] {
        let mut d = [Vec3::zeros(); 5];
        for (&m, w) in self.members.iter().zip(&self.weights) {
            for (dk, wk) in d.iter_mut().zip(w) {
                *dk += shape[m] * *wk;
            }
        }
        let normal = d[0].cross(&d[1]);
        let norm = normal.norm();
        if !(norm > 0.0 && norm.is_finite()) {
            return [0.0; 3];
        }
        let n = normal / norm;
        [n.dot(&d[2]), n.dot(&d[3]), n.dot(&d[4])]
    }
}

/// Every particle's neighbours up to two edges away, with itself, sorted.
fn two_rings(n: usize, edges: &[[usize; 2]]) -> Vec<Vec<usize>> {
    let mut ring = vec![Vec::new(); n];
    for &[i, j] in edges {
        ring[i].push(j);
        ring[j].push(i);
    }
    (0..n)
        .map(|i| {
            let mut r: Vec<usize> = std::iter::once(i)
                .chain(ring[i].iter().flat_map(|&j| std::iter::once(j).chain(ring[j].iter().copied())))
                .collect();
            r.sort_unstable();
            r.dedup();
            r
        })
        .collect()
}

/// The quadratic fit at particle `i` over `members`; None when its design is rank-deficient.
fn fit(flat: &[Point2<f64>], i: usize, members: &[usize]) -> Option<Fit> {
    if members.len() < 6 {
        return None;
    }
    // Rows [1, u, v, u², u v, v²] relative to particle i, scaled by the mean neighbour distance.
    let scale = members.iter().map(|&m| (flat[m] - flat[i]).norm()).sum::<f64>() / (members.len() - 1) as f64;
    let design = DMatrix::from_fn(members.len(), 6, |r, c| {
        let p = (flat[members[r]] - flat[i]) / scale;
        [1.0, p.x, p.y, p.x * p.x, p.x * p.y, p.y * p.y][c]
    });
    let svd = design.clone().svd(true, true);
    if svd.singular_values.min() <= 1e-8 * svd.singular_values.max() {
        return None;
    }
    // 6 x m
    let pinv = svd.pseudo_inverse(0.0).ok()?;
    // Chain rule back to metres: x_u = c1 / s, x_uu = 2 c3 / s², x_uv = c4 / s², x_vv = 2 c5 / s².
    let factors = [1.0 / scale, 1.0 / scale, 2.0 / (scale * scale), 1.0 / (scale * scale), 2.0 / (scale * scale)];
    let weights = (0..members.len()).map(|m| std::array::from_fn(|k| pinv[(k + 1, m)] * factors[k])).collect();
    Some(Fit { members: members.to_vec(), weights })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::template::{project_on_best_fit_plane, Template};

    fn targets(template: &Template, shape: &[Vec3]) -> (Vec<f64>, Vec<f64>) {
        let (rest, edges) = (template.rest(), template.edges_a());
        let chords = Chords::new(&project_on_best_fit_plane(rest), rest, edges);
        let lengths: Vec<f64> = edges.iter().map(|&[i, j]| (rest[i] - rest[j]).norm()).collect();
        let (mut forms, mut out) = (vec![[0.0; 3]; rest.len()], vec![0.0; edges.len()]);
        chords.update(shape, edges, &lengths, &mut forms, &mut out);
        (lengths, out)
    }

    #[test]
    fn the_chords_of_a_rolled_grid_are_its_edge_lengths() {
        let template = Template::grid(8, 10, 0.297, 0.210, 1.0).unwrap();
        // The quadratic underestimates a circle's curvature over a 2-ring as wide
        // as 0.8 rad of arc (1/r = 12 /m): 13 % of the correction is left there.
        for (kappa, share) in [(5.0_f64, 0.03), (-12.0, 0.15)] {
            let r = 1.0 / kappa;
            let rolled: Vec<Vec3> = template
                .rest()
                .iter()
                .map(|p| Vec3::new(r * (p.x / r).sin(), p.y, r * (1.0 - (p.x / r).cos())))
                .collect();
            let (rest, chords) = targets(&template, &rolled);
            let (mut worst, mut largest) = (0.0_f64, 0.0_f64);
            for ((&[i, j], l), c) in template.edges_a().iter().zip(&rest).zip(&chords) {
                let actual = (rolled[i] - rolled[j]).norm();
                worst = worst.max((c - actual).abs());
                largest = largest.max(l - actual);
            }
            // The correction l - c is up to 0.04 / 0.2 mm here.
            assert!(worst <= share * largest, "1/r = {kappa}: chord error {worst} m, correction {largest} m");
        }
    }

    #[test]
    fn a_curved_template_keeps_its_rest_lengths() {
        let flat = Template::grid(4, 5, 0.2, 0.15, 1.0).unwrap();
        let curved: Vec<Vec3> = flat.rest().iter().map(|p| Vec3::new(p.x, p.y, 2.0 * p.x * p.x)).collect();
        let template = Template::new(curved.clone(), flat.triangles().to_vec(), 1.0).unwrap();
        let (rest, chords) = targets(&template, &curved);
        assert_eq!(rest, chords);
    }
}
