//! The curvature-variation stencils of the rest mesh (the optional prior).

use std::collections::HashMap;

use crate::template::{project_on_best_fit_plane, Template, Vec3};

/// The particle count at which the prior's area unit A₀ equals the mean
/// Voronoi area Ā: the 10 x 8 A4 sheet, on which (with the Kinect sequence)
/// the prior's weight b was chosen. A₀ = Ā n / 80 is about the sheet's area
/// over 80 at any resolution, so the prior sums to the same continuum energy
/// on every template of a sheet; with A₀ = Ā its sum fell as h⁴ (h the
/// spacing) and it held fine templates less and less (module docs of
/// `refine`). 90 (the Kinect template's count) was tried too, on the data b
/// was chosen on: Kinect 3.694 mm with 90, 3.690 with 80; 1 px seeds 0-9 of
/// the 10 x 8 sheet, worst at 1/r = +5 / -5 /m, 1.876 / 1.893 with 90,
/// 1.877 / 1.808 with 80 (= A₀ = Ā there).
pub(super) const REFERENCE_PARTICLES: f64 = 80.0;

/// One linear combination Σ_m c_m x_m of particle positions that compares the
/// mean-curvature normals of the two ends of a mesh edge.
#[derive(Debug, Clone)]
pub(super) struct Stencil {
    terms: Terms,
    /// The mesh edge whose ends it compares.
    pub(super) ends: [usize; 2],
}

/// A linear combination as (particle, coefficient) pairs sorted by particle.
type Terms = Vec<(usize, f64)>;

/// Per interior particle of the flattened rest mesh, its cotangent Laplacian
/// row (L x)_i = Σ_j w_ij (x_j - x_i), w_ij = (cot α_ij + cot β_ij)/2, and its
/// Voronoi area A_i = ¼ Σ_j w_ij l_ij².
fn laplacian(template: &Template) -> Vec<Option<(Terms, f64)>> {
    // The flattened rest shape: on it every interior row vanishes exactly.
    let rest: Vec<Vec3> = project_on_best_fit_plane(template.rest()).iter().map(|p| Vec3::new(p.x, p.y, 0.0)).collect();
    let n = rest.len();
    let mut weights: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    let mut edge_triangles: HashMap<[usize; 2], usize> = HashMap::new();
    for t in template.triangles() {
        for k in 0..3 {
            let (i, j, o) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
            let (a, b) = (rest[i] - rest[o], rest[j] - rest[o]);
            let cot = a.dot(&b) / a.cross(&b).norm().max(f64::MIN_POSITIVE);
            weights[i].push((j, 0.5 * cot));
            weights[j].push((i, 0.5 * cot));
            *edge_triangles.entry([i.min(j), i.max(j)]).or_default() += 1;
        }
    }
    let mut boundary = vec![false; n];
    for (&[i, j], &count) in &edge_triangles {
        if count < 2 {
            boundary[i] = true;
            boundary[j] = true;
        }
    }
    weights
        .into_iter()
        .enumerate()
        .map(|(i, w)| {
            let area = 0.25 * w.iter().map(|&(j, c)| c * (rest[j] - rest[i]).norm_squared()).sum::<f64>();
            (!boundary[i] && area > 0.0).then(|| {
                let centre = -w.iter().map(|&(_, c)| c).sum::<f64>();
                (merge(std::iter::once((i, centre)).chain(w)), area)
            })
        })
        .collect()
}

/// Sorts terms by particle and adds the coefficients of repeated particles.
fn merge(terms: impl Iterator<Item = (usize, f64)>) -> Terms {
    let mut t: Terms = terms.collect();
    t.sort_unstable_by_key(|&(j, _)| j);
    t.dedup_by(|b, a| {
        let same = a.0 == b.0;
        if same {
            a.1 += b.1;
        }
        same
    });
    t
}

impl Stencil {
    /// One stencil per mesh edge whose ends are interior: A₀ (K_i - K_j) with
    /// K_i = (L x)_i / A_i (2 H_i n_i to first order on any triangulation) and
    /// A₀ = Ā n / [`REFERENCE_PARTICLES`], Ā the mean Voronoi area, n the
    /// particles (see the module docs of `refine`).
    pub(super) fn variation(template: &Template) -> Vec<Self> {
        let rows = laplacian(template);
        let areas: Vec<f64> = rows.iter().flatten().map(|(_, a)| *a).collect();
        let mean = areas.iter().sum::<f64>() / areas.len().max(1) as f64;
        // The area unit A₀: the Voronoi area of the same sheet sampled at REFERENCE_PARTICLES.
        let unit = mean * template.len() as f64 / REFERENCE_PARTICLES;
        template
            .edges_a()
            .iter()
            .filter_map(|&[i, j]| {
                let ((ri, ai), (rj, aj)) = (rows[i].as_ref()?, rows[j].as_ref()?);
                let (si, sj) = (unit / ai, -unit / aj);
                let terms = merge(ri.iter().map(|&(m, c)| (m, c * si)).chain(rj.iter().map(|&(m, c)| (m, c * sj))));
                Some(Self { terms, ends: [i, j] })
            })
            .collect()
    }

    /// Every particle of the stencil with its coefficient.
    pub(super) fn members(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.terms.iter().copied()
    }

    /// Σ_m c_m x_m, metres.
    pub(super) fn apply(&self, x: &[Vec3]) -> Vec3 {
        self.terms.iter().map(|&(m, c)| x[m] * c).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_prior_sums_to_the_same_energy_at_every_resolution() {
        // z = c x³: a sheet whose curvature changes along x (6 c x). Σ |A₀ (K_i - K_j)|² over
        // the edges should not depend on the spacing: 1.03 x from 80 to 1,073 particles (with A₀ = Ā,
        // whose sum falls as h⁴: 0.006 x).
        let energy = |rows: usize, cols: usize| {
            let template = Template::grid(rows, cols, 0.297, 0.210, 1.0).unwrap();
            let bent: Vec<Vec3> = template.rest().iter().map(|p| Vec3::new(p.x, p.y, 20.0 * p.x.powi(3))).collect();
            Stencil::variation(&template).iter().map(|s| s.apply(&bent).norm_squared()).sum::<f64>()
        };
        let (coarse, fine) = (energy(8, 10), energy(29, 37));
        assert!(coarse > 0.0);
        assert!((fine / coarse - 1.0).abs() < 0.3, "coarse {coarse:e}, fine {fine:e}");
    }

    #[test]
    fn the_variation_vanishes_on_a_plane_and_is_normal_free_on_a_cylinder() {
        let template = Template::grid(8, 10, 0.297, 0.210, 1.0).unwrap();
        let stencils = Stencil::variation(&template);
        assert!(!stencils.is_empty());
        let tilted: Vec<Vec3> =
            template.rest().iter().map(|p| Vec3::new(p.x, p.y, 0.3 * p.x - 0.2 * p.y + 0.5)).collect();
        let r = 0.2;
        let rolled: Vec<Vec3> =
            template.rest().iter().map(|p| Vec3::new(r * (p.x / r).sin(), p.y, r * (1.0 - (p.x / r).cos()))).collect();
        for s in &stencils {
            assert!(s.apply(&tilted).norm() < 1e-12);
            // On a cylinder K_i - K_j is the turn of the normal: tangential, so its
            // component along the edge's normal is second order in the turn.
            let [i, j] = s.ends;
            let (ni, nj) =
                (Vec3::new(-rolled[i].x, 0.0, r - rolled[i].z), Vec3::new(-rolled[j].x, 0.0, r - rolled[j].z));
            let n = (ni + nj).normalize();
            let v = s.apply(&rolled);
            assert!(n.dot(&v).abs() <= 0.05 * v.norm().max(1e-9), "normal part {} of {}", n.dot(&v), v.norm());
        }
    }
}
