//! The cotangent Laplacian of the rest mesh (the optional bending term).

use crate::template::{Template, Vec3};

/// One row of the cotangent Laplacian of the rest mesh at an interior
/// particle: (L x)_i = Σ_j w_ij (x_j - x_i), w_ij = (cot α_ij + cot β_ij)/2.
#[derive(Debug, Clone)]
pub(super) struct Stencil {
    pub(super) centre: usize,
    pub(super) weights: Vec<(usize, f64)>,
}

impl Stencil {
    /// The stencils of every interior particle (every incident edge has two triangles).
    pub(super) fn cotangent(template: &Template) -> Vec<Self> {
        let rest = template.rest();
        let n = rest.len();
        let mut weights: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        let mut edge_triangles: std::collections::HashMap<[usize; 2], usize> = std::collections::HashMap::new();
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
            .filter(|(i, w)| !boundary[*i] && !w.is_empty())
            .map(|(i, mut w)| {
                w.sort_unstable_by_key(|&(j, _)| j);
                w.dedup_by(|b, a| {
                    let same = a.0 == b.0;
                    if same {
                        a.1 += b.1;
                    }
                    same
                });
                Self { centre: i, weights: w }
            })
            .collect()
    }

    /// Every particle of the stencil with its coefficient (the centre's is -Σ w).
    pub(super) fn members(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        let centre = -self.weights.iter().map(|&(_, w)| w).sum::<f64>();
        std::iter::once((self.centre, centre)).chain(self.weights.iter().copied())
    }

    /// (L x)_i, metres.
    pub(super) fn apply(&self, x: &[Vec3]) -> Vec3 {
        self.weights.iter().map(|&(j, w)| (x[j] - x[self.centre]) * w).sum()
    }
}
