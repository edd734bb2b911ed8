"""Shared fixtures and independent reference computations for the shapeservo tests.

The helpers here (rotations, rigid fits, mesh edges) are written with plain
numpy so that the tests compare the package against a second implementation
rather than against itself.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from shapeservo import Camera, Template
from shapeservo import synthetic as syn
from shapeservo.printable import MarkerSpec, default_marker_size, smallest_dictionary
from shapeservo.render import Renderer

REPO_ROOT = Path(__file__).resolve().parents[1]
KINECT_NPZ = REPO_ROOT.parent / "shared" / "datasets" / "kinect_paper" / "kinect_paper.npz"

ROWS, COLS = 8, 10  # the A4 sheet of synthetic.a4_sheet(): 10 columns (x) by 8 rows (y)

# Hypothesis profiles of tests/test_fuzz.py (about 30 properties): "ci" (the default) runs 100 examples
# per property, a few thousand in all, in about a minute; "long" runs 1,000 per property (>= 20,000 in
# all): HYPOTHESIS_PROFILE=long python -m pytest tests/test_fuzz.py
_FUZZ = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow, HealthCheck.filter_too_much]}
settings.register_profile("ci", max_examples=100, derandomize=True, print_blob=True, **_FUZZ)
settings.register_profile("long", max_examples=1000, print_blob=True, **_FUZZ)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


# Several tests send SIGINT to a child (Ctrl-C during track(), a constructor, a sweep, the Rerun server)
# and expect the default reaction. A shell script that starts pytest in the background (`cmd &`) makes
# it ignore SIGINT, and an ignored signal stays ignored across exec, so those children would never see
# it. Handled here (not ignored), it is reset to the default in every child.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


# ------------------------------------------------------------------ fixtures


@pytest.fixture(scope="session")
def sheet() -> Template:
    """The 10 x 8 A4 sheet (0.297 x 0.210 m), beta = 1."""
    return syn.a4_sheet()


@pytest.fixture(scope="session")
def camera() -> Camera:
    """640 x 480, f = 600 px, principal point at the centre."""
    return syn.default_camera()


@pytest.fixture(scope="session")
def spec(sheet: Template) -> MarkerSpec:
    """The printed marker layout of the sheet: marker k centred on particle k."""
    return MarkerSpec(smallest_dictionary(sheet.n), default_marker_size(sheet), np.arange(sheet.n))


@pytest.fixture(scope="session")
def renderer(sheet: Template, spec: MarkerSpec, camera: Camera) -> Renderer:
    """Draws the printed sheet on a deformed shape into the camera's image."""
    return Renderer(sheet, spec, camera)


@pytest.fixture(scope="session")
def all_ids(sheet: Template) -> np.ndarray:
    return np.arange(sheet.n, dtype=np.int64)


@pytest.fixture(scope="session")
def bent(sheet: Template) -> np.ndarray:
    """The sheet bent around a cylinder, curvature 5 1/m, 0.5 m in front of the camera."""
    return syn.cylinder_bend(sheet.rest, 5.0)


@pytest.fixture(scope="session")
def gripped_ids() -> np.ndarray:
    """The two 2 x 2 gripped patches of the tracking benchmark, concatenated (8 ids)."""
    return np.concatenate([syn.grid_patch(ROWS, COLS, side="left"), syn.grid_patch(ROWS, COLS, side="right")])


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240607)


def kinect_path_or_skip() -> Path:
    """The Kinect-paper NPZ; fails the test on CI when it is missing, skips it elsewhere."""
    if KINECT_NPZ.is_file():
        return KINECT_NPZ
    message = f"Kinect paper dataset not found at {KINECT_NPZ}"
    if os.environ.get("CI") == "true":
        pytest.fail(message)
    pytest.skip(message)


# --------------------------------------------------- independent references


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random proper rotation (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def rodrigues(theta_u: np.ndarray) -> np.ndarray:
    """exp([theta_u]x) by Rodrigues' formula."""
    theta = float(np.linalg.norm(theta_u))
    if theta < 1e-300:
        return np.eye(3)
    k = np.asarray(theta_u, dtype=float) / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * kx + (1.0 - np.cos(theta)) * kx @ kx


def rotation_angle(r: np.ndarray) -> float:
    """Angle (rad, in [0, pi]) of a rotation matrix."""
    return float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))


def make_pose(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = t
    return out


def random_pose(rng: np.random.Generator, *, max_t: float = 0.5) -> np.ndarray:
    return make_pose(random_rotation(rng), rng.uniform(-max_t, max_t, 3))


def apply(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """pose (4, 4) applied to points (N, 3)."""
    return pts @ pose[:3, :3].T + pose[:3, 3]


def kabsch(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """target_from_source (4, 4), the best proper rigid motion in the least-squares sense."""
    cs, ct = source.mean(0), target.mean(0)
    h = (source - cs).T @ (target - ct)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return make_pose(r, ct - r @ cs)


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((np.asarray(a) - np.asarray(b)) ** 2, axis=1))))


def mesh_edges(triangles: np.ndarray) -> set[tuple[int, int]]:
    """The unique undirected edges (i < j) of a triangle list."""
    edges: set[tuple[int, int]] = set()
    for a, b, c in np.asarray(triangles).tolist():
        for i, j in ((a, b), (b, c), (c, a)):
            edges.add((min(i, j), max(i, j)))
    return edges


def second_order_edges(n: int, edges: set[tuple[int, int]]) -> set[tuple[int, int]]:
    """Pairs (i < j) that share a mesh neighbour and are not themselves a mesh edge."""
    neighbours: list[set[int]] = [set() for _ in range(n)]
    for i, j in edges:
        neighbours[i].add(j)
        neighbours[j].add(i)
    out: set[tuple[int, int]] = set()
    for i in range(n):
        for j in range(i + 1, n):
            if (i, j) not in edges and neighbours[i] & neighbours[j]:
                out.add((i, j))
    return out


def as_pairs(edges: np.ndarray) -> list[tuple[int, int]]:
    return [(int(i), int(j)) for i, j in np.asarray(edges)]


def mirror_through_best_plane(shape: np.ndarray) -> np.ndarray:
    """The shape reflected through its least-squares plane: a bend turned the other way."""
    c = shape.mean(0)
    normal = np.linalg.svd(shape - c)[2][2]
    return shape - 2.0 * ((shape - c) @ normal)[:, None] * normal


# ------------------------------------------------------------------ sweeps

# result fields that are measured (time, memory), not computed
SWEEP_TIMING_SUFFIXES = ("_ms_median", "_s_median", "_ms", "wall_s", "cpu_s", "rss_mb", "rss_mb_max")


def untimed(value: Any) -> Any:
    """A sweep's JSON data without the fields that measure time (they differ between two executions)."""
    if isinstance(value, dict):
        return {k: untimed(v) for k, v in value.items() if not k.endswith(SWEEP_TIMING_SUFFIXES)}
    if isinstance(value, list):
        return [untimed(v) for v in value]
    return value


def load_bench(name: str) -> ModuleType:
    """The module benches/NAME.py (benches are scripts, not a package), registered in sys.modules."""
    spec = importlib.util.spec_from_file_location(name, REPO_ROOT / "benches" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module
