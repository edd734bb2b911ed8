"""Template: rest shape, mesh, A/B constraints, Delaunay, save/load."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import as_pairs, mesh_edges, random_rotation, second_order_edges
from shapeservo import ShapeServoError, Template


def test_grid_layout_and_sizes() -> None:
    rows, cols, w, h = 4, 5, 0.4, 0.3
    t = Template.grid(rows, cols, w, h, bending=0.5)
    assert t.n == len(t) == rows * cols
    assert t.rest.shape == (rows * cols, 3) and t.rest.dtype == np.float64
    # particle r * cols + c at column c (x) and row r (y), centred, in z = 0
    for r in range(rows):
        for c in range(cols):
            np.testing.assert_allclose(
                t.rest[r * cols + c],
                [c * w / (cols - 1) - w / 2, r * h / (rows - 1) - h / 2, 0.0],
                atol=1e-15,
            )
    np.testing.assert_allclose(t.rest.mean(0), 0.0, atol=1e-15)
    assert t.triangles.shape == (2 * (rows - 1) * (cols - 1), 3)
    assert t.bending == 0.5
    # a rows x cols grid has (rows-1) cols + rows (cols-1) axis edges and one diagonal per cell
    assert len(t.edges_a) == (rows - 1) * cols + rows * (cols - 1) + (rows - 1) * (cols - 1)


def test_grid_triangles_cover_the_sheet_without_overlap() -> None:
    t = Template.grid(6, 7, 0.3, 0.2)
    p = t.rest[:, :2]
    a, b, c = (p[t.triangles[:, k]] for k in range(3))
    cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    assert np.all(np.abs(cross) > 0)
    assert np.sum(np.abs(cross)) / 2 == pytest.approx(0.3 * 0.2, rel=1e-12)


@pytest.mark.parametrize("make", ["grid", "explicit"])
def test_a_edges_are_the_unique_mesh_edges(make: str) -> None:
    if make == "grid":
        t = Template.grid(5, 6, 0.25, 0.2)
    else:
        rng = np.random.default_rng(3)
        pts = rng.uniform(-1, 1, (12, 3))
        tris = np.array([[0, 1, 2], [2, 1, 3], [3, 4, 2], [5, 6, 7], [7, 6, 8], [8, 9, 10], [10, 11, 0], [0, 11, 1]])
        t = Template(pts, tris, bending=0.7)
    expected = sorted(mesh_edges(t.triangles))
    got = as_pairs(t.edges_a)
    assert got == expected  # sorted, i < j, no duplicates
    assert all(i < j for i, j in got)
    assert t.edges_a.dtype == np.int64 and t.edges_a.shape == (len(expected), 2)


@pytest.mark.parametrize("make", ["grid", "explicit", "delaunay"])
def test_b_edges_are_second_order_neighbours_not_mesh_edges(make: str) -> None:
    rng = np.random.default_rng(5)
    if make == "grid":
        t = Template.grid(5, 6, 0.25, 0.2)
    elif make == "explicit":
        pts = rng.uniform(-1, 1, (9, 3))
        t = Template(pts, [[0, 1, 2], [1, 3, 2], [3, 4, 2], [4, 5, 6], [6, 7, 8]])
    else:
        t = Template(np.column_stack([rng.uniform(-1, 1, (40, 2)), np.zeros(40)]))
    a = mesh_edges(t.triangles)
    expected = sorted(second_order_edges(t.n, a))
    got = as_pairs(t.edges_b)
    assert got == expected
    assert not set(got) & a
    assert len(got) > 0


def test_grid_b_edges_contain_the_bending_pairs() -> None:
    """Particles two apart along a row or a column are second-order neighbours on any grid mesh."""
    rows, cols = 4, 5
    b = set(as_pairs(Template.grid(rows, cols, 1.0, 1.0).edges_b))
    for r in range(rows):
        for c in range(cols - 2):
            assert (r * cols + c, r * cols + c + 2) in b
    for r in range(rows - 2):
        for c in range(cols):
            assert (r * cols + c, (r + 2) * cols + c) in b


def _tilted_cloud(rng: np.random.Generator, n: int = 120) -> tuple[np.ndarray, np.ndarray]:
    """Scattered points of a gently curved sheet, rotated and moved far from the origin.

    Returns the 3D cloud and the in-plane 2D coordinates it was made from.
    """
    uv = rng.uniform([-0.15, -0.1], [0.15, 0.1], (n, 2))
    z = 0.02 * np.sin(8 * uv[:, 0]) + 0.005 * rng.normal(size=n)  # non-planar-ish
    local = np.column_stack([uv, z])
    r = random_rotation(rng)
    return local @ r.T + np.array([0.3, -0.2, 1.5]), uv


def _hull_area(p: np.ndarray) -> float:
    """Area of the convex hull of 2D points (monotone chain + shoelace)."""
    pts = sorted(map(tuple, p.tolist()))

    def cross(o: tuple, a: tuple, b: tuple) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple] = []
    upper: list[tuple] = []
    for q in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    for q in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    hull = np.array(lower[:-1] + upper[:-1])
    x, y = hull[:, 0], hull[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _inside(q: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Which 2D points q lie strictly inside triangle abc."""

    def side(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        return (p1[0] - p0[0]) * (q[:, 1] - p0[1]) - (p1[1] - p0[1]) * (q[:, 0] - p0[0])

    s1, s2, s3 = side(a, b), side(b, c), side(c, a)
    return ((s1 > 0) & (s2 > 0) & (s3 > 0)) | ((s1 < 0) & (s2 < 0) & (s3 < 0))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_delaunay_of_a_tilted_cloud_is_a_valid_triangulation(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cloud, _ = _tilted_cloud(rng)
    t = Template(cloud, bending=0.4)
    np.testing.assert_array_equal(t.rest, cloud)
    tri = t.triangles
    n = len(cloud)
    assert tri.ndim == 2 and tri.shape[1] == 3 and len(tri) > 0
    assert tri.min() >= 0 and tri.max() < n
    assert np.all((tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2]))
    # every point is a vertex
    assert set(np.unique(tri).tolist()) == set(range(n))
    # no triangle twice
    assert len({tuple(sorted(r)) for r in tri.tolist()}) == len(tri)
    # triangulated disc: V - E + F = 1; every edge borders one or two triangles
    edges = mesh_edges(tri)
    assert n - len(edges) + len(tri) == 1
    count: dict[tuple[int, int], int] = {}
    for a, b, c in tri.tolist():
        for e in ((a, b), (b, c), (c, a)):
            key = (min(e), max(e))
            count[key] = count.get(key, 0) + 1
    assert set(count.values()) <= {1, 2}
    # in the best-fit plane: non-degenerate, consistently oriented, not overlapping, inside the
    # convex hull and covering most of it (long thin triangles along the border may be peeled off)
    c = cloud - cloud.mean(0)
    axes = np.linalg.svd(c, full_matrices=False)[2]
    p2 = c @ axes[:2].T
    a, b, cc = (p2[tri[:, k]] for k in range(3))
    signed = 0.5 * ((b - a)[:, 0] * (cc - a)[:, 1] - (b - a)[:, 1] * (cc - a)[:, 0])
    assert np.all(np.abs(signed) > 1e-9)
    assert np.all(signed > 0) or np.all(signed < 0)
    hull = _hull_area(p2)
    assert 0.75 * hull < np.sum(np.abs(signed)) <= hull * (1 + 1e-9)
    centroids = (a + b + cc) / 3
    for k in range(len(tri)):
        inside = _inside(centroids, a[k], b[k], cc[k])
        inside[k] = False
        assert not inside.any(), f"triangle {k} overlaps another"
    # 3D triangles are non-degenerate too
    e1, e2 = cloud[tri[:, 1]] - cloud[tri[:, 0]], cloud[tri[:, 2]] - cloud[tri[:, 0]]
    assert np.all(np.linalg.norm(np.cross(e1, e2), axis=1) > 1e-9)
    # Delaunay: no point strictly inside a triangle's circumcircle (in the plane)
    for (i, j, k), pa, pb, pc in zip(tri.tolist(), a, b, cc, strict=True):
        m = np.array([[pb[0] - pa[0], pb[1] - pa[1]], [pc[0] - pa[0], pc[1] - pa[1]]])
        rhs = 0.5 * np.array([pb @ pb - pa @ pa, pc @ pc - pa @ pa])
        centre = np.linalg.solve(m, rhs)
        radius2 = np.sum((pa - centre) ** 2)
        d2 = np.sum((p2 - centre) ** 2, axis=1)
        d2[[i, j, k]] = np.inf
        assert d2.min() >= radius2 * (1 - 1e-7)
    # the B edges follow from the mesh
    assert as_pairs(t.edges_b) == sorted(second_order_edges(n, edges))


def test_delaunay_of_collinear_points_is_refused() -> None:
    pts = np.column_stack([np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)])
    with pytest.raises(ShapeServoError, match="collinear"):
        Template(pts)


def test_bending_and_with_bending() -> None:
    t = Template.grid(3, 4, 0.3, 0.2, bending=1.0)
    assert t.bending == 1.0
    soft = t.with_bending(0.25)
    assert soft.bending == 0.25
    np.testing.assert_array_equal(soft.rest, t.rest)
    np.testing.assert_array_equal(soft.triangles, t.triangles)
    np.testing.assert_array_equal(soft.edges_b, t.edges_b)
    assert t.bending == 1.0  # unchanged


def test_save_load_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(11)
    cloud, _ = _tilted_cloud(rng, 30)
    t = Template(cloud, bending=0.35)
    path = t.save(tmp_path / "sheet.npz")
    assert path.is_file()
    u = Template.load(path)
    np.testing.assert_array_equal(u.rest, t.rest)
    np.testing.assert_array_equal(u.triangles, t.triangles)
    np.testing.assert_array_equal(u.edges_a, t.edges_a)
    np.testing.assert_array_equal(u.edges_b, t.edges_b)
    assert u.bending == t.bending
    # loading accepts a str path too
    assert Template.load(str(path)).n == t.n


def test_load_rejects_foreign_and_missing_files(tmp_path) -> None:
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, rest=np.zeros((3, 3)))
    with pytest.raises(ShapeServoError, match="not a shapeservo template"):
        Template.load(foreign)
    with pytest.raises(ShapeServoError, match="cannot read template"):
        Template.load(tmp_path / "missing.npz")


def test_accepts_integer_float32_and_non_contiguous_points() -> None:
    base = Template.grid(3, 3, 2.0, 2.0)
    ints = Template(np.round(base.rest).astype(np.int32), base.triangles)
    np.testing.assert_array_equal(ints.rest, np.round(base.rest))
    f32 = Template(base.rest.astype(np.float32), base.triangles)
    np.testing.assert_allclose(f32.rest, base.rest)
    wide = np.hstack([base.rest, base.rest])[:, ::2]  # a strided view
    strided = Template(wide, base.triangles)
    np.testing.assert_array_equal(strided.rest, wide)
    lists = Template(base.rest.tolist(), base.triangles.tolist())
    np.testing.assert_array_equal(lists.edges_a, base.edges_a)


def test_from_photo_is_the_perception_template() -> None:
    """Template.from_photo is the template of perception.template_from_photo (one implementation)."""
    from shapeservo.perception import template_from_photo
    from shapeservo.printable import MarkerSpec, default_marker_size, smallest_dictionary
    from shapeservo.render import Renderer
    from shapeservo.synthetic import a4_sheet, default_camera

    sheet = a4_sheet()
    spec = MarkerSpec(smallest_dictionary(sheet.n), default_marker_size(sheet), np.arange(sheet.n))
    img = Renderer(sheet, spec, default_camera()).render(sheet.rest + np.array([0.0, 0.0, 0.55]))
    kw = {"marker_size_m": spec.marker_size, "dictionary": spec.dictionary}
    via_class = Template.from_photo(img, default_camera(), **kw)
    direct = template_from_photo(img, default_camera(), **kw).template
    assert via_class.n == sheet.n
    np.testing.assert_array_equal(via_class.rest, direct.rest)
    spacing = np.linalg.norm(via_class.rest[1] - via_class.rest[0])
    assert abs(spacing - 0.297 / 9) < 1e-3  # the grid pitch, metres
