"""Bad input: every case raises ShapeServoError naming the problem; no Rust panic ever reaches Python."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from conftest import COLS, ROWS
from shapeservo import (
    Camera,
    Patch,
    ShapeController,
    ShapeServoError,
    ShapeTracker,
    Template,
    TrackingDivergedError,
    _core,
    evaluation,
)
from shapeservo import synthetic as syn
from shapeservo.calibration import Board, calibrate, load_camera, save_camera
from shapeservo.goal import load_goal
from shapeservo.perception import (
    ArucoMatcher,
    KltMatcher,
    as_gray,
    open_source,
    quad_centres,
    template_from_photo,
    track_frames,
)
from shapeservo.plots import figure_path
from shapeservo.printable import MarkerSpec, check_spec, make_template
from shapeservo.quality import LossThresholds
from shapeservo.render import Renderer
from shapeservo.robots import Arm
from shapeservo.scenario import load_scenario
from shapeservo.sim import simulate
from shapeservo.sweep import sweep

SHEET = syn.a4_sheet()
CAM = syn.default_camera()
N = SHEET.n
IDS = np.arange(N)
TRUTH = syn.cylinder_bend(SHEET.rest, 5.0)
PX = CAM.project(TRUTH)
GRIP = [syn.grid_patch(ROWS, COLS, side="left"), syn.grid_patch(ROWS, COLS, side="right")]
PATCHES = [Patch.from_shape(g, TRUTH, np.eye(4)) for g in GRIP]
POSES = np.stack([np.eye(4), np.eye(4)])
PHOTO = np.full((480, 640), 128, np.uint8)
BOARD = Board("chessboard", 9, 6, 0.03)
SPEC = MarkerSpec("DICT_4X4_100", 0.01, IDS)


def _with(a: np.ndarray, index: tuple[int, ...], value: float) -> np.ndarray:
    out = np.array(a, dtype=float, copy=True)
    out[index] = value
    return out


def _tracker(**kw: Any) -> ShapeTracker:
    return ShapeTracker(SHEET, CAM, **kw)


def _controller(**kw: Any) -> ShapeController:
    return ShapeController(SHEET, PATCHES, **kw)


def _pose_stack(first: np.ndarray) -> np.ndarray:
    return np.stack([first, np.eye(4)])


_REFLECTION = np.diag([-1.0, 1.0, 1.0, 1.0])
_SHEARED = np.eye(4)
_SHEARED[0, 1] = 0.1
_SCALED = np.diag([2.0, 2.0, 2.0, 1.0])
_BAD_LAST_ROW = np.eye(4)
_BAD_LAST_ROW[3, 0] = 0.5
_K = CAM.K

TRI = SHEET.triangles
CASES: list[tuple[str, Callable[[], object], str]] = [
    # ---- Template: points
    (
        "points strings",
        lambda: Template(np.array([["a", "b", "c"]] * 4)),
        "points must be a real numeric array",
    ),
    ("points complex", lambda: Template(SHEET.rest.astype(complex)), "points must be a real numeric array"),
    ("points bool", lambda: Template(SHEET.rest > 0), "points must be a real numeric array, got dtype bool"),
    (
        "points object",
        lambda: Template(np.array([[0, 0, 0], [1, 0, 0], [0, "x", 0]], dtype=object)),
        "real numeric",
    ),
    (
        "points ragged",
        lambda: Template([[0, 0, 0], [1, 0], [0, 1, 0]]),
        "points must be a real numeric array",
    ),
    ("points (N, 2)", lambda: Template(SHEET.rest[:, :2]), r"points must have shape \(N, 3\), got \(80, 2\)"),
    ("points 1-D", lambda: Template(SHEET.rest.ravel()), r"points must have shape \(N, 3\)"),
    ("points NaN", lambda: Template(_with(SHEET.rest, (7, 1), np.nan)), "points contains a non-finite value"),
    ("points inf", lambda: Template(_with(SHEET.rest, (0, 2), np.inf)), "points contains a non-finite value"),
    ("points -inf", lambda: Template(_with(SHEET.rest, (0, 0), -np.inf), TRI), "non-finite"),
    ("duplicate rest", lambda: Template(np.vstack([SHEET.rest, SHEET.rest[5:6]])), "duplicate rest point"),
    (
        "duplicate rest, mesh",
        lambda: Template(np.vstack([SHEET.rest, SHEET.rest[5:6]]), TRI),
        "duplicate rest",
    ),
    ("2 particles", lambda: Template(SHEET.rest[:2]), "at least 3 particles, got 2"),
    ("0 particles", lambda: Template(np.zeros((0, 3))), "at least 3 particles, got 0"),
    ("too far apart", lambda: Template(SHEET.rest * 1e200, TRI), "too far apart"),
    # ---- Template: triangles
    ("tri out of range", lambda: Template(SHEET.rest, [[0, 1, 80]]), "vertex 80 is out of range"),
    ("tri negative", lambda: Template(SHEET.rest, [[0, -1, 2]]), "vertex -1 is out of range"),
    ("tri repeated vertex", lambda: Template(SHEET.rest, [[0, 1, 1]]), "repeated vertex"),
    ("tri non-integer", lambda: Template(SHEET.rest, [[0, 1, 2.5]]), "integer vertex indices"),
    (
        "tri strings",
        lambda: Template(SHEET.rest, np.array([["0", "1", "2"]])),
        "triangles must be a real numeric",
    ),
    ("tri bool", lambda: Template(SHEET.rest, np.array([[True, False, True]])), "triangles.*dtype bool"),
    ("tri (M, 2)", lambda: Template(SHEET.rest, [[0, 1]]), r"triangles must have shape \(M, 3\)"),
    ("tri empty", lambda: Template(SHEET.rest, np.zeros((0, 3), dtype=int)), "no triangles"),
    ("tri NaN", lambda: Template(SHEET.rest, [[0, 1, np.nan]]), "triangles contains a non-finite"),
    (
        "tri uint64 huge",
        lambda: Template(SHEET.rest, np.array([[0, 1, 2**63 + 5]], dtype=np.uint64)),
        f"vertex {2**63 + 5} is out of range",
    ),
    ("tri float huge", lambda: Template(SHEET.rest, [[0, 1, 1e30]]), "out of range"),
    (
        "zero-length edge",
        lambda: Template(np.array([[0.0, 0, 0], [1e-17, 0, 0], [0, 1, 0]]), [[0, 1, 2]]),
        r"edge \(0, 1\) has zero rest length",
    ),
    (
        "collinear points",
        lambda: Template(np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])),
        "collinear",
    ),
    # ---- Template: bending
    ("bending 0", lambda: Template(SHEET.rest, TRI, bending=0.0), r"bending \(beta\) = 0 is out of range"),
    (
        "bending -0.1",
        lambda: Template(SHEET.rest, TRI, bending=-0.1),
        r"bending \(beta\) = -0.1 is out of range",
    ),
    (
        "bending 1.5",
        lambda: Template(SHEET.rest, TRI, bending=1.5),
        r"bending \(beta\) = 1.5 is out of range",
    ),
    ("bending nan", lambda: Template(SHEET.rest, TRI, bending=float("nan")), r"bending \(beta\) = NaN"),
    ("bending inf", lambda: Template(SHEET.rest, bending=float("inf")), r"bending \(beta\)"),
    ("grid bending 0", lambda: Template.grid(3, 3, 1.0, 1.0, bending=0.0), r"bending \(beta\)"),
    ("grid bending nan", lambda: syn.a4_sheet(bending=float("nan")), r"bending \(beta\)"),
    ("with_bending 2", lambda: SHEET.with_bending(2.0), r"bending \(beta\) = 2"),
    # ---- Template.grid
    ("grid 1 row", lambda: Template.grid(1, 5, 1.0, 1.0), "at least 2 rows and 2 columns, got 1 x 5"),
    ("grid negative", lambda: Template.grid(-3, 5, 1.0, 1.0), "at least 2 rows and 2 columns"),
    ("grid width nan", lambda: Template.grid(3, 3, float("nan"), 1.0), "width = NaN is out of range"),
    ("grid height 0", lambda: Template.grid(3, 3, 1.0, 0.0), "height = 0 is out of range"),
    # ---- integers are integers, finite values finite, strings from their set (issue 9)
    ("grid 2.9 x 3.9", lambda: Template.grid(2.9, 3.9, 0.3, 0.2), "rows must be an integer, got 2.9"),
    ("grid '5' x '5'", lambda: Template.grid("5", "5", 0.3, 0.2), "rows must be an integer, got '5'"),
    ("grid inf rows", lambda: Template.grid(float("inf"), 3, 0.3, 0.2), "rows must be an integer, got inf"),
    ("grid 2**70 rows", lambda: Template.grid(2**70, 3, 0.3, 0.2), "rows = 1180591620717411303424 is out of range"),
    ("grid bending True", lambda: Template.grid(3, 3, 0.3, 0.2, bending=True), r"bending \(beta\) must be a real"),
    ("grid 1e300 wide", lambda: Template.grid(3, 3, 1e300, 1e300), "too large: the rest lengths overflow"),
    ("bending True", lambda: Template(SHEET.rest, bending=True), r"bending \(beta\) must be a real number"),
    ("max_iters True", lambda: _tracker(max_iters=True), "max_iters must be an integer, got True"),
    ("solver_iters 2.9", lambda: _tracker(solver_iters=2.9), "solver_iters must be an integer, got 2.9"),
    ("max_iters inf", lambda: _tracker(max_iters=float("inf")), "max_iters must be an integer, got inf"),
    ("solver_iters 2**70", lambda: _tracker(solver_iters=2**70), "solver_iters = 1180591620717411303424 is out"),
    ("eps '1e-5'", lambda: _tracker(eps="1e-5"), "eps must be a real number"),
    ("controller solver_iters 0.7", lambda: _controller(solver_iters=0.7), "solver_iters must be an integer, got 0.7"),
    ("controller lam None", lambda: _controller(lam=None), "lam must be a real number"),
    (
        "patch float ids",
        lambda: ShapeController(SHEET, [(np.array([0.0, 1.0, 2.0]), TRUTH[:3])]),
        "integer particle ids",
    ),
    (
        "grid_patch too big",
        lambda: syn.grid_patch(4, 5, side="left", size=6),
        "size = 6 is out of range: >= 1 and <= 4",
    ),
    ("grid_patch middle", lambda: syn.grid_patch(4, 5, side="middle"), "side must be one of 'left', 'right'"),
    ("camera size float", lambda: Camera(_K, size=(640.5, 480)), "image width must be an integer"),
    ("K 1e300", lambda: Camera([[1e300, 0, 0], [0, 1e-300, 0], [0, 0, 1]]), "K is out of range|K is singular"),
    ("K f 1e9", lambda: Camera([[1e9, 0, 320], [0, 1e9, 240], [0, 0, 1]]), "K is out of range"),
    ("as_gray float > 255", lambda: as_gray(np.full((16, 16), 300.0)), r"float64 frame of shape \(16, 16\) has values"),
    ("as_gray float NaN", lambda: as_gray(np.full((16, 16), np.nan)), "holds NaN or inf"),
    ("as_gray int32 negative", lambda: as_gray(np.full((16, 16), -1, np.int32)), "int32 frame"),
    ("as_gray complex", lambda: as_gray(np.ones((16, 16), complex)), "dtype complex128"),
    ("as_gray 2 channels", lambda: as_gray(np.ones((16, 16, 2), np.uint8)), r"got shape \(16, 16, 2\)"),
    ("aruco float64 > 255", lambda: ArucoMatcher(dictionary="DICT_4X4_50").match(np.full((16, 16), 1e3)), "values"),
    ("klt redetect 1.5", lambda: KltMatcher(ArucoMatcher(dictionary="DICT_4X4_50"), redetect_every=1.5), "integer"),
    ("loss thresholds", lambda: LossThresholds(reprojection_rms_px=-1.0), "reprojection_rms_px = -1.0 is out"),
    ("board None cols", lambda: Board("chessboard", None, 6, 0.03), "board cols must be an integer"),  # type: ignore[arg-type]
    ("demo frames 0", lambda: evaluation.eval_tracking(frames=0), "frames = 0 is out of range"),
    ("demo sigma nan", lambda: evaluation.eval_tracking(sigma_px=float("nan")), "sigma_px = nan is out of range"),
    (
        "demo sigma beyond the image",  # ran: 1e9 px of noise on a 640 x 480 camera, "RMSE 104 mm"
        lambda: evaluation.eval_tracking(frames=2, sigma_px=1e9),
        r"sigma_px = 1e\+09 exceeds the image's diagonal \(800 px\)",
    ),
    ("demo visible 81", lambda: evaluation.eval_tracking(frames=2, visible=81), "visible = 81 is out of range"),
    ("counts 1.5", lambda: evaluation.eval_tracking_matches(counts=[1.5]), "a count of matches must be an integer"),
    # ---- Camera
    ("K zeros", lambda: Camera(np.zeros((3, 3))), "K is singular"),
    ("K fy 0", lambda: Camera([[600, 0, 320], [0, 0, 240], [0, 0, 1]]), "K is singular"),
    ("K tiny", lambda: Camera([[1e-7, 0, 0], [0, 1e-7, 0], [0, 0, 1]]), "K is singular"),
    ("K negative f", lambda: Camera([[-600, 0, 320], [0, 600, 240], [0, 0, 1]]), "non-positive focal"),
    ("K NaN", lambda: Camera(_with(_K, (0, 2), np.nan)), "K contains a non-finite value"),
    ("K inf", lambda: Camera(_with(_K, (1, 1), np.inf)), "K contains a non-finite value"),
    ("K (2, 2)", lambda: Camera(np.eye(2)), r"K must have shape \(3, 3\)"),
    ("K strings", lambda: Camera(np.full((3, 3), "1")), "K must be a real numeric array"),
    ("K complex", lambda: Camera(_K.astype(complex)), "K must be a real numeric array"),
    ("K bool", lambda: Camera(np.eye(3, dtype=bool)), "K must be a real numeric array"),
    ("K last row", lambda: Camera([[600, 0, 320], [0, 600, 240], [0, 0, 2]]), "last row"),
    ("K lower", lambda: Camera([[600, 0, 320], [3, 600, 240], [0, 0, 1]]), "upper triangular"),
    ("dist NaN", lambda: Camera(_K, [np.nan, 0, 0, 0, 0]), "dist contains a non-finite"),
    ("dist length", lambda: Camera(_K, [0.1, 0.0, 0.0]), "dist must have"),
    (
        "dist complex",
        lambda: Camera(_K, np.array([0.1, 0, 0, 0, 0], dtype=complex)),
        "dist must be a real numeric",
    ),
    ("size 0", lambda: Camera(_K, size=(0, 480)), "size: image width = 0 is out of range"),
    ("rays NaN", lambda: CAM.rays([[1.0, np.nan]]), "pixels contains a non-finite"),
    ("rays (N, 3)", lambda: CAM.rays(np.ones((4, 3))), r"pixels must have shape \(N, 2\)"),
    ("project NaN", lambda: CAM.project([[0.0, np.nan, 1.0]]), "points contains a non-finite"),
    ("in_image str", lambda: CAM.in_image(np.array([["1", "2"]])), "pixels must be a real numeric"),
    # ---- ShapeTracker: parameters
    ("damping 1", lambda: _tracker(damping=1.0), r"damping = 1 is out of range: \[0, 1\)"),
    ("damping -0.1", lambda: _tracker(damping=-0.1), r"damping = -0.1 is out of range"),
    ("damping nan", lambda: _tracker(damping=float("nan")), "damping = NaN"),
    ("eps nan", lambda: _tracker(eps=float("nan")), "eps = NaN is out of range"),
    ("eps negative", lambda: _tracker(eps=-1e-3), "eps = -0.001 is out of range"),
    ("max_iters 0", lambda: _tracker(max_iters=0), "max_iters = 0 is out of range"),
    ("solver_iters 0", lambda: _tracker(solver_iters=0), "solver_iters = 0 is out of range"),
    ("init_max_iters 0", lambda: _tracker(init_max_iters=0), "init_max_iters = 0 is out of range"),
    ("init_eps -1", lambda: _tracker(init_eps=-1.0), "init_eps = -1.0 is out of range"),
    ("init_eps inf", lambda: _tracker(init_eps=float("inf")), "init_eps = inf is out of range"),
    ("tracker template", lambda: ShapeTracker(SHEET.rest, CAM), "template must be a shapeservo.Template"),
    ("tracker camera", lambda: ShapeTracker(SHEET, _K), "camera must be a shapeservo.Camera"),
    # ---- ShapeTracker: ids and pixels
    ("ids negative", lambda: _tracker().track(PX[:3], [0, 1, -1]), "ids: particle id -1 is out of range"),
    ("ids too large", lambda: _tracker().track(PX[:3], [0, 1, N]), f"ids: particle id {N} is out of range"),
    (
        "ids huge",
        lambda: _tracker().track(PX[:3], [0, 1, 10**12]),
        "particle id 1000000000000 is out of range",
    ),
    (
        "ids uint64 huge",
        lambda: _tracker().track(PX[:3], np.array([0, 1, 2**64 - 1], dtype=np.uint64)),
        f"particle id {2**64 - 1} is out of range",
    ),
    (
        "ids repeated",
        lambda: _tracker().track(PX[:3], [4, 1, 4]),
        "ids: particle id 4 appears more than once",
    ),
    ("ids float", lambda: _tracker().track(PX[:3], [0.0, 1.0, 2.0]), "ids must be integer particle ids"),
    ("ids bool", lambda: _tracker().track(PX[:3], [True, False, True]), "ids must be integer particle ids"),
    ("ids strings", lambda: _tracker().track(PX[:3], ["0", "1", "2"]), "ids must be integer particle ids"),
    ("ids 2-D", lambda: _tracker().track(PX[:3], [[0, 1, 2]]), "ids must be a 1-D array"),
    ("ids ragged", lambda: _tracker().track(PX[:3], [[0, 1], [2]]), "ids must be a real numeric array"),
    (
        "pixels/ids lengths",
        lambda: _tracker().track(PX[:4], [0, 1, 2]),
        "pixels and ids differ in length: 4 pixels, 3",
    ),
    (
        "pixels empty, ids",
        lambda: _tracker().track(np.empty((0, 2)), [0, 1, 2]),
        "differ in length: 0 pixels, 3",
    ),
    ("pixels, ids empty", lambda: _tracker().track(PX[:3], []), "differ in length: 3 pixels, 0 ids"),
    (
        "pixels NaN",
        lambda: _tracker().track(_with(PX[:3], (1, 0), np.nan), [0, 1, 2]),
        "pixels contains a non-finite",
    ),
    (
        "pixels inf",
        lambda: _tracker().track(_with(PX[:3], (2, 1), np.inf), [0, 1, 2]),
        "pixels contains a non-finite",
    ),
    (
        "pixels (k, 3)",
        lambda: _tracker().track(TRUTH[:3], [0, 1, 2]),
        r"pixels must have shape \(N, 2\), got \(3, 3\)",
    ),
    (
        "pixels complex",
        lambda: _tracker().track(PX[:3].astype(complex), [0, 1, 2]),
        "pixels must be a real numeric",
    ),
    (
        "pixels strings",
        lambda: _tracker().track(PX[:3].astype(str), [0, 1, 2]),
        "pixels must be a real numeric",
    ),
    ("pixels bool", lambda: _tracker().track(PX[:3] > 100, [0, 1, 2]), "pixels must be a real numeric.*bool"),
    # ---- ShapeTracker: known points
    (
        "known NaN",
        lambda: _tracker().track(PX, IDS, known_ids=[3, 4], known_points=_with(TRUTH[[3, 4]], (1, 2), np.nan)),
        "known_points contains a non-finite",
    ),
    (
        "known inf",
        lambda: _tracker().track(PX, IDS, known_ids=[3], known_points=[[np.inf, 0, 0]]),
        "known_points contains a non-finite",
    ),
    (
        "known_ids alone",
        lambda: _tracker().track(PX, IDS, known_ids=[3]),
        "known_ids and known_points must be given",
    ),
    (
        "known_points alone",
        lambda: _tracker().track(PX, IDS, known_points=TRUTH[:1]),
        "must be given together",
    ),
    (
        "known lengths",
        lambda: _tracker().track(PX, IDS, known_ids=[3, 4], known_points=TRUTH[:1]),
        "known_ids and known_points differ in length: 2 ids, 1 points",
    ),
    (
        "known id too large",
        lambda: _tracker().track(PX, IDS, known_ids=[N + 5], known_points=TRUTH[:1]),
        f"known_ids: particle id {N + 5} is out of range",
    ),
    (
        "known id negative",
        lambda: _tracker().track(PX, IDS, known_ids=[-2], known_points=TRUTH[:1]),
        "known_ids: particle id -2 is out of range",
    ),
    (
        "known id repeated",
        lambda: _tracker().track(PX, IDS, known_ids=[3, 3], known_points=TRUTH[:2]),
        "known_ids: particle id 3 appears more than once",
    ),
    (
        "known points (k, 2)",
        lambda: _tracker().track(PX, IDS, known_ids=[3], known_points=[[0.0, 0.0]]),
        r"known_points must have shape \(N, 3\)",
    ),
    (
        "known points complex",
        lambda: _tracker().track(PX, IDS, known_ids=[3], known_points=TRUTH[3:4].astype(complex)),
        "known_points must be a real numeric",
    ),
    # ---- from scratch
    (
        "scratch 2 visible",
        lambda: _tracker().initialize(PX[:2], [0, 1]),
        "at least 3 visible or known particles",
    ),
    (
        "scratch 0 visible",
        lambda: _tracker().initialize(np.empty((0, 2)), []),
        "at least 3 visible or known particles",
    ),
    ("scratch collinear", lambda: _tracker().initialize(PX[:4], [0, 1, 2, 3]), "collinear"),
    (
        "scratch 1 visible 1 known",
        lambda: _tracker().initialize_result(PX[:1], [0], known_ids=[50], known_points=TRUTH[50:51]),
        "at least 3 visible or known particles",
    ),
    ("reset NaN", lambda: _tracker().reset(_with(TRUTH, (10, 1), np.nan)), "shape contains a non-finite"),
    (
        "reset wrong n",
        lambda: _tracker().reset(TRUTH[:-1]),
        r"shape must have shape \(80, 3\), got \(79, 3\)",
    ),
    # ---- ShapeController: construction
    (
        "patch 2 particles",
        lambda: ShapeController(SHEET, [([0, 1], TRUTH[:2])]),
        "patch 0 is degenerate: fewer than 3",
    ),
    ("patch 0 particles", lambda: ShapeController(SHEET, [([], np.zeros((0, 3)))]), "patch 0 is degenerate"),
    (
        "patch collinear",
        lambda: ShapeController(SHEET, [([0, 1, 2], SHEET.rest[:3])]),
        "patch 0 is degenerate.*collinear",
    ),
    (
        "patch nearly collinear",
        lambda: ShapeController(SHEET, [PATCHES[0], ([0, 1, 2], np.array([[0, 0, 0], [1, 0, 0], [2, 1e-12, 0.0]]))]),
        "patch 1 is degenerate.*collinear",
    ),
    (
        "patch id too large",
        lambda: ShapeController(SHEET, [([0, 1, 99], TRUTH[:3])]),
        "patch 0 ids: particle id 99",
    ),
    (
        "patch id negative",
        lambda: ShapeController(SHEET, [([0, -1, 11], TRUTH[:3])]),
        "patch 0 ids: particle id -1",
    ),
    (
        "patch id repeated",
        lambda: ShapeController(SHEET, [([0, 11, 0], TRUTH[:3])]),
        "particle id 0 appears more",
    ),
    (
        "patch lengths",
        lambda: ShapeController(SHEET, [([0, 1, 11, 12], TRUTH[:3])]),
        "patch 0 has 4 ids but 3 points",
    ),
    (
        "patch NaN",
        lambda: ShapeController(SHEET, [([0, 1, 11], np.full((3, 3), np.nan))]),
        "points_ee contains a non-f",
    ),
    (
        "patch not a pair",
        lambda: ShapeController(SHEET, [PATCHES[0], 5]),
        "patch 1 must be a Patch or a pair",
    ),
    ("no patches", lambda: ShapeController(SHEET, []), "at least one patch"),
    ("controller template", lambda: ShapeController(CAM, PATCHES), "template must be a shapeservo.Template"),
    ("lam 0", lambda: _controller(lam=0.0), r"lam = 0 is out of range: \(0, 1\)"),
    ("lam 1", lambda: _controller(lam=1.0), r"lam = 1 is out of range: \(0, 1\)"),
    ("lam -0.5", lambda: _controller(lam=-0.5), "lam = -0.5 is out of range"),
    ("lam 1.5", lambda: _controller(lam=1.5), "lam = 1.5 is out of range"),
    ("lam nan", lambda: _controller(lam=float("nan")), "lam = NaN is out of range"),
    ("eps_c negative", lambda: _controller(eps_c=-0.01), "eps_c = -0.01 is out of range"),
    ("eps_c inf", lambda: _controller(eps_c=float("inf")), "eps_c = inf is out of range"),
    ("max_step_m nan", lambda: _controller(max_step_m=float("nan")), "max_step_m = NaN is out of range"),
    ("max_step_rad -1", lambda: _controller(max_step_rad=-1.0), "max_step_rad = -1 is out of range"),
    ("fsi solver_iters -1", lambda: _controller(solver_iters=-1), "solver_iters = -1 is out of range"),
    # ---- ShapeController.step
    (
        "cfe sheared",
        lambda: _controller().step(TRUTH, TRUTH, _pose_stack(_SHEARED)),
        r"camera_from_ee\[0\].*not orthonormal",
    ),
    ("cfe scaled", lambda: _controller().step(TRUTH, TRUTH, _pose_stack(_SCALED)), "not a rigid transform"),
    ("cfe reflection", lambda: _controller().step(TRUTH, TRUTH, _pose_stack(_REFLECTION)), "reflection"),
    (
        "cfe last row",
        lambda: _controller().step(TRUTH, TRUTH, _pose_stack(_BAD_LAST_ROW)),
        r"last row is not \[0, 0, 0, 1\]",
    ),
    (
        "cfe NaN",
        lambda: _controller().step(TRUTH, TRUTH, _pose_stack(_with(np.eye(4), (0, 3), np.nan))),
        "non-finite",
    ),
    (
        "cfe inf",
        lambda: _controller().step(TRUTH, TRUTH, _pose_stack(_with(np.eye(4), (1, 1), np.inf))),
        "non-finite",
    ),
    (
        "cfe count",
        lambda: _controller().step(TRUTH, TRUTH, np.eye(4)),
        "camera_from_ee has 1 poses for 2 patches",
    ),
    (
        "cfe (2, 3, 4)",
        lambda: _controller().step(TRUTH, TRUTH, np.zeros((2, 3, 4))),
        r"camera_from_ee must have shape",
    ),
    (
        "cfe strings",
        lambda: _controller().step(TRUTH, TRUTH, np.full((2, 4, 4), "1")),
        "camera_from_ee must be a real",
    ),
    (
        "desired NaN",
        lambda: _controller().step(TRUTH, _with(TRUTH, (3, 0), np.nan), POSES),
        "desired contains a non-f",
    ),
    (
        "desired inf",
        lambda: _controller().step(TRUTH, _with(TRUTH, (3, 0), -np.inf), POSES),
        "desired contains a non-f",
    ),
    (
        "tracked NaN",
        lambda: _controller().step(_with(TRUTH, (0, 0), np.nan), TRUTH, POSES),
        "tracked contains a non-f",
    ),
    (
        "desired wrong n",
        lambda: _controller().step(TRUTH, TRUTH[:79], POSES),
        r"desired must have shape \(80, 3\)",
    ),
    (
        "tracked (n, 2)",
        lambda: _controller().step(TRUTH[:, :2], TRUTH, POSES),
        r"tracked must have shape \(80, 3\)",
    ),
    (
        "desired complex",
        lambda: _controller().step(TRUTH, TRUTH.astype(complex), POSES),
        "desired must be a real",
    ),
    ("desired bool", lambda: _controller().step(TRUTH, TRUTH > 0, POSES), "desired must be a real numeric"),
    ("step overflow", lambda: _controller().step(TRUTH * 1e200, TRUTH, POSES), "too large"),
    # ---- Patch.from_shape
    ("grasp reflection", lambda: Patch.from_shape(GRIP[0], TRUTH, _REFLECTION), "reflection"),
    ("grasp sheared", lambda: Patch.from_shape(GRIP[0], TRUTH, _SHEARED), "not orthonormal"),
    ("grasp NaN", lambda: Patch.from_shape(GRIP[0], TRUTH, np.full((4, 4), np.nan)), "non-finite"),
    ("grasp two poses", lambda: Patch.from_shape(GRIP[0], TRUTH, POSES), "one"),
    (
        "grasp id too large",
        lambda: Patch.from_shape([0, 1, 999], TRUTH, np.eye(4)),
        "particle id 999 is out of range",
    ),
    ("grasp id repeated", lambda: Patch.from_shape([0, 1, 1], TRUTH, np.eye(4)), "appears more than once"),
    # ---- _core helpers
    ("rigid_fit collinear", lambda: _core.rigid_fit(SHEET.rest[:3], TRUTH[:3]), "collinear"),
    ("rigid_fit too few", lambda: _core.rigid_fit(TRUTH[:2], TRUTH[:2]), "fewer than 3"),
    (
        "rigid_fit lengths",
        lambda: _core.rigid_fit(TRUTH[:4], TRUTH[:3]),
        "target points: expected 4 entries, got 3",
    ),
    ("pose_error not rigid", lambda: _core.pose_error(np.zeros((4, 4))), "not a rigid transform"),
    ("pose_error reflection", lambda: _core.pose_error(_REFLECTION), "reflection"),
    ("pose_error (3, 3)", lambda: _core.pose_error(np.eye(3)), r"must have shape \(4, 4\)"),
    ("from_pose_error 5", lambda: _core.from_pose_error(np.zeros(5)), "6 finite numbers"),
    # ---- arguments of the wrong type or shape (bare TypeError / AttributeError / numpy errors, or accepted)
    (
        "open_source -1",
        lambda: open_source(-1),
        "camera index -1 is negative",
    ),  # SIGSEGV in cv2.VideoCapture
    (
        "open_source None",
        lambda: open_source(None),  # type: ignore[arg-type]
        "source must be a path, a URL or a camera index",
    ),
    (
        "load_camera None",
        lambda: load_camera(None),  # type: ignore[arg-type]
        "camera file must be a path",
    ),
    (
        "template save 3",
        lambda: SHEET.save(3),  # type: ignore[arg-type]
        "the output path must be a path",
    ),
    (
        "template save overwrite 'yes'",
        lambda: SHEET.save("t.npz", overwrite="yes"),  # type: ignore[arg-type]
        "overwrite must be True or False",
    ),
    (
        "overrides list",
        lambda: load_scenario("a4-sheet", overrides=[1, 2]),  # type: ignore[arg-type]
        "overrides must be a mapping",
    ),
    (
        "overrides int key",
        lambda: load_scenario("a4-sheet", overrides={1: 5}),  # type: ignore[dict-item]
        "keys must be scenario keys",
    ),
    (
        "controller patches None",
        lambda: ShapeController(SHEET, None),  # type: ignore[arg-type]
        "patches must be a list",
    ),
    (
        "controller shared particle",
        lambda: ShapeController(SHEET, [PATCHES[0], PATCHES[0]]),
        "is in patch 0 and in patch 1",
    ),
    (
        "photo camera K",
        lambda: template_from_photo(PHOTO, _K, marker_size_m=0.01, dictionary="DICT_4X4_100"),
        "camera must be a shapeservo.Camera",
    ),  # type: ignore[arg-type]
    (
        "photo marker size str",
        lambda: template_from_photo(PHOTO, CAM, marker_size_m="0.01", dictionary="DICT_4X4_100"),
        "marker_size_m must be a real number",
    ),  # type: ignore[arg-type]
    (
        "spec marker size str",
        lambda: check_spec(SHEET, MarkerSpec("DICT_4X4_100", "0.01", IDS)),
        "marker size .m. must be a real number",
    ),  # type: ignore[arg-type]
    (
        "spec fractional ids",
        lambda: check_spec(SHEET, MarkerSpec("DICT_4X4_100", 0.01, IDS + 0.5)),
        "marker ids must be a 1-D array of integers",
    ),
    (
        "quad_centres (3, 2)",
        lambda: quad_centres(np.zeros((3, 2))),
        r"corners must have shape \(N, 4, 2\)",
    ),
    (
        "quad_centres (2, 8)",
        lambda: quad_centres(np.arange(16.0).reshape(2, 8)),
        r"corners must have shape \(N, 4, 2\)",
    ),
    (
        "quad_centres NaN",
        lambda: quad_centres(np.full((1, 4, 2), np.nan)),
        "corners contains a non-finite value",
    ),
    (
        "klt of a str",
        lambda: KltMatcher("x"),  # type: ignore[arg-type]
        "detector must be an ArucoMatcher",
    ),
    (
        "calibrate names",
        lambda: calibrate([PHOTO, PHOTO], Board("chessboard", 9, 6, 0.03), names=["a"]),
        "names has 1 entries for 2 images",
    ),
    (
        "camera dist 2-D",
        lambda: Camera(_K, [[0.1, 0.0], [0.0, 0.0]]),
        r"dist must be one row of coefficients, got shape \(2, 2\)",
    ),
    (
        "camera K last row",
        lambda: Camera([[600, 0, 320], [0, 600, 240], [1e-9, 0, 1]]),
        r"last row \[0, 0, 1\]",
    ),
    (
        "scenario name with a path",
        lambda: load_scenario("a4-sheet", overrides={"name": "../../../x"}),  # wrote runs/../../../x-seed0
        r"name = '\.\./\.\./\.\./x' must be 1-64 letters, digits, '_', '-' or '\.' \(not first\)",
    ),
    (
        "noise.matches beyond the particles",
        lambda: load_scenario("a4-sheet", overrides={"noise.matches": [1, 10**12]}),  # every frame gave 64
        r"noise\.matches = \[1, 1000000000000\]: at most 64 matches per frame",
    ),
    (
        "camera width 1e8",
        lambda: load_scenario("a4-sheet", overrides={"camera.width": 10**8}),  # 179 GiB for its images
        r"camera\.width = 100000000",
    ),
    (
        "initialize on one pixel",
        lambda: _tracker().initialize(np.tile([[300.0, 200.0]], (N, 1)), IDS),
        r"0 of the 80 visible particles have a finite maximum depth",  # read "fewer than 3 particles"
    ),
    # ---- simulate
    (
        "simulate seed 2**200",
        lambda: simulate("a4-sheet", seed=2**200),
        r"seed = .* must be an integer from 0 to 2\*\*63 - 1",
    ),
    ("simulate iterations 2.7", lambda: simulate("a4-sheet", iterations=2.7), "iterations must be an integer"),
    ("simulate iterations True", lambda: simulate("a4-sheet", iterations=True), "iterations must be an integer"),
    ("simulate iterations 1e30", lambda: simulate("a4-sheet", iterations=10**30), "<= 10000000"),
    (
        "from_pose_error NaN",
        lambda: _core.from_pose_error(_with(np.zeros(6), (4,), np.nan)),
        "6 finite numbers",
    ),
    # ---- wrong types and swapped arguments (each was an AttributeError or TypeError from deep inside)
    ("save_camera swapped", lambda: save_camera("c.yaml", CAM), r"camera must be a Camera, got str 'c.yaml'"),  # type: ignore[arg-type]
    ("Camera.save None", lambda: CAM.save(None), r"camera file must be a path"),  # type: ignore[arg-type]
    ("pinhole str", lambda: Camera.pinhole("600", 640, 480), r"f_px must be a real number, got '600'"),  # type: ignore[arg-type]
    ("pinhole True", lambda: Camera.pinhole(True, 640, 480), r"f_px must be a real number, got True"),
    ("pinhole width str", lambda: Camera.pinhole(600.0, "640", 480), r"width must be an integer"),  # type: ignore[arg-type]
    ("Template.write_npz None", lambda: SHEET.write_npz(None), r"template file must be a path"),  # type: ignore[arg-type]
    ("controller 0-d patches", lambda: ShapeController(SHEET, np.array(1.0)), r"patches must be a list"),  # type: ignore[arg-type]
    ("load_goal None", lambda: load_goal(None, SHEET), r"desired\.shape must be a path"),  # type: ignore[arg-type]
    ("load_goal template str", lambda: load_goal("g.npz", "x"), r"template must be a Template, got str"),  # type: ignore[arg-type]
    (
        "load_scenario of an object",
        lambda: load_scenario(CAM),  # type: ignore[arg-type]
        r"scenario \(a built-in name or a TOML file\) must be a path .*, got Camera",
    ),
    ("sweep sets None", lambda: sweep("a4-sheet", seeds="0", sets=None, out="x"), r"sets must be a list"),  # type: ignore[arg-type]
    ("sweep sets of lists", lambda: sweep("a4-sheet", seeds="0", sets=[[1]], out="x"), r"sets: \[1\] is not"),  # type: ignore[list-item]
    ("sweep out None", lambda: sweep("a4-sheet", seeds="0", out=None), r"out must be a path"),  # type: ignore[arg-type]
    ("figure without a suffix", lambda: figure_path("errors"), r"figure file 'errors': give a name ending in"),
    ("calibrate board str", lambda: calibrate([PHOTO], "chessboard"), r"board must be a Board, got str"),  # type: ignore[arg-type]
    ("calibrate images None", lambda: calibrate(None, BOARD), r"images must be a list"),  # type: ignore[arg-type]
    ("ArucoMatcher spec str", lambda: ArucoMatcher("DICT_4X4_50"), r"spec must be a MarkerSpec, got str"),  # type: ignore[arg-type]
    ("check_spec swapped", lambda: check_spec(SPEC, SHEET), r"template must be a Template, got MarkerSpec"),  # type: ignore[arg-type]
    (
        "make_template out None",
        lambda: make_template(None, rows=2, cols=2, width=0.1, height=0.1),  # type: ignore[arg-type]
        r"out must be a path",
    ),
    ("simulate setup str", lambda: simulate("a4-sheet", setup="a4-sheet"), r"setup must be a ServoSetup, got str"),  # type: ignore[arg-type]
    (
        "track_frames matcher str",
        lambda: track_frames([("f", PHOTO)], SHEET, CAM, "aruco"),  # type: ignore[arg-type]
        r"matcher must have a match\(gray\) method \(an ArucoMatcher or a KltMatcher\), got str",
    ),
    (
        "track_frames frames None",
        lambda: track_frames(None, SHEET, CAM, ArucoMatcher(dictionary="DICT_4X4_100")),  # type: ignore[arg-type]
        r"frames must be \(name, image\) pairs",
    ),
    (
        "track_frames known points behind the camera",  # refused frame by frame: a warning each, then exit 1
        lambda: track_frames(
            [("f", PHOTO)],
            SHEET,
            CAM,
            ArucoMatcher(dictionary="DICT_4X4_100"),
            known_ids=[0],
            known_points=[[0, 0, -1.0]],
        ),
        r"known_points: particle 0 \(z = -1 m\) is at or behind the camera",
    ),
    (
        "eval_tracking_matches bytes",
        lambda: evaluation.eval_tracking_matches(counts=b"\x03"),  # type: ignore[arg-type]
        r"counts must be a list of numbers of matches, got bytes",
    ),
    ("board dictionary dict", lambda: Board("chessboard", 9, 7, 0.025, 0.0, {"a": 1}), r"board dictionary must be"),  # type: ignore[arg-type]
    ("charuco unknown dictionary", lambda: Board("charuco", 5, 7, 0.04, 0.03, "DICT_9X9_1"), r"DICT_9X9_1"),
    ("Renderer swapped", lambda: Renderer(SPEC, SHEET, CAM), r"template must be a Template, got MarkerSpec"),  # type: ignore[arg-type]
    ("Renderer background 300", lambda: Renderer(SHEET, SPEC, CAM, background=300), r"background = 300 is out of"),
    ("Arm.from_urdf None", lambda: Arm.from_urdf(None, "ee", name="left"), r"arm .left.: URDF file must be a path"),  # type: ignore[arg-type]
]


@pytest.mark.parametrize(("call", "match"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_raises_shapeservo_error(call: Callable[[], object], match: str) -> None:
    with pytest.raises(ShapeServoError, match=match) as info:
        call()
    assert isinstance(info.value, ValueError)


def test_case_names_are_unique() -> None:
    names = [c[0] for c in CASES]
    assert len(names) == len(set(names))


def test_one_exception_hierarchy() -> None:
    from shapeservo import errors

    assert issubclass(errors.InputError, ShapeServoError)
    assert issubclass(errors.InputError, ValueError)
    assert not issubclass(errors.InputError, RuntimeError)
    for run_time in (
        TrackingDivergedError,
        errors.IkError,
        errors.TrackingLostError,
        errors.TrackerBusyError,
        errors.WorldError,
        errors.InternalError,
        errors.OutputError,
        errors.OutOfMemoryError,
    ):
        assert issubclass(run_time, errors.RunError)
        assert issubclass(run_time, ShapeServoError)
        assert issubclass(run_time, RuntimeError)
        assert not issubclass(run_time, ValueError)
    assert not issubclass(ShapeServoError, (ValueError, RuntimeError))
    assert issubclass(errors.OutOfMemoryError, MemoryError)


# ----------------------------------------------------------- datasets


def _write_dataset(path, **override: Any) -> None:
    frames, n = 3, 12
    data: dict[str, Any] = {
        "P_gt": np.ones((frames, 3, n)),
        "q_px": np.ones((frames, 2, n)),
        "vis": np.ones((frames, n), dtype=bool),
        "K": _K,
        "units": np.array("mm"),
        "template_frame": np.array(0),
    }
    data.update(override)
    data = {k: v for k, v in data.items() if v is not None}
    np.savez(path, **data)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"vis": None}, "lacks key 'vis"),
        ({"K": None}, "lacks key 'K"),
        ({"q_px": np.ones((3, 2, 11))}, r"disagree"),
        ({"vis": np.ones((3, 11), dtype=bool)}, r"disagree"),
        ({"P_gt": np.ones((3, 2, 12))}, r"disagree"),
        ({"units": np.array("inch")}, "unknown units.*inch"),
        (  # ValueError from the figure, and a report without it
            {"P_gt": np.ones((1, 3, 12)), "q_px": np.ones((1, 2, 12)), "vis": np.ones((1, 12), dtype=bool)},
            "has 1 frame: nothing to evaluate besides the template frame",
        ),
        ({"P_gt": -np.ones((3, 3, 12))}, r"P_gt of point 0 in frame 0 is at or behind the camera \(z = -1\)"),
    ],
    ids=["no vis", "no K", "q_px", "vis", "P_gt", "units", "one frame", "behind the camera"],
)
def test_bad_dataset(tmp_path, override: dict[str, Any], match: str) -> None:
    path = tmp_path / "bad.npz"
    _write_dataset(path, **override)
    with pytest.raises(ShapeServoError, match=match):
        evaluation.load_sft_dataset(path)


def test_missing_and_garbage_dataset(tmp_path) -> None:
    with pytest.raises(ShapeServoError, match="cannot read dataset"):
        evaluation.eval_sft(tmp_path / "nope.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"definitely not a zip file")
    with pytest.raises(ShapeServoError, match="cannot read dataset"):
        evaluation.load_sft_dataset(garbage)


# ----------------------------------------------------------- no panic on weird-but-legal input


def _finite_or_bad_input(call: Callable[[], object]) -> object:
    """Runs call: a ShapeServoError is fine, any other exception (a pyo3 PanicException
    included, which is a BaseException) fails, and every number it returns must be finite."""
    try:
        out = call()
    except ShapeServoError:
        return None
    except BaseException as exc:  # PanicException derives from BaseException
        pytest.fail(f"raised {type(exc).__module__}.{type(exc).__name__}: {exc}")
    if dataclasses.is_dataclass(out):
        values = [getattr(out, f.name) for f in dataclasses.fields(out)]
    elif isinstance(out, tuple):
        values = list(out)
    else:
        values = [out]
    for v in values:
        if isinstance(v, np.ndarray | float) and not isinstance(v, bool):
            assert np.all(np.isfinite(v)), f"returned non-finite numbers: {v}"
    return out


def test_the_no_panic_check_detects_non_finite_output_and_other_errors() -> None:
    with pytest.raises(AssertionError, match="non-finite"):
        _finite_or_bad_input(lambda: np.array([1.0, np.nan]))
    with pytest.raises(pytest.fail.Exception, match="RuntimeError"):
        _finite_or_bad_input(lambda: (_ for _ in ()).throw(RuntimeError("boom")))
    assert _finite_or_bad_input(lambda: _core.pose_error(np.zeros((4, 4)))) is None


WEIRD: list[tuple[str, Callable[[], object]]] = [
    ("all pixels identical, scratch", lambda: _tracker().initialize_result(np.tile(PX[:1], (N, 1)), IDS)),
    ("all pixels identical, track", lambda: _tracker().track(np.tile(PX[:1], (N, 1)), IDS)),
    (
        "all pixels identical + known",
        lambda: _tracker().initialize_result(
            np.tile(PX[:1], (N, 1)), IDS, known_ids=[0, 9, 79], known_points=TRUTH[[0, 9, 79]]
        ),
    ),
    (
        "pixels on one line",
        lambda: _tracker().initialize_result(np.column_stack([np.linspace(0, 640, N), np.full(N, 240.0)]), IDS),
    ),
    ("pixels far outside", lambda: _tracker().initialize_result(PX * 1e9, IDS)),
    (
        "pixels 1e300",
        lambda: _tracker().initialize_result(np.full((N, 2), 1e300) * (1 + np.arange(2 * N).reshape(N, 2)), IDS),
    ),
    ("pixels negative far", lambda: _tracker().track(-PX * 1e6, IDS)),
    (
        "known points behind camera",
        lambda: _tracker().initialize_result(PX, IDS, known_ids=[0, 1, 2], known_points=-TRUTH[:3]),
    ),
    (
        "known points only",
        lambda: _tracker().initialize_result(np.empty((0, 2)), [], known_ids=IDS, known_points=TRUTH),
    ),
    (
        "known points inconsistent",
        lambda: _tracker().track(PX, IDS, known_ids=[0, 79], known_points=[[0, 0, 0.5], [0, 0, 0.5 + 1e-9]]),
    ),
    (
        "known = visible",
        lambda: _tracker().track(PX[:8], list(range(8)), known_ids=list(range(8)), known_points=TRUTH[:8]),
    ),
    ("one iteration", lambda: _tracker(max_iters=1, init_max_iters=1).initialize_result(PX, IDS)),
    ("no damping", lambda: _tracker(damping=0.0).track(PX, IDS)),
    ("eps 0", lambda: _tracker(eps=0.0, max_iters=50).track(PX, IDS)),
    (
        "isolated particle",
        lambda: ShapeTracker(Template(np.vstack([SHEET.rest, [[3.0, 3.0, 3.0]]]), TRI), CAM).initialize_result(PX, IDS),
    ),
    (
        "tiny template",
        lambda: ShapeTracker(Template([[0, 0, 0], [1e-6, 0, 0], [0, 1e-6, 0]]), CAM).initialize_result(
            PX[:3], [0, 1, 2]
        ),
    ),
    ("huge distances", lambda: ShapeTracker(Template(SHEET.rest * 1e6, TRI), CAM).initialize_result(PX, IDS)),
    ("desired one point", lambda: _controller().step(TRUTH, np.zeros((N, 3)), POSES)),
    ("tracked = desired = 0", lambda: _controller().step(np.zeros((N, 3)), np.zeros((N, 3)), POSES)),
    ("desired far away", lambda: _controller().step(TRUTH, TRUTH + 1e6, POSES)),
    ("cfe far away", lambda: _controller().step(TRUTH, TRUTH, _pose_stack(_with(np.eye(4), (0, 3), 1e9)))),
    ("same patch twice", lambda: ShapeController(SHEET, [PATCHES[0], PATCHES[0]]).step(TRUTH, -TRUTH, POSES)),
    ("fsi no projection", lambda: _controller(solver_iters=0).step(TRUTH, -TRUTH, POSES)),
    (
        "zero step limits",
        lambda: _controller(max_step_m=0.0, max_step_rad=0.0, eps_c=0.0).step(TRUTH, TRUTH, POSES),
    ),
    ("rigid_fit coincident target", lambda: _core.rigid_fit(TRUTH[:5], np.zeros((5, 3)))),
    (
        "pose_error near-pi",
        lambda: _core.pose_error(_core.from_pose_error(np.array([0, 0, 0, np.pi, 0, 0.0]))),
    ),
]


@pytest.mark.parametrize("call", [w[1] for w in WEIRD], ids=[w[0] for w in WEIRD])
def test_weird_but_legal_input_never_panics(call: Callable[[], object]) -> None:
    _finite_or_bad_input(call)


def test_overflowing_warm_start_raises_diverged_and_keeps_the_previous_shape() -> None:
    tracker = _tracker()
    tracker.reset(TRUTH)
    with pytest.raises(TrackingDivergedError, match="not finite"):
        tracker.track(PX, IDS, known_ids=[0], known_points=[[1e300, 1e300, 1e300]])
    np.testing.assert_array_equal(tracker.shape, TRUTH)
    # the tracker still works afterwards
    assert np.all(np.isfinite(tracker.track(PX, IDS).shape))


@pytest.mark.parametrize("scale", [np.nan, np.inf, 1e300], ids=["nan", "inf", "1e300"])
def test_rigid_fit_of_non_finite_or_overflowing_points(scale: float) -> None:
    _finite_or_bad_input(lambda: _core.rigid_fit(TRUTH[:4] * scale, TRUTH[:4]))


def test_from_pose_error_of_a_huge_angle() -> None:
    _finite_or_bad_input(lambda: _core.from_pose_error(np.array([0, 0, 0, 1e300, 0, 0.0])))


def test_a_cameras_matrices_are_read_only() -> None:
    # `camera.K[0, 0] = -5` left K_inv stale, and project() went on with the old focal length
    camera = syn.default_camera()
    with pytest.raises(ValueError, match="read-only"):
        camera.K[0, 0] = -5.0
    with pytest.raises(ValueError, match="read-only"):
        camera.K_inv[0, 0] = 1.0


def test_dotted_overrides_are_the_tables_they_name() -> None:
    # {"noise.sigma_px": 0} was refused as "unknown key noise.sigma_px", a valid key in --set's form
    dotted = load_scenario("a4-sheet", overrides={"noise.sigma_px": 0, "control.lam": 0.2})
    nested = load_scenario("a4-sheet", overrides={"noise": {"sigma_px": 0}, "control": {"lam": 0.2}})
    assert dotted.overrides == nested.overrides == (("noise.sigma_px", 0), ("control.lam", 0.2))
    assert (dotted.sigma_px, dotted.control.lam) == (nested.sigma_px, nested.control.lam) == (0, 0.2)


def test_a_template_pickles_and_a_tracker_or_controller_says_it_cannot() -> None:
    import copy
    import pickle

    back = pickle.loads(pickle.dumps(SHEET))
    assert np.array_equal(back.rest, SHEET.rest) and np.array_equal(back.triangles, SHEET.triangles)
    assert back.bending == SHEET.bending and np.array_equal(back.edges_b, SHEET.edges_b)
    assert np.array_equal(copy.deepcopy(SHEET).rest, SHEET.rest)
    tracker = _tracker()
    for obj in (tracker, _controller()):
        for how in (pickle.dumps, copy.copy, copy.deepcopy):  # copy.copy shared the core with the original
            with pytest.raises(TypeError, match="cannot be pickled or copied; pickle what it was built from"):
                how(obj)


def test_lines_of_sight_outside_the_image_map_back_to_their_pixels_or_are_refused() -> None:
    # OpenCV's 5 undistortion steps stopped anywhere outside the image: pixel 5000 came back as 322
    K = [[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]]
    mild = Camera(K, [0.1, -0.05, 0.0, 0.0, 0.01], (640, 480))
    far = np.array([[5000.0, 240.0], [2000.0, -900.0], [-30.0, -20.0], [600.0, 400.0]])
    assert np.abs(mild.project(mild.rays(far)) - far).max() < 0.01
    fold = [-0.9, 0.0, 0.0, 0.0, 0.0]  # r -> r (1 - 0.9 r^2) turns back at r = 0.61, inside a 640 x 480 image
    with pytest.raises(ShapeServoError, match=r"does not describe a 640 x 480 image: no line of sight reaches"):
        Camera(K, fold, (640, 480))
    with pytest.raises(
        ShapeServoError, match=r"corners of the 640 x 480 image .* times as wide as without it, beyond \[1/4, 4\]"
    ):
        Camera(K, [1e9, 0.0, 0.0, 0.0, 0.0], (640, 480))  # shapes thousands of km away, tracked as "ok"
    folding = Camera(K, fold)  # no image size: every pixel is checked
    assert np.abs(folding.project(folding.rays([[500.0, 300.0]])) - [500.0, 300.0]).max() < 0.01
    with pytest.raises(ShapeServoError, match=r"pixel 0 \[800\.0, 240\.0\] cannot be undistorted: the distortion"):
        folding.rays([[800.0, 240.0]])


def test_an_overflowing_camera_matrix_is_refused_without_a_numpy_warning() -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "RuntimeWarning: overflow encountered in det" came first
        with pytest.raises(ShapeServoError, match="K is out of range: focal lengths must lie in"):
            Camera([[1e300, 0.0, 320.0], [0.0, 1e300, 240.0], [0.0, 0.0, 1.0]])
