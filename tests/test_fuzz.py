"""Property-based tests over the public entry points, the loaders and the command line.

The invariant everywhere: a call either returns the right kind of result, with no non-finite number in
it, or raises a :class:`shapeservo.ShapeServoError` subclass; no other exception type ever comes out
(the test fails on it), and the command line answers bad input with exit code 2 and one line on stderr,
never a traceback. Profiles "ci" (default) and "long" are registered in conftest.py:
``HYPOTHESIS_PROFILE=long python -m pytest tests/test_fuzz.py``.

Sizes are drawn small (the interesting part is the value, not the size) and never in the range where a
valid request would allocate gigabytes; the size caps themselves are tested in the Rust core.
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from shapeservo import Camera, Patch, ShapeController, ShapeServoError, ShapeTracker, Template, TrackResult
from shapeservo import synthetic as syn
from shapeservo.calibration import Board, load_camera
from shapeservo.cli import main
from shapeservo.evaluation import load_sft_dataset
from shapeservo.perception import ArucoMatcher, KltMatcher, as_gray
from shapeservo.printable import MarkerSpec, load_marker_spec, make_template

T = TypeVar("T")

SHEET = syn.a4_sheet()
CAM = syn.default_camera()
TRUTH = syn.cylinder_bend(SHEET.rest, 5.0)
N = SHEET.n

# ------------------------------------------------------------------ strategies

FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
# anything a careless caller may pass where a number is expected
WILD = st.one_of(
    st.integers(-5, 50),
    FLOATS,
    st.booleans(),
    st.none(),
    st.text(max_size=3),
    st.sampled_from([2**70, -(2**70), 2**63, 1e300, -1e300, 1e-300, np.int64(3), np.float32(0.5), np.nan]),
)
# the bad values alone, for entry points where a valid large number means a large (slow) valid job
BAD = st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e300, 0, -1, True, None, "x", 2**70, 1e-300])
DTYPES = st.sampled_from(
    [np.float64, np.float32, np.float16, np.int64, np.int32, np.uint8, np.uint16, np.uint64, np.bool_, np.complex128]
)


def arrays(shape: Any, dtype: Any = DTYPES) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(dtype, shape)


def ragged_or_array(shape: Any) -> st.SearchStrategy[object]:
    """Arrays of any dtype of ``shape``, plus lists, strings, None and nested ragged lists."""
    return st.one_of(
        arrays(shape),
        st.lists(st.lists(FLOATS, max_size=4), max_size=6),
        st.text(max_size=4),
        st.none(),
    )


def outcome(call: Callable[[], T]) -> T | None:
    """The result of ``call``, or None when it raised a ShapeServoError; any other exception fails the test."""
    try:
        return call()
    except ShapeServoError:
        return None


def assert_finite(*values: object) -> None:
    for v in values:
        arr = np.asarray(v, dtype=np.float64)
        assert np.isfinite(arr).all(), f"a silent non-finite output: {arr}"


def check_result(r: TrackResult | None, n: int) -> None:
    if r is None:
        return
    assert r.shape.shape == (n, 3)
    q = r.quality
    assert_finite(r.shape, r.residual, q.reprojection_rms_px, q.reprojection_max_px, q.strain_rms, q.strain_max)
    assert isinstance(r.lost, bool) and isinstance(r.converged, bool)


# ------------------------------------------------------------------ Template


@given(points=ragged_or_array(hnp.array_shapes(min_dims=1, max_dims=3, max_side=12)), bending=WILD)
def test_template_from_points(points: object, bending: object) -> None:
    t = outcome(lambda: Template(points, bending=bending))  # type: ignore[arg-type]
    if t is not None:
        assert_finite(t.rest)
        assert 0 < t.bending <= 1 and t.edges_a.max() < t.n


@given(
    points=arrays(st.tuples(st.integers(3, 12), st.just(3)), st.just(np.float64)),
    triangles=ragged_or_array(st.tuples(st.integers(0, 6), st.integers(1, 4))),
)
def test_template_with_triangles(points: np.ndarray, triangles: object) -> None:
    t = outcome(lambda: Template(points, triangles))
    if t is not None:
        assert_finite(t.rest)
        assert t.triangles.min() >= 0 and t.triangles.max() < t.n


@given(rows=WILD, cols=WILD, width=WILD, height=WILD, bending=WILD)
def test_template_grid(rows: object, cols: object, width: object, height: object, bending: object) -> None:
    t = outcome(lambda: Template.grid(rows, cols, width, height, bending=bending))  # type: ignore[arg-type]
    if t is not None:
        assert t.n == rows * cols  # type: ignore[operator]
        assert_finite(t.rest)


def _saved_template() -> bytes:
    with tempfile.TemporaryDirectory() as d:
        return SHEET.save(Path(d) / "t.npz").read_bytes()


TEMPLATE_BYTES = _saved_template()


@st.composite
def damaged(draw: st.DrawFn, good: bytes) -> bytes:
    """``good`` truncated, bit-flipped, with garbage spliced in, or replaced by garbage."""
    kind = draw(st.sampled_from(["truncate", "flip", "splice", "garbage", "empty"]))
    if kind == "truncate":
        return good[: draw(st.integers(0, len(good) - 1))]
    if kind == "flip":
        data = bytearray(good)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(data)
    if kind == "splice":
        i = draw(st.integers(0, len(good)))
        return good[:i] + draw(st.binary(max_size=64)) + good[i:]
    return b"" if kind == "empty" else draw(st.binary(max_size=512))


def _load_bytes(data: bytes, suffix: str, loader: Callable[[Path], T]) -> T | None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"f{suffix}"
        path.write_bytes(data)
        return outcome(lambda: loader(path))


@given(data=damaged(TEMPLATE_BYTES))
def test_template_load_damaged(data: bytes) -> None:
    t = _load_bytes(data, ".npz", Template.load)
    if t is not None:  # a flip in a byte nobody reads (a zip comment, padding) is harmless
        assert_finite(t.rest)


@given(
    fmt=st.one_of(st.just("shapeservo-template-1"), st.text(max_size=4), arrays(st.just((2,)))),
    rest=ragged_or_array(hnp.array_shapes(min_dims=0, max_dims=3, max_side=10)),
    triangles=arrays(hnp.array_shapes(min_dims=0, max_dims=3, max_side=6)),
    bending=st.one_of(arrays(hnp.array_shapes(min_dims=0, max_dims=2, max_side=3)), WILD),
)
def test_template_load_contents(fmt: object, rest: object, triangles: object, bending: object) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "t.npz"
        try:
            np.savez(path, format=fmt, rest=rest, triangles=triangles, bending=bending)
        except (ValueError, TypeError):  # numpy cannot even store it (ragged lists, None)
            return
        t = outcome(lambda: Template.load(path))
        if t is not None:
            assert_finite(t.rest)


# ------------------------------------------------------------------ Camera


@given(
    K=ragged_or_array(st.sampled_from([(3, 3), (2, 2), (3,), (3, 3, 1)])),
    dist=st.one_of(st.none(), arrays(st.integers(0, 15).map(lambda n: (n,)))),
    size=st.one_of(st.none(), st.tuples(WILD, WILD), WILD),
)
def test_camera_init(K: object, dist: object, size: object) -> None:
    cam = outcome(lambda: Camera(K, dist, size))  # type: ignore[arg-type]
    if cam is not None:
        assert_finite(cam.K, cam.K_inv)
        rays = outcome(lambda: cam.rays([[0.0, 0.0], [320.0, 240.0]]))
        if rays is not None:
            assert_finite(rays)


@given(
    pixels=ragged_or_array(st.tuples(st.integers(0, 5), st.integers(1, 3))),
    points=ragged_or_array(st.tuples(st.integers(0, 5), st.integers(2, 4))),
    distorted=st.booleans(),
)
def test_camera_methods(pixels: object, points: object, distorted: bool) -> None:
    cam = Camera(CAM.K, [0.1, -0.05, 0.001, 0.001, 0.01] if distorted else None, (640, 480))
    for call in (lambda: cam.rays(pixels), lambda: cam.normalized(pixels), lambda: cam.project(points)):
        out = outcome(call)
        if out is not None:
            assert_finite(out)


def _camera_yaml() -> str:
    with tempfile.TemporaryDirectory() as d:
        Camera(CAM.K, [0.1, -0.05, 0.0, 0.0, 0.0], (640, 480)).save(Path(d) / "c.yaml")
        return (Path(d) / "c.yaml").read_text()


CAMERA_YAML = _camera_yaml().encode()


@given(data=st.one_of(damaged(CAMERA_YAML), damaged(CAMERA_YAML).map(lambda b: b"\xef\xbb\xbf" + b)))
def test_camera_load_damaged_yaml(data: bytes) -> None:
    cam = _load_bytes(data, ".yaml", load_camera)
    if cam is not None:
        assert_finite(cam.K)


JSON_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), FLOATS, st.integers(-(2**70), 2**70), st.text(max_size=4)),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=3), inner, max_size=4)),
    max_leaves=20,
)
CAMERA_KEYS = ("camera_matrix", "distortion_coefficients", "image_width", "image_height")


@given(
    data=st.one_of(
        JSON_VALUES,
        st.fixed_dictionaries({k: st.one_of(JSON_VALUES, st.just(CAM.K.tolist())) for k in CAMERA_KEYS}),
    ),
    depth=st.sampled_from([0, 0, 0, 100_000]),
)
def test_camera_load_json(data: object, depth: int) -> None:
    text = json.dumps(data) if depth == 0 else "[" * depth + "]" * depth
    cam = _load_bytes(text.encode(), ".json", load_camera)
    if cam is not None:
        assert_finite(cam.K)


# ------------------------------------------------------------------ ShapeTracker

TRACKER_KWARGS = st.fixed_dictionaries(
    {},
    optional={
        "max_iters": st.one_of(st.integers(-2, 3000), WILD),
        "solver_iters": st.one_of(st.integers(-2, 4), WILD),
        "eps": WILD,
        "damping": WILD,
        "init_max_iters": st.one_of(st.integers(-2, 3000), WILD),
        "init_eps": WILD,
        "init_bending": WILD,
    },
)


def _small_budgets(kw: dict[str, Any]) -> bool:
    """Keeps the runs fast: no budget beyond 3,000 iterations (a valid huge budget is not a bug)."""
    return all(not isinstance(kw.get(k), int) or kw[k] <= 3000 for k in ("max_iters", "init_max_iters", "solver_iters"))


@given(kw=TRACKER_KWARGS.filter(_small_budgets))
def test_tracker_init(kw: dict[str, Any]) -> None:
    tracker = outcome(lambda: ShapeTracker(SHEET, CAM, **kw))
    if tracker is not None:
        assert_finite(tracker.shape)


ID_ARRAYS = st.one_of(
    hnp.arrays(
        st.sampled_from([np.int64, np.int32, np.uint64, np.float64, np.bool_]), st.integers(0, 12).map(lambda k: (k,))
    ),
    st.lists(st.integers(-3, N + 3), max_size=12, unique=True).map(np.array),
)


@given(
    pixels=st.one_of(
        arrays(st.integers(0, 12).map(lambda k: (k, 2)), st.just(np.float64)),
        ragged_or_array(st.tuples(st.integers(0, 12), st.integers(1, 3))),
    ),
    ids=ID_ARRAYS,
    known=st.one_of(st.none(), st.tuples(ID_ARRAYS, ragged_or_array(st.tuples(st.integers(0, 12), st.just(3))))),
    from_scratch=st.booleans(),
)
def test_tracker_track(pixels: object, ids: object, known: tuple[object, object] | None, from_scratch: bool) -> None:
    tracker = ShapeTracker(SHEET, CAM, max_iters=300, init_max_iters=300)
    tracker.reset(TRUTH)
    kid, kpt = known if known is not None else (None, None)
    call = tracker.initialize_result if from_scratch else tracker.track
    check_result(outcome(lambda: call(pixels, ids, known_ids=kid, known_points=kpt)), N)
    assert_finite(tracker.shape)  # a failed call keeps a finite stored shape


@given(
    count=st.integers(0, N),
    noise_px=st.sampled_from([0.0, 1.0, 50.0, 1e4, 1e12]),
    seed=st.integers(0, 2**32 - 1),
)
def test_tracker_track_plausible_matches(count: int, noise_px: float, seed: int) -> None:
    """Real ids and real-valued pixels, from good to absurd: a finite result with a measured quality."""
    rng = np.random.default_rng(seed)
    tracker = ShapeTracker(SHEET, CAM, max_iters=300)
    tracker.reset(TRUTH)
    ids = np.sort(rng.choice(N, size=count, replace=False))
    pixels = CAM.project(TRUTH[ids]) + rng.normal(0.0, noise_px, (count, 2))
    check_result(outcome(lambda: tracker.track(pixels, ids)), N)


# ------------------------------------------------------------------ ShapeController and Patch

PATCH_IDS = syn.grid_patch(8, 10, side="left")


@given(
    pose=ragged_or_array(st.sampled_from([(4, 4), (1, 4, 4), (2, 4, 4), (3, 3)])),
    ids=ID_ARRAYS,
)
def test_patch_from_shape(pose: object, ids: object) -> None:
    patch = outcome(lambda: Patch.from_shape(ids, TRUTH, pose))
    if patch is not None:
        assert_finite(patch.points_ee)


@given(
    kw=st.fixed_dictionaries(
        {},
        optional={
            "lam": WILD,
            "solver_iters": st.one_of(st.integers(-2, 5), WILD).filter(lambda v: not isinstance(v, int) or v <= 50),
            "eps_c": WILD,
            "max_step_m": WILD,
            "max_step_rad": WILD,
        },
    ),
    patch_ids=st.one_of(st.just(PATCH_IDS), ID_ARRAYS),
    tracked=st.one_of(st.just(TRUTH), arrays(st.just((N, 3)), st.just(np.float64))),
    pose=st.one_of(st.just(np.eye(4)), arrays(st.just((4, 4)), st.just(np.float64))),
)
def test_controller(kw: dict[str, Any], patch_ids: object, tracked: np.ndarray, pose: np.ndarray) -> None:
    controller = outcome(lambda: ShapeController(SHEET, [(patch_ids, TRUTH[:4])], **kw))
    if controller is None:
        return
    step = outcome(lambda: controller.step(tracked, TRUTH, pose))
    if step is not None:
        assert_finite(step.predicted, step.camera_from_target, step.camera_from_next, step.error)


@given(side=st.one_of(st.sampled_from(["left", "right", "middle", "Left"]), WILD), size=WILD, rows=WILD)
def test_grid_patch(side: object, size: object, rows: object) -> None:
    ids = outcome(lambda: syn.grid_patch(rows, 10, side=side, size=size))  # type: ignore[arg-type]
    if ids is not None:
        assert len(np.unique(ids)) == len(ids) and ids.min() >= 0 and ids.max() < rows * 10  # type: ignore[operator]


# ------------------------------------------------------------------ perception

IMAGES = st.one_of(
    arrays(
        st.sampled_from([(16, 16), (20, 24, 1), (16, 16, 3), (16, 18, 4), (16, 16, 2), (8, 8, 5), (12,), (4, 4), ()]),
    ),
    st.just(np.zeros((40, 40), np.float64) + 0.5),
    st.none(),
)
MATCHER = ArucoMatcher(dictionary="DICT_4X4_50", n_particles=N)


@given(image=IMAGES)
def test_as_gray(image: object) -> None:
    gray = outcome(lambda: as_gray(image))
    if gray is not None:
        assert gray.dtype == np.uint8 and gray.ndim == 2


@given(image=IMAGES, second=IMAGES)
def test_matchers(image: object, second: object) -> None:
    for matcher in (MATCHER, KltMatcher(MATCHER)):
        for img in (image, second):
            result = outcome(lambda m=matcher, img=img: m.match(img))  # type: ignore[misc]
            if result is not None:
                assert_finite(result.pixels)


@given(
    kw=st.fixed_dictionaries(
        {}, optional={k: WILD for k in ("win_size", "max_level", "fb_threshold", "reseed_fraction", "redetect_every")}
    )
)
def test_klt_matcher_init(kw: dict[str, Any]) -> None:
    outcome(lambda: KltMatcher(MATCHER, **kw))


@given(kind=st.one_of(st.sampled_from(["chessboard", "charuco"]), WILD), cols=WILD, rows=WILD, square=WILD, marker=WILD)
def test_board(kind: object, cols: object, rows: object, square: object, marker: object) -> None:
    outcome(lambda: Board(kind, cols, rows, square, marker))  # type: ignore[arg-type]


# ------------------------------------------------------------------ dataset and marker-file loaders


@given(
    arrays_=st.fixed_dictionaries(
        {},
        optional={
            "P_gt": arrays(hnp.array_shapes(min_dims=1, max_dims=3, max_side=5)),
            "q_px": arrays(hnp.array_shapes(min_dims=1, max_dims=3, max_side=5)),
            "vis": arrays(hnp.array_shapes(min_dims=1, max_dims=2, max_side=5)),
            "K": arrays(st.just((3, 3))),
            "units": st.sampled_from(["mm", "m", "inch", ""]).map(np.array),
            "template_frame": st.one_of(
                arrays(hnp.array_shapes(min_dims=0, max_dims=1, max_side=2)), WILD.filter(lambda v: v is not None)
            ),
        },
    )
)
def test_sft_dataset_loader(arrays_: dict[str, object]) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "data.npz"
        try:
            np.savez(path, **arrays_)  # type: ignore[arg-type]
        except (ValueError, TypeError):
            return
        data = outcome(lambda: load_sft_dataset(path))
        if data is not None:
            assert 0 <= data["template_frame"] < len(data["P_gt"])
            assert_finite(data["P_gt"], data["q_px"])


@given(
    data=st.one_of(
        JSON_VALUES,
        st.fixed_dictionaries(
            {"format": st.just("shapeservo-markers-1")},
            optional={
                "dictionary": st.one_of(st.just("DICT_4X4_100"), JSON_VALUES),
                "marker_size_m": JSON_VALUES,
                "marker_ids": JSON_VALUES,
                "n_particles": JSON_VALUES,
            },
        ),
    )
)
def test_marker_file_loader(data: object) -> None:
    spec = _load_bytes(json.dumps(data).encode(), ".json", lambda p: load_marker_spec(p, SHEET))
    if spec is not None:
        assert isinstance(spec, MarkerSpec) and len(spec.marker_ids) == N


@given(
    rows=st.one_of(st.integers(-1, 6), BAD),
    cols=st.one_of(st.integers(-1, 6), BAD),
    width=st.one_of(st.floats(-0.2, 0.2), BAD),
    dpi=st.one_of(st.floats(-10, 40), BAD),
    marker=st.one_of(st.none(), st.floats(-0.01, 0.05), BAD),
)
def test_make_template(rows: object, cols: object, width: object, dpi: object, marker: object) -> None:
    with tempfile.TemporaryDirectory() as d:
        out = outcome(lambda: make_template(Path(d) / "s", rows, cols, width, 0.1, marker_size=marker, dpi=dpi))  # type: ignore[arg-type]
        if out is not None:
            assert all(p.stat().st_size > 0 for p in out.values())


# ------------------------------------------------------------------ the command line


def run_main(argv: list[str]) -> tuple[int, str]:
    """main(argv) in-process: (exit code, stderr); argparse's own errors exit through SystemExit."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, err.getvalue()


def assert_refused(argv: list[str]) -> None:
    code, err = run_main(argv)
    assert code == 2, f"{argv}: exit {code}, stderr {err!r}"
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert lines and lines[-1].startswith("shapeservo"), err
    # one line, argparse's usage errors too (they printed the usage block first)
    assert len([x for x in lines if not x.startswith("shapeservo: warning")]) == 1, err


BAD_NUMBER = st.sampled_from(["0", "-1", "nan", "inf", "-inf", "1e309", "x", "", "2.5", "1e12"])


@st.composite
def argv_with_one_bad(draw: st.DrawFn, good: dict[str, str], bad: dict[str, st.SearchStrategy[str]]) -> list[str]:
    """Options of ``good``, with one (at least) of ``bad``'s replaced by a bad value."""
    opts = dict(good)
    keys = draw(st.lists(st.sampled_from(sorted(bad)), min_size=1, max_size=3, unique=True))
    for k in keys:
        opts[k] = draw(bad[k])
    return [x for k, v in opts.items() for x in (k, v)]


@given(
    argv=argv_with_one_bad(
        {"--rows": "3", "--cols": "4", "--width": "0.1", "--height": "0.1", "--dpi": "30"},
        {
            "--rows": st.sampled_from(["1", "0", "-3", "100000", "2.5", "x"]),
            "--dpi": BAD_NUMBER.filter(lambda v: v not in ("2.5",)),
            "--width": st.sampled_from(["0", "-1", "nan", "inf", "1e300", "x"]),
            "--beta": st.sampled_from(["0", "-0.5", "1.5", "nan", "x"]),
            "--dict": st.sampled_from(["DICT_9X9_1", "", "DICT_4X4"]),
            "--marker-size": st.sampled_from(["0", "-0.01", "nan", "inf"]),
        },
    )
)
def test_cli_make_template(argv: list[str], tmp_path_factory: pytest.TempPathFactory) -> None:
    assert_refused(["make-template", *argv, "--out", str(tmp_path_factory.mktemp("mt") / "s")])


@given(
    argv=argv_with_one_bad(
        {"--frames": "3", "--visible": "3"},
        {
            "--frames": BAD_NUMBER.filter(lambda v: v not in ("1e12",)),
            "--visible": st.sampled_from(["-1", "81", "x", "1.5"]),
            "--sigma": st.sampled_from(["-1", "nan", "inf", "x"]),
            "--curvature": st.sampled_from(["nan", "inf", "-inf", "x"]),
            "--seed": st.sampled_from(["-1", "x", "1.5"]),
            "--out": st.sampled_from(["out.txt", "/proc/none/x.json", "."]),
        },
    )
)
def test_cli_demo(argv: list[str]) -> None:
    assert_refused(["demo", *argv])


@given(
    argv=argv_with_one_bad(
        {"--frames": "3", "--counts": "1", "--draws": "1"},
        {
            "--counts": st.sampled_from(["1,x", "", ",", "0", "-3", "1.5", "1,,x", "a"]),
            "--frames": st.sampled_from(["1", "0", "-5", "x"]),
            "--draws": st.sampled_from(["0", "-1", "x"]),
            "--curvature": st.sampled_from(["nan", "inf"]),
            "--seed": st.sampled_from(["-1", "x"]),
        },
    )
)
def test_cli_eval_tracking(argv: list[str]) -> None:
    assert_refused(["eval-tracking", "-q", *argv])


@given(data=st.one_of(damaged(TEMPLATE_BYTES), st.binary(max_size=64)), beta=st.sampled_from(["0.4", "0", "nan", "x"]))
def test_cli_eval_sft(data: bytes, beta: str, tmp_path_factory: pytest.TempPathFactory) -> None:
    path = tmp_path_factory.mktemp("sft") / "d.npz"
    path.write_bytes(data)
    assert_refused(["eval-sft", str(path), "--beta", beta])


@given(
    image=st.one_of(st.binary(max_size=64), st.just(b"")),
    argv=argv_with_one_bad(
        {"--cols": "9", "--rows": "6", "--square": "0.03"},
        {
            "--cols": st.sampled_from(["2", "0", "-1", "x"]),
            "--square": st.sampled_from(["0", "-1", "nan", "x"]),
            "--board": st.sampled_from(["circles", ""]),
            "--out": st.sampled_from(["cam.txt", "."]),
        },
    ),
)
def test_cli_calibrate(image: bytes, argv: list[str], tmp_path_factory: pytest.TempPathFactory) -> None:
    d = tmp_path_factory.mktemp("cal")
    (d / "v.png").write_bytes(image)
    if "--out" not in argv:
        argv = [*argv, "--out", str(d / "cam.yaml")]
    assert_refused(["calibrate", str(d / "v.png"), "-q", *argv])


@given(
    template=st.one_of(damaged(TEMPLATE_BYTES), st.just(TEMPLATE_BYTES)),
    camera=st.one_of(damaged(CAMERA_YAML), st.just(CAMERA_YAML)),
    out=st.sampled_from(["shapes.npz", "shapes.txt", "."]),
    source=st.sampled_from(["missing.mp4", "frames"]),
)
def test_cli_track(
    template: bytes, camera: bytes, out: str, source: str, tmp_path_factory: pytest.TempPathFactory
) -> None:
    d = tmp_path_factory.mktemp("track")
    (d / "t.npz").write_bytes(template)  # no marker side file t.json: always refused
    (d / "c.yaml").write_bytes(camera)
    (d / "frames").mkdir()
    target = str(d / out) if out != "." else str(d)
    assert_refused(
        ["track", str(d / source), "--template", str(d / "t.npz"), "--camera", str(d / "c.yaml"), "--out", target]
    )
