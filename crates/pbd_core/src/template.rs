//! The template: rest shape, mesh and the two families of distance constraints.
//!
//! A-constraints are the unique edges of the mesh (strength 1); B-constraints
//! join second-order neighbours, i.e. two particles that share a mesh neighbour
//! but are not joined by an A edge (strength β, the resistance to bending).

use std::collections::{BTreeSet, HashSet};

use nalgebra::{Matrix3, Point2, Vector3};

use crate::error::{check_finite, Error, Result};
use crate::tracker::{StopCheck, NEVER_STOP};

mod peel;
use peel::peel_hull_slivers;

/// One particle position in metres.
pub type Vec3 = Vector3<f64>;

/// The most particles a template may have (a 1000 x 1000 grid), checked
/// before anything is allocated, so that a mistyped size gives an error
/// instead of exhausting the memory.
pub const MAX_PARTICLES: usize = 1_000_000;
/// The most triangles a mesh may have (a planar mesh of n points has fewer than 2n).
pub const MAX_TRIANGLES: usize = 4 * MAX_PARTICLES;
/// The most candidate B-constraints (pairs of neighbours of one vertex,
/// counted before duplicates are removed) a mesh may imply: a grid has about
/// 17 per particle, so the largest grid fits, and only a vertex joined to
/// thousands of others exceeds it.
pub const MAX_B_CONSTRAINTS: usize = 32 * MAX_PARTICLES;
/// Rest coordinates must lie within this many metres of the origin, so that
/// squared distances and the solver's sums stay far from overflow.
pub const MAX_COORDINATE_M: f64 = 1e6;
/// The `_with_stop` constructors ask their stop check once per this many
/// items of each long loop (triangles, particles).
const STOP_POLL_EVERY: usize = 1024;

/// Rest shape, triangle mesh and constraint graph of a deformable object.
#[derive(Debug, Clone)]
pub struct Template {
    rest: Vec<Vec3>,
    triangles: Vec<[usize; 3]>,
    edges_a: Vec<[usize; 2]>,
    edges_b: Vec<[usize; 2]>,
    bending: f64,
}

impl Template {
    /// Builds a template from rest points (metres) and triangles.
    ///
    /// Fails on fewer than 3 particles, non-finite or duplicate rest points,
    /// triangles with bad indices, zero-length edges and β outside (0, 1],
    /// and on sizes beyond [`MAX_PARTICLES`], [`MAX_TRIANGLES`] and
    /// [`MAX_B_CONSTRAINTS`] or coordinates beyond [`MAX_COORDINATE_M`].
    pub fn new(rest: Vec<Vec3>, triangles: Vec<[usize; 3]>, bending: f64) -> Result<Self> {
        Self::new_with_stop(rest, triangles, bending, NEVER_STOP)
    }

    /// [`Self::new`] that asks `stop` now and then (on the calling thread)
    /// and returns [`Error::Interrupted`] when it says yes: a million-particle
    /// mesh takes seconds.
    pub fn new_with_stop(
        rest: Vec<Vec3>,
        triangles: Vec<[usize; 3]>,
        bending: f64,
        stop: StopCheck<'_>,
    ) -> Result<Self> {
        check_bending(bending)?;
        check_rest(&rest)?;
        check_triangles(&triangles, rest.len())?;
        poll(stop, 0)?;
        let edges_a = unique_edges(&triangles, stop)?;
        for &[i, j] in &edges_a {
            if (rest[i] - rest[j]).norm() <= f64::EPSILON {
                return Err(Error::ZeroLengthEdge { i, j });
            }
        }
        let edges_b = second_order_edges(rest.len(), &edges_a, stop)?;
        Ok(Self { rest, triangles, edges_a, edges_b, bending })
    }

    /// Builds a template from rest points alone: Delaunay triangulation (the
    /// `delaunator` crate) of the points projected on their best-fit plane.
    pub fn from_points(rest: Vec<Vec3>, bending: f64) -> Result<Self> {
        Self::from_points_with_stop(rest, bending, NEVER_STOP)
    }

    /// [`Self::from_points`] that can be stopped as [`Self::new_with_stop`]
    /// (between the steps; the triangulation itself runs to its end).
    pub fn from_points_with_stop(rest: Vec<Vec3>, bending: f64, stop: StopCheck<'_>) -> Result<Self> {
        check_rest(&rest)?;
        poll(stop, 0)?;
        let flat = project_on_best_fit_plane(&rest);
        let pts: Vec<delaunator::Point> = flat.iter().map(|p| delaunator::Point { x: p.x, y: p.y }).collect();
        let tri = delaunator::triangulate(&pts);
        if tri.triangles.is_empty() {
            return Err(Error::Triangulation { reason: "the points are collinear".into() });
        }
        let triangles: Vec<[usize; 3]> = tri.triangles.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
        poll(stop, 0)?;
        let triangles = peel_hull_slivers(&rest, triangles, stop)?;
        Self::new_with_stop(rest, triangles, bending, stop)
    }

    /// A flat rows x cols grid of `width` x `height` metres in the plane z = 0,
    /// centred on the origin; particle `r * cols + c` sits at row r, column c
    /// (x grows with c, y with r). Cells are split along alternating diagonals.
    pub fn grid(rows: usize, cols: usize, width: f64, height: f64, bending: f64) -> Result<Self> {
        Self::grid_with_stop(rows, cols, width, height, bending, NEVER_STOP)
    }

    /// [`Self::grid`] that can be stopped as [`Self::new_with_stop`].
    pub fn grid_with_stop(
        rows: usize,
        cols: usize,
        width: f64,
        height: f64,
        bending: f64,
        stop: StopCheck<'_>,
    ) -> Result<Self> {
        let n = rows.saturating_mul(cols);
        if rows < 2 || cols < 2 {
            return Err(Error::TooFewParticles { got: n });
        }
        check_count("particles (rows x cols)", n, MAX_PARTICLES)?;
        for (name, value) in [("width", width), ("height", height)] {
            if !(value.is_finite() && value > 0.0 && value <= MAX_COORDINATE_M) {
                return Err(Error::OutOfRange { name, value, range: "a finite length in (0, 1e6] m" });
            }
        }
        let (dx, dy) = (width / (cols - 1) as f64, height / (rows - 1) as f64);
        let rest = (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .map(|(r, c)| Vec3::new(c as f64 * dx - width / 2.0, r as f64 * dy - height / 2.0, 0.0))
            .collect();
        let mut triangles = Vec::with_capacity(2 * (rows - 1) * (cols - 1));
        for r in 0..rows - 1 {
            poll(stop, 0)?;
            for c in 0..cols - 1 {
                let (a, b) = (r * cols + c, r * cols + c + 1);
                let (d, e) = (a + cols, b + cols);
                if (r + c) % 2 == 0 {
                    triangles.extend([[a, b, e], [a, e, d]]);
                } else {
                    triangles.extend([[a, b, d], [b, e, d]]);
                }
            }
        }
        Self::new_with_stop(rest, triangles, bending, stop)
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.rest.len()
    }

    /// Always false: a template has at least 3 particles.
    pub fn is_empty(&self) -> bool {
        self.rest.is_empty()
    }

    /// Rest positions (metres).
    pub fn rest(&self) -> &[Vec3] {
        &self.rest
    }

    /// Mesh triangles.
    pub fn triangles(&self) -> &[[usize; 3]] {
        &self.triangles
    }

    /// A-constraints: unique mesh edges, `i < j`, sorted.
    pub fn edges_a(&self) -> &[[usize; 2]] {
        &self.edges_a
    }

    /// B-constraints: second-order neighbours that are not A edges, `i < j`, sorted.
    pub fn edges_b(&self) -> &[[usize; 2]] {
        &self.edges_b
    }

    /// β, the strength of the B-constraints.
    pub fn bending(&self) -> f64 {
        self.bending
    }

    /// A copy with another β (same mesh).
    pub fn with_bending(&self, bending: f64) -> Result<Self> {
        check_bending(bending)?;
        Ok(Self { bending, ..self.clone() })
    }
}

/// β must lie in (0, 1].
pub(crate) fn check_bending(bending: f64) -> Result<()> {
    if bending > 0.0 && bending <= 1.0 {
        Ok(())
    } else {
        Err(Error::OutOfRange { name: "bending (beta)", value: bending, range: "(0, 1]" })
    }
}

/// Refuses a count above `limit` (before anything of that size is allocated).
pub(crate) fn check_count(what: &'static str, count: usize, limit: usize) -> Result<()> {
    if count > limit {
        return Err(Error::TooLarge { what, value: count as u64, limit: limit as u64 });
    }
    Ok(())
}

fn check_rest(rest: &[Vec3]) -> Result<()> {
    if rest.len() < 3 {
        return Err(Error::TooFewParticles { got: rest.len() });
    }
    check_count("particles", rest.len(), MAX_PARTICLES)?;
    check_finite("rest points", rest.iter().flat_map(|p| p.iter().copied()))?;
    if let Some(index) = rest.iter().position(|p| p.amax() > MAX_COORDINATE_M) {
        let value = rest[index].amax();
        return Err(Error::OutOfRange { name: "rest point coordinate", value, range: "|x|, |y|, |z| <= 1e6 m" });
    }
    let mut order: Vec<usize> = (0..rest.len()).collect();
    order.sort_by(|&a, &b| rest[a].as_slice().partial_cmp(rest[b].as_slice()).expect("finite"));
    for w in order.windows(2) {
        if rest[w[0]] == rest[w[1]] {
            return Err(Error::DuplicateRestPoint { i: w[0].min(w[1]), j: w[0].max(w[1]) });
        }
    }
    Ok(())
}

fn check_triangles(triangles: &[[usize; 3]], n: usize) -> Result<()> {
    if triangles.is_empty() {
        return Err(Error::BadTriangle { index: 0, reason: "the mesh has no triangles".into() });
    }
    check_count("triangles", triangles.len(), MAX_TRIANGLES)?;
    for (index, t) in triangles.iter().enumerate() {
        if let Some(&v) = t.iter().find(|&&v| v >= n) {
            let reason = format!("vertex {v} is out of range for {n} particles");
            return Err(Error::BadTriangle { index, reason });
        }
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            let reason = format!("repeated vertex in {t:?}");
            return Err(Error::BadTriangle { index, reason });
        }
    }
    Ok(())
}

/// [`Error::Interrupted`] when `k` is a multiple of [`STOP_POLL_EVERY`] and `stop` says so.
fn poll(stop: StopCheck<'_>, k: usize) -> Result<()> {
    if k.is_multiple_of(STOP_POLL_EVERY) && stop() {
        return Err(Error::Interrupted);
    }
    Ok(())
}

fn unique_edges(triangles: &[[usize; 3]], stop: StopCheck<'_>) -> Result<Vec<[usize; 2]>> {
    let mut set = BTreeSet::new();
    for (k, t) in triangles.iter().enumerate() {
        poll(stop, k)?;
        set.extend(triangle_edges(t));
    }
    Ok(set.into_iter().collect())
}

fn second_order_edges(n: usize, edges_a: &[[usize; 2]], stop: StopCheck<'_>) -> Result<Vec<[usize; 2]>> {
    let mut neighbours = vec![Vec::new(); n];
    for &[i, j] in edges_a {
        neighbours[i].push(j);
        neighbours[j].push(i);
    }
    // Pairs of neighbours bound the B-constraints from above; checked before they are collected.
    let pairs = neighbours.iter().map(|a| a.len() * a.len().saturating_sub(1) / 2).fold(0usize, usize::saturating_add);
    check_count("second-order neighbour pairs (B-constraint candidates)", pairs, MAX_B_CONSTRAINTS)?;
    let a_set: HashSet<[usize; 2]> = edges_a.iter().copied().collect();
    let mut b_set = BTreeSet::new();
    for (v, around) in neighbours.iter().enumerate() {
        poll(stop, v)?;
        for (k, &i) in around.iter().enumerate() {
            for &j in &around[k + 1..] {
                let e = [i.min(j), i.max(j)];
                if !a_set.contains(&e) {
                    b_set.insert(e);
                }
            }
        }
    }
    Ok(b_set.into_iter().collect())
}

fn triangle_edges(t: &[usize; 3]) -> [[usize; 2]; 3] {
    [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])].map(|(a, b)| [a.min(b), a.max(b)])
}

/// 2D coordinates of the points in their least-squares plane (principal axes).
pub(crate) fn project_on_best_fit_plane(points: &[Vec3]) -> Vec<Point2<f64>> {
    let centroid = points.iter().sum::<Vec3>() / points.len() as f64;
    let scatter: Matrix3<f64> = points.iter().map(|p| (p - centroid) * (p - centroid).transpose()).sum();
    let eig = scatter.symmetric_eigen();
    let mut axes: Vec<usize> = (0..3).collect();
    axes.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let (u, v) = (eig.eigenvectors.column(axes[0]), eig.eigenvectors.column(axes[1]));
    points.iter().map(|p| Point2::new((p - centroid).dot(&u), (p - centroid).dot(&v))).collect()
}
