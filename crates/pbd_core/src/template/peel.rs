//! Peeling of the long thin triangles a Delaunay triangulation puts along a
//! concave or sparse border, in time near-linear in the triangles.

use std::collections::BTreeSet;

use super::{poll, triangle_edges, Vec3};
use crate::error::Result;
use crate::tracker::StopCheck;

/// Boundary edges longer than this many median edge lengths are peeled off.
const SLIVER_EDGE_RATIO: f64 = 2.5;
/// Border triangles whose area is below this many squared median edge lengths
/// are peeled off too: Delaunay joins collinear border points (a sparse or
/// irregular sampling of a straight edge) with zero-area triangles, whose
/// cotangent weights are infinite (a farthest-point subset of a grid's rest
/// shape got 3 of them, and its refinement stalled at the step limit).
const DEGENERATE_AREA_RATIO: f64 = 1e-6;

/// Removes the long thin triangles a Delaunay triangulation puts along a
/// concave or sparse border (they join particles that are far apart along
/// the object and would act as stiff chords): boundary triangles with a
/// boundary edge longer than [`SLIVER_EDGE_RATIO`] median edges are peeled,
/// repeatedly, unless that would leave a particle without a triangle.
///
/// One triangle goes at a time: the first sliver of the list as it stands,
/// its place taken by the last triangle (`Vec::swap_remove`). The order
/// matters where two slivers share a particle only they hold, and the result
/// is that of rescanning the whole list after each removal; but a removal can
/// change only the triangles across its edges (now on the border) and the
/// last triangle of a particle it leaves with one, so only those are checked
/// again and the slivers wait in a queue ordered by their place in the list.
pub(super) fn peel_hull_slivers(
    rest: &[Vec3],
    triangles: Vec<[usize; 3]>,
    stop: StopCheck<'_>,
) -> Result<Vec<[usize; 3]>> {
    let mut peel = Peel::new(rest, triangles, stop)?;
    let mut removed = 0;
    while let Some(&place) = peel.queue.first() {
        poll(stop, removed)?;
        peel.remove(place);
        removed += 1;
    }
    Ok(peel.order.iter().map(|&t| peel.triangles[t]).collect())
}

/// The mesh as peeling sees it; triangles are named by their input index.
struct Peel {
    triangles: Vec<[usize; 3]>,
    /// The list as it stands: triangle indices; `place` is its inverse.
    order: Vec<usize>,
    place: Vec<usize>,
    alive: Vec<bool>,
    sliver: Vec<bool>,
    /// Places in `order` of the slivers.
    queue: BTreeSet<usize>,
    /// Unique edge of each corner (`3 t + c`: edge `c` of `triangle_edges`).
    edge_of: Vec<usize>,
    edges: Incidence,
    long: Vec<bool>,
    /// Triangles of (nearly) zero area ([`DEGENERATE_AREA_RATIO`]).
    degenerate: Vec<bool>,
    vertices: Incidence,
}

/// Triangles of each edge or particle: `users[start[k]..start[k + 1]]`, with
/// a count of those not yet removed.
struct Incidence {
    start: Vec<usize>,
    users: Vec<usize>,
    alive: Vec<usize>,
}

impl Incidence {
    /// The one live triangle of `k` once its count has dropped to 1.
    fn survivor(&self, k: usize, alive: &[bool]) -> Option<usize> {
        if self.alive[k] != 1 {
            return None;
        }
        self.users[self.start[k]..self.start[k + 1]].iter().copied().find(|&t| alive[t])
    }
}

impl Peel {
    fn new(rest: &[Vec3], triangles: Vec<[usize; 3]>, stop: StopCheck<'_>) -> Result<Self> {
        let mut corners: Vec<([usize; 2], usize)> = Vec::with_capacity(3 * triangles.len());
        for (t, tri) in triangles.iter().enumerate() {
            poll(stop, t)?;
            corners.extend(triangle_edges(tri).into_iter().enumerate().map(|(c, e)| (e, 3 * t + c)));
        }
        corners.sort_unstable();
        let mut edges = Incidence { start: Vec::new(), users: Vec::with_capacity(corners.len()), alive: Vec::new() };
        let (mut edge_of, mut lengths) = (vec![0; corners.len()], Vec::new());
        for (k, &(e, corner)) in corners.iter().enumerate() {
            if k == 0 || corners[k - 1].0 != e {
                edges.start.push(edges.users.len());
                edges.alive.push(0);
                lengths.push((rest[e[0]] - rest[e[1]]).norm());
            }
            edge_of[corner] = lengths.len() - 1;
            edges.users.push(corner / 3);
            *edges.alive.last_mut().expect("an edge was pushed") += 1;
        }
        edges.start.push(edges.users.len());
        let mut sorted = lengths.clone();
        let median = *sorted.select_nth_unstable_by(lengths.len() / 2, f64::total_cmp).1;
        let long = lengths.iter().map(|&l| l > SLIVER_EDGE_RATIO * median).collect();
        let degenerate = triangles
            .iter()
            .map(|t| {
                let area = 0.5 * (rest[t[1]] - rest[t[0]]).cross(&(rest[t[2]] - rest[t[0]])).norm();
                area <= DEGENERATE_AREA_RATIO * median * median
            })
            .collect();
        let vertices = vertex_incidence(rest.len(), &triangles);
        let n = triangles.len();
        let mut peel = Self {
            triangles,
            order: (0..n).collect(),
            place: (0..n).collect(),
            alive: vec![true; n],
            sliver: vec![false; n],
            queue: BTreeSet::new(),
            edge_of,
            edges,
            long,
            degenerate,
            vertices,
        };
        for t in 0..n {
            poll(stop, t)?;
            peel.recheck(t);
        }
        Ok(peel)
    }

    fn is_sliver(&self, t: usize) -> bool {
        let border = (0..3).map(|c| self.edge_of[3 * t + c]).filter(|&e| self.edges.alive[e] == 1);
        let peel = if self.degenerate[t] { border.count() > 0 } else { border.into_iter().any(|e| self.long[e]) };
        peel && self.triangles[t].iter().all(|&v| self.vertices.alive[v] > 1)
    }

    fn recheck(&mut self, t: usize) {
        let now = self.is_sliver(t);
        if now != self.sliver[t] {
            self.sliver[t] = now;
            if now {
                self.queue.insert(self.place[t]);
            } else {
                self.queue.remove(&self.place[t]);
            }
        }
    }

    /// Removes the triangle at `place` as `Vec::swap_remove` does, then
    /// rechecks the triangles the removal can have changed.
    fn remove(&mut self, place: usize) {
        let t = self.order.swap_remove(place);
        self.queue.remove(&place);
        self.alive[t] = false;
        self.sliver[t] = false;
        if let Some(&moved) = self.order.get(place) {
            let from = self.place[moved];
            self.place[moved] = place;
            if self.sliver[moved] {
                self.queue.remove(&from);
                self.queue.insert(place);
            }
        }
        for c in 0..3 {
            self.edges.alive[self.edge_of[3 * t + c]] -= 1;
        }
        for v in self.triangles[t] {
            self.vertices.alive[v] -= 1;
        }
        let across: [Option<usize>; 3] =
            std::array::from_fn(|c| self.edges.survivor(self.edge_of[3 * t + c], &self.alive));
        let last_at = self.triangles[t].map(|v| self.vertices.survivor(v, &self.alive));
        for u in across.into_iter().chain(last_at).flatten() {
            self.recheck(u);
        }
    }
}

/// The triangles of each particle, in counting-sort order.
fn vertex_incidence(n: usize, triangles: &[[usize; 3]]) -> Incidence {
    let mut alive = vec![0usize; n];
    for &v in triangles.iter().flatten() {
        alive[v] += 1;
    }
    let mut start = vec![0; n + 1];
    for v in 0..n {
        start[v + 1] = start[v] + alive[v];
    }
    let mut next = start.clone();
    let mut users = vec![0; start[n]];
    for (t, tri) in triangles.iter().enumerate() {
        for &v in tri {
            users[next[v]] = t;
            next[v] += 1;
        }
    }
    Incidence { start, users, alive }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use rand::{rngs::StdRng, seq::SliceRandom, Rng, SeedableRng};

    use super::{peel_hull_slivers, triangle_edges, Vec3, DEGENERATE_AREA_RATIO, SLIVER_EDGE_RATIO};
    use crate::template::unique_edges;
    use crate::tracker::NEVER_STOP;

    /// The peeling as it was before the queue: a full rescan per removal.
    fn rescanning_peel(rest: &[Vec3], mut triangles: Vec<[usize; 3]>) -> Vec<[usize; 3]> {
        let length = |[i, j]: [usize; 2]| (rest[i] - rest[j]).norm();
        let mut lengths: Vec<f64> = unique_edges(&triangles, NEVER_STOP).unwrap().into_iter().map(length).collect();
        lengths.sort_by(f64::total_cmp);
        let limit = SLIVER_EDGE_RATIO * lengths[lengths.len() / 2];
        let tiny = DEGENERATE_AREA_RATIO * lengths[lengths.len() / 2].powi(2);
        let area = |t: &[usize; 3]| 0.5 * (rest[t[1]] - rest[t[0]]).cross(&(rest[t[2]] - rest[t[0]])).norm();
        loop {
            let mut uses: HashMap<[usize; 2], usize> = HashMap::new();
            let mut per_vertex = vec![0usize; rest.len()];
            for t in &triangles {
                for e in triangle_edges(t) {
                    *uses.entry(e).or_default() += 1;
                }
                for &v in t {
                    per_vertex[v] += 1;
                }
            }
            let is_sliver = |t: &[usize; 3]| {
                let on_border = |e: &[usize; 2]| uses[e] == 1;
                let peel = if area(t) <= tiny {
                    triangle_edges(t).iter().any(on_border)
                } else {
                    triangle_edges(t).into_iter().any(|e| on_border(&e) && length(e) > limit)
                };
                peel && t.iter().all(|&v| per_vertex[v] > 1)
            };
            let Some(k) = triangles.iter().position(is_sliver) else { return triangles };
            triangles.swap_remove(k);
        }
    }

    fn delaunay(points: &[[f64; 2]]) -> (Vec<Vec3>, Vec<[usize; 3]>) {
        let pts: Vec<delaunator::Point> = points.iter().map(|&[x, y]| delaunator::Point { x, y }).collect();
        let tri = delaunator::triangulate(&pts);
        let triangles = tri.triangles.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
        (points.iter().map(|&[x, y]| Vec3::new(x, y, 0.0)).collect(), triangles)
    }

    /// Point sets with hull slivers, concavities that peel in cascades, and
    /// lattices whose equal lengths and co-circular points make ties.
    fn point_sets() -> Vec<(&'static str, Vec<[f64; 2]>)> {
        let mut rng = StdRng::seed_from_u64(7);
        let square: Vec<[f64; 2]> = (0..1200).map(|_| [rng.random(), rng.random()]).collect();
        let ring: Vec<[f64; 2]> = (0..1200)
            .map(|_| (rng.random_range(0.6..1.0_f64), rng.random_range(0.0..5.0_f64)))
            .map(|(r, a)| [r * a.cos(), r * a.sin()])
            .collect();
        let l_grid: Vec<[f64; 2]> = (0..40)
            .flat_map(|i| (0..40).map(move |j| [f64::from(i), f64::from(j)]))
            .filter(|&[x, y]| x < 12.0 || y < 12.0)
            .collect();
        let lattice: Vec<[f64; 2]> = (0..36)
            .flat_map(|i| (0..36).map(move |j| [f64::from(i), f64::from(j)]))
            .filter(|_| rng.random_bool(0.3))
            .collect();
        vec![("square", square), ("ring", ring), ("l_grid", l_grid), ("lattice", lattice), ("edges", straight_edges())]
    }

    /// Random points in a unit square and an irregular sampling of its straight edges (as a
    /// farthest-point subset of a grid has), turned by 0.3 rad so that rounding leaves the border
    /// points a hair off their lines (as the projection on the best-fit plane does): Delaunay
    /// then joins them with zero-area triangles.
    fn straight_edges() -> Vec<[f64; 2]> {
        let mut rng = StdRng::seed_from_u64(5);
        let mut points: Vec<[f64; 2]> = (0..60).map(|_| [rng.random(), rng.random()]).collect();
        for _ in 0..12 {
            let t: f64 = rng.random();
            points.extend([[t, 0.0], [t, 1.0], [0.0, t], [1.0, t]]);
        }
        let (sin, cos) = 0.3_f64.sin_cos();
        points.iter().map(|&[x, y]| [cos * x - sin * y, sin * x + cos * y]).collect()
    }

    #[test]
    fn collinear_border_points_keep_no_zero_area_triangle() {
        let (rest, triangles) = delaunay(&straight_edges());
        let area = |t: &[usize; 3]| 0.5 * (rest[t[1]] - rest[t[0]]).cross(&(rest[t[2]] - rest[t[0]])).norm();
        let flat = |tris: &[[usize; 3]]| tris.iter().filter(|t| area(t) <= 1e-12).count();
        assert!(flat(&triangles) > 0, "the case has zero-area triangles to peel");
        let peeled = peel_hull_slivers(&rest, triangles, NEVER_STOP).unwrap();
        assert_eq!(flat(&peeled), 0);
        let mut used = vec![false; rest.len()];
        peeled.iter().flatten().for_each(|&v| used[v] = true);
        assert!(used.iter().all(|&u| u), "every particle keeps a triangle");
    }

    #[test]
    fn the_queue_peels_exactly_what_rescanning_peels_in_any_list_order() {
        let mut rng = StdRng::seed_from_u64(11);
        for (name, points) in point_sets() {
            let (rest, mut triangles) = delaunay(&points);
            for shuffle in 0..3 {
                if shuffle > 0 {
                    triangles.shuffle(&mut rng);
                }
                let expected = rescanning_peel(&rest, triangles.clone());
                let peeled = peel_hull_slivers(&rest, triangles.clone(), NEVER_STOP).unwrap();
                assert!(expected.len() < triangles.len(), "{name}: nothing to peel");
                assert_eq!(peeled, expected, "{name}, shuffle {shuffle}");
            }
        }
    }

    #[test]
    fn the_order_decides_between_two_slivers_that_share_a_lone_particle() {
        // A strip of small triangles (they set the median) and two long
        // triangles that alone hold particle 0; whichever comes first goes.
        let mut rest: Vec<Vec3> = (0..40).map(|k| Vec3::new(f64::from(k / 2), f64::from(k % 2), 0.0)).collect();
        let mut triangles: Vec<[usize; 3]> = (0..38).map(|k| [k, k + 1, k + 2]).collect();
        rest[0] = Vec3::new(-30.0, 20.0, 0.0);
        triangles.retain(|t| !t.contains(&0));
        triangles.extend([[0, 1, 3], [0, 2, 1]]);
        let first = peel_hull_slivers(&rest, triangles.clone(), NEVER_STOP).unwrap();
        assert_eq!(first, rescanning_peel(&rest, triangles.clone()));
        let n = triangles.len();
        triangles.swap(n - 1, n - 2);
        let second = peel_hull_slivers(&rest, triangles.clone(), NEVER_STOP).unwrap();
        assert!(first.contains(&[0, 2, 1]) && !first.contains(&[0, 1, 3]), "{first:?}");
        assert!(second.contains(&[0, 1, 3]) && !second.contains(&[0, 2, 1]), "{second:?}");
        assert_eq!(second, rescanning_peel(&rest, triangles));
    }
}
