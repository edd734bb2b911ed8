"""The file and command-line defects of issue 9, one test each: loaders wrap what their library raises,
outputs are checked before the work and written atomically, and nothing is overwritten unasked."""

from __future__ import annotations

import errno
import json
import os
import re
import signal
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from shapeservo import Camera, InputError, ShapeTracker, Template
from shapeservo import synthetic as syn
from shapeservo.calibration import Board, calibrate
from shapeservo.cli import main
from shapeservo.evaluation import load_sft_dataset
from shapeservo.printable import MarkerSpec, save_marker_template

SHEET = syn.a4_sheet()
CAM = syn.default_camera()


@pytest.fixture
def no_hang() -> Iterator[None]:
    """Fails the test (instead of hanging the suite) when it blocks for 10 s."""

    def _fail(*_: object) -> None:
        raise TimeoutError("blocked for 10 s")

    old = signal.signal(signal.SIGALRM, _fail)
    signal.alarm(10)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


# ------------------------------------------------------------------ Template.load


def _lying_header_npz(path: Path) -> None:
    """A template NPZ whose rest array declares 10^12 x 3 float64 but holds 24 bytes."""
    header = {"descr": "<f8", "fortran_order": False, "shape": (10**12, 3)}
    with zipfile.ZipFile(path, "w") as zf:
        with zf.open("rest.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, header)
            f.write(np.zeros(3).tobytes())
        with zf.open("format.npy", "w") as f:
            np.lib.format.write_array(f, np.array("shapeservo-template-1"))


def _template_file(tmp_path: Path, damage: str) -> Path:
    path = tmp_path / "t.npz"
    good = SHEET.save(path).read_bytes()
    if damage == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif damage == "bit-flipped":
        data = bytearray(good)
        data[len(data) // 3] ^= 0x10  # inside the rest array's compressed-free data: the CRC catches it
        path.write_bytes(bytes(data))
    elif damage == "0-byte":
        path.write_bytes(b"")
    elif damage == "10^12 x 3":
        path.unlink()
        _lying_header_npz(path)
    elif damage == "fifo":
        path.unlink()
        os.mkfifo(path)
    return path


@pytest.mark.parametrize(
    ("damage", "match"),
    [
        ("truncated", "cannot read template file"),
        ("bit-flipped", "cannot read template file.*(CRC|Bad)"),
        ("0-byte", "cannot read template file.*not a zip"),
        ("10^12 x 3", r"declares shape \(1000000000000, 3\)"),
        ("fifo", "not a regular file"),
    ],
)
def test_template_load_of_a_damaged_file(tmp_path: Path, damage: str, match: str, no_hang: None) -> None:
    path = _template_file(tmp_path, damage)
    with pytest.raises(InputError, match=match) as info:
        Template.load(path)
    assert str(path) in str(info.value)


# ------------------------------------------------------------------ Camera.load


def _camera_text(tmp_path: Path) -> str:
    return Camera(CAM.K, None, (640, 480)).save(tmp_path / "good.yaml").read_text()  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("name", "make", "match"),
    [
        ("truncated YAML", lambda good: good[: len(good) // 2], "camera file"),
        ("garbage YAML", lambda good: "%YAML:1.0\n---\n: : [\x00\x01", "camera file"),
        (
            "8 matrix values",
            lambda good: good.replace(", 1. ]", " ]", 1),
            "camera file .*: matrix at line 5: a 3 x 3 matrix needs 9 values, got 8",
        ),
    ],
)
def test_camera_load_of_bad_yaml(tmp_path: Path, name: str, make: Callable[[str], str], match: str) -> None:
    path, good = tmp_path / "c.yaml", _camera_text(tmp_path)
    assert make(good) != good
    path.write_text(make(good), encoding="utf-8")
    with pytest.raises(InputError, match=match):
        Camera.load(path)


def test_camera_load_with_a_byte_order_mark(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("\ufeff" + _camera_text(tmp_path), encoding="utf-8")
    np.testing.assert_array_equal(Camera.load(path).K, CAM.K)


def test_camera_load_of_deeply_nested_json(tmp_path: Path) -> None:
    path = tmp_path / "c.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match="nested too deeply"):
        Camera.load(path)


def test_camera_json_that_gives_a_key_twice_is_refused(tmp_path: Path) -> None:
    # json keeps the last value: a calibrated matrix followed by a stale one was taken without a word
    path = tmp_path / "c.json"
    CAM.save(path)
    text = path.read_text()
    path.write_text(text.replace('"image_width": 640,', '"image_width": 640, "image_width": 1280,', 1))
    with pytest.raises(InputError, match=r"cannot read camera file .*c\.json: the key 'image_width' appears twice"):
        Camera.load(path)


@pytest.mark.parametrize("K", [[[1e300, 0, 0], [0, 1e-300, 0], [0, 0, 1]], [[1e-300, 0, 0], [0, 1e-300, 0], [0, 0, 1]]])
def test_camera_with_absurd_focal_lengths(K: list[list[float]]) -> None:
    with pytest.raises(InputError, match=r"K is out of range|K is singular"):
        Camera(K)


# ------------------------------------------------------------------ eval-sft data


def _dataset(path: Path, **override: object) -> Path:
    frames, n = 3, 12
    data: dict[str, object] = {
        "P_gt": np.ones((frames, 3, n)),
        "q_px": np.ones((frames, 2, n)),
        "vis": np.ones((frames, n), dtype=bool),
        "K": CAM.K,
        "units": np.array("mm"),
        "template_frame": np.array(0),
    }
    np.savez(path, **(data | override))  # type: ignore[arg-type]
    return path


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"P_gt": np.ones((3, 36))}, r"P_gt must have shape"),
        ({"template_frame": np.array(99)}, "template_frame = 99 is out of range"),
        ({"template_frame": np.array(-1)}, "template_frame = -1 is out of range"),
        ({"template_frame": np.array(1.7)}, "template_frame must be an integer"),
        ({"template_frame": np.array([0, 1])}, "template_frame must be one value"),
    ],
    ids=["2-D P_gt", "template_frame 99", "template_frame -1", "template_frame 1.7", "template_frame (2,)"],
)
def test_bad_sft_dataset(tmp_path: Path, override: dict[str, object], match: str) -> None:
    with pytest.raises(InputError, match=match):
        load_sft_dataset(_dataset(tmp_path / "d.npz", **override))


# ------------------------------------------------------------------ the command line: bad arguments


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["make-template", "--rows", "3", "--cols", "3", "--width", ".1", "--height", ".1", "--dpi", "0"], "dpi = 0"),
        (
            ["make-template", "--rows", "3", "--cols", "3", "--width", ".1", "--height", ".1", "--dpi", "1e6"],
            "dpi = 1000000.0 is out of range: finite and > 0.0 and <= 4800.0",  # said ">= 0.0" above the top
        ),
        (["make-template", "--rows", "100000", "--cols", "100000", "--width", ".1", "--height", ".1"], "at most 1000"),
        (
            ["make-template", "--rows", "4", "--cols", "5", "--width", ".2", "--height", ".14", "--marker-size", ".05"],
            "marker_size = 0.05 m: markers that large overlap (particles 0.04667 m apart along x or y",
        ),
        (
            ["make-template", "--rows", "10", "--cols", "10", "--width", "1e-6", "--height", "1e-6"],
            "marker_size = 7.22e-08 m is 0.00085 px at 300 dpi, fewer than the marker's 6 cells",
        ),
        (
            ["make-template", "--rows", "2", "--cols", "2", "--width", ".001", "--height", ".001"],
            "markers are found in the sheet's own image at 300 dpi (1.3 px per marker cell)",  # 1 of 4 was written
        ),
        (["demo", "--frames", "0"], "frames = 0 is out of range"),
        (["demo", "--sigma", "-1"], "sigma_px = -1.0 is out of range"),
        (["demo", "--sigma", "nan"], "sigma_px = nan is out of range"),
        (["demo", "--out", "demo.txt"], "must be a .json file"),
        (["demo", "--curvature", "1e9"], "curvature = 1e+09 1/m rolls the 0.297 m benchmark sheet 4.73e+07 times"),
        (["eval-tracking", "--curvature=-22"], "curvature = -22 1/m rolls the 0.297 m benchmark sheet 1.04 times"),
        (["eval-tracking", "--counts", "1,x"], "--counts: 'x' is not an integer"),
        (["eval-tracking", "--counts", "0"], "a count of matches = 0 is out of range"),
    ],
    ids=[
        "dpi 0",
        "dpi 1e6",
        "rows 100000",
        "overlapping markers",
        "sub-pixel markers",
        "undetectable markers",
        "frames 0",
        "sigma -1",
        "sigma nan",
        "demo out txt",
        "demo curvature 1e9",
        "eval-tracking curvature -22",
        "counts 1,x",
        "counts 0",
    ],
)
def test_cli_refuses_bad_arguments_in_one_line(
    tmp_path: Path, argv: list[str], match: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    if argv[0] == "make-template":
        argv = [*argv, "--out", str(tmp_path / "s")]
    code, err = _cli(argv, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith("shapeservo: error:") and match in err, err
    assert list(tmp_path.iterdir()) == []  # nothing written


# ------------------------------------------------------------------ outputs: checked first, atomic, never overwritten


def test_demo_refuses_to_overwrite_unless_asked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo.json"
    out.write_text("keep me")
    code, err = _cli(["demo", "--frames", "3", "--out", str(out)], capsys)
    assert code == 2 and "pass --overwrite" in err and out.read_text() == "keep me"
    assert _cli(["demo", "--frames", "3", "--out", str(out), "--overwrite"], capsys)[0] == 0
    assert len(json.loads(out.read_text())["frames"]) == 3
    assert [p.name for p in tmp_path.iterdir()] == ["demo.json"]  # no temporary left behind


def test_a_full_disk_gets_one_line_and_leaves_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    write_text = Path.write_text

    def full(self: Path, *args: Any, **kwargs: Any) -> int:
        if tmp_path in self.parents:
            raise OSError(errno.ENOSPC, "No space left on device")
        return write_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", full)
    out = tmp_path / "demo.json"
    code, err = _cli(["demo", "--frames", "3", "--out", str(out)], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert f"cannot write {out}: No space left on device" in err, err
    assert list(tmp_path.iterdir()) == []  # no partial file, no temporary


def test_make_template_writes_all_four_files_or_none(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def full(self: Template, path: Path) -> None:
        path.write_bytes(b"PK")  # a partial file, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Template, "write_npz", full)
    argv = ["make-template", "--rows", "3", "--cols", "4", "--width", ".1", "--height", ".1", "--dpi", "50"]
    code, err = _cli([*argv, "--out", str(tmp_path / "s")], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert f"cannot write {tmp_path / 's.npz'}: No space left on device" in err, err
    assert list(tmp_path.iterdir()) == []  # the PNG, PDF and JSON, written first, are not published either


def test_make_template_refuses_to_overwrite_before_rendering(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["make-template", "--rows", "3", "--cols", "4", "--width", ".1", "--height", ".1", "--dpi", "50"]
    argv += ["--out", str(tmp_path / "s")]
    assert _cli(argv, capsys)[0] == 0
    before = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
    assert sorted(before) == ["s.json", "s.npz", "s.pdf", "s.png"]
    code, err = _cli(argv, capsys)
    assert code == 2 and "pass --overwrite" in err
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()} == before
    assert _cli([*argv, "--overwrite"], capsys)[0] == 0
    assert Template.load(tmp_path / "s.npz").n == 12


@pytest.mark.parametrize("out", ["", ".", "./", "..", "sub/.", "sub/"])
def test_make_template_refuses_an_out_that_names_a_folder(
    tmp_path: Path, out: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # '' and '.' raised a bare ValueError (a traceback); '..' wrote hidden '...npz' files, 'sub/.' wrote sub.npz
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    argv = ["make-template", "--rows", "3", "--cols", "3", "--width", ".1", "--height", ".1", "--out", out]
    code, err = _cli(argv, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "names a folder, not a file" in err, err
    assert [p.name for p in tmp_path.iterdir()] == ["sub"] and not any((tmp_path / "sub").iterdir())


def test_make_template_keeps_every_dot_of_the_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["make-template", "--rows", "3", "--cols", "3", "--width", ".1", "--height", ".1", "--dpi", "50"]
    assert _cli([*argv, "--out", str(tmp_path / "v1.2.3")], capsys)[0] == 0  # wrote v1.2.npz, ... (".3" lost)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"v1.2.3.{ext}" for ext in ("json", "npz", "pdf", "png")]


def _huge_png(path: Path) -> Path:
    """A 1 x 1 PNG whose header claims 100,000 x 100,000 pixels (CRC fixed): OpenCV's imread raises on it."""
    import struct
    import zlib

    import cv2

    ok, encoded = cv2.imencode(".png", np.zeros((1, 1), np.uint8))
    assert ok
    data = bytearray(encoded.tobytes())
    data[16:24] = struct.pack(">II", 100_000, 100_000)
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))
    path.write_bytes(bytes(data))
    return path


def test_an_image_beyond_opencvs_pixel_limit_is_refused_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    # cv2.imread raised cv2.error (a traceback) from calibrate, track and calibrate-handeye
    huge = _huge_png(tmp_path / "huge.png")
    code, err = _cli(["calibrate", str(huge), "-q", "--out", str(tmp_path / "cam.yaml")], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert f"cannot read image {huge}: it claims more pixels than OpenCV decodes" in err
    folder, template, camera = _track_inputs(tmp_path, 3)
    _huge_png(folder / "f1.png")
    argv = ["track", str(folder), "--template", str(template), "--camera", str(camera), "-q"]
    code, err = _cli([*argv, "--out", str(tmp_path / "s.npz")], capsys)  # a frame of a folder: flagged
    assert code == 1 and "no frame of the 3 was tracked" in err, err  # the frames are blank
    assert "f1.png: it claims more pixels than OpenCV decodes" in caplog.text


def test_a_truncated_jpeg_is_refused_not_read_with_its_rest_grey(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import cv2

    full = tmp_path / "full.jpg"
    cv2.imwrite(str(full), np.random.default_rng(0).integers(0, 255, (480, 640), dtype=np.uint8))
    cut = tmp_path / "cut.jpg"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])  # was a calibration view, its bottom grey
    code, err = _cli(["calibrate", str(cut), "-q", "--out", str(tmp_path / "cam.yaml")], capsys)
    assert code == 2 and f"cannot read image {cut}: the JPEG is truncated" in err, err


def test_handeye_names_an_unreadable_image_instead_of_dropping_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # an unreadable view was dropped unnamed: "base_from_ee must be 2 finite 4x4 matrices, got (3, 4, 4)"
    folder, _, camera = _track_inputs(tmp_path, 3)
    (folder / "f1.png").write_bytes(b"not a png")
    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps({"base_from_ee": [np.eye(4).tolist()] * 3}))
    argv = ["calibrate-handeye", str(folder), "--poses", str(poses), "--camera", str(camera)]
    code, err = _cli([*argv, "--out", str(tmp_path / "he.json")], capsys)
    assert code == 2 and err.strip().endswith(f"cannot read 1 of the 3 images in {folder}: f1.png"), err
    assert not (tmp_path / "he.json").exists()


def _track_inputs(tmp_path: Path, frames: int) -> tuple[Path, Path, Path]:
    import cv2

    spec = MarkerSpec("DICT_4X4_100", 0.02, np.arange(SHEET.n))
    save_marker_template(tmp_path / "sheet.npz", SHEET, spec)
    Camera(CAM.K, None, (640, 480)).save(tmp_path / "camera.yaml")
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(frames):  # blank frames: no marker is ever seen
        cv2.imwrite(str(folder / f"f{i}.png"), np.full((480, 640), 200, np.uint8))
    return folder, tmp_path / "sheet.npz", tmp_path / "camera.yaml"


def test_track_checks_outputs_and_patches_before_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder, template, camera = _track_inputs(tmp_path, 4)
    base = ["track", str(folder), "--template", str(template), "--camera", str(camera), "-q"]
    code, err = _cli([*base, "--out", str(tmp_path)], capsys)  # a folder
    assert code == 2 and "must be an .npz file" in err
    existing = tmp_path / "shapes.npz"
    existing.write_bytes(b"old")
    code, err = _cli([*base, "--out", str(existing)], capsys)
    assert code == 2 and "pass --overwrite" in err and existing.read_bytes() == b"old"
    patches = tmp_path / "patches.npz"
    np.savez(patches, ids=np.arange(4), points=np.zeros((3, 4, 3)))  # 3 frames of points, 4 frames of video
    code, err = _cli([*base, "--patches", str(patches), "--out", str(tmp_path / "new.npz")], capsys)
    assert code == 2 and "points for 3 frames" in err and "has 4" in err
    assert "tracking" not in capsys.readouterr().out  # refused before the run started


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--record", "OUT"], "--out and --record are the same file"),  # the recording was lost
        (["--overlay", "OUT"], "--out and --overlay are the same file"),
        (["--record", "r.mp4", "--overlay", "r.mp4"], "the recording and the video are the same file"),
        (["--record", "r.txt"], r"recording r\.txt: the name must end in \.rrd"),
    ],
    ids=["out is record", "out is overlay", "record is overlay", "record not rrd"],
)
def test_track_refuses_outputs_that_would_overwrite_each_other(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, extra: list[str], match: str
) -> None:
    monkeypatch.chdir(tmp_path)
    folder, template, camera = _track_inputs(tmp_path, 2)
    out = "s.npz"
    argv = ["track", str(folder), "--template", str(template), "--camera", str(camera), "-q", "--out", out]
    code, err = _cli([*argv, *[out if e == "OUT" else e for e in extra]], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and re.search(match, err), err
    assert not any(p.suffix in (".npz", ".rrd", ".mp4", ".txt") for p in tmp_path.iterdir() if p.name != "sheet.npz")


def test_track_with_a_camera_file_of_another_image_size_fails_at_the_first_frame(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # each frame was flagged with its own warning line (thousands for a video), then "no frame was tracked"
    folder, template, _ = _track_inputs(tmp_path, 5)
    Camera(CAM.K, None, (1280, 960)).save(tmp_path / "big.yaml")
    argv = ["track", str(folder), "--template", str(template), "--camera", str(tmp_path / "big.yaml"), "-q"]
    code, err = _cli([*argv, "--out", str(tmp_path / "s.npz")], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "the source's first frame is 640 x 480, the camera 1280 x 960" in err
    assert not (tmp_path / "s.npz").exists()


def test_track_refuses_a_fifo_as_its_source(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, template, camera = _track_inputs(tmp_path, 0)
    fifo = tmp_path / "frames.fifo"
    os.mkfifo(fifo)  # `track` blocked on it forever, printing nothing
    argv = ["track", str(fifo), "--template", str(template), "--camera", str(camera), "-q"]
    code, err = _cli([*argv, "--out", str(tmp_path / "s.npz")], capsys)
    assert code == 2 and "is not a regular file, a folder, a camera index or a URL" in err, err


def test_track_says_when_a_video_gives_fewer_frames_than_it_declares(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import cv2

    _, template, camera = _track_inputs(tmp_path, 0)
    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (640, 480))
    rng = np.random.default_rng(0)
    for _ in range(20):  # noise: JPEG frames of some size, so that half the file is half the frames
        writer.write(cv2.cvtColor(rng.integers(0, 255, (480, 640), dtype=np.uint8), cv2.COLOR_GRAY2BGR))
    writer.release()
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2])  # the header still declares 20 frames
    argv = ["track", str(video), "--template", str(template), "--camera", str(camera), "-q"]
    _, err = _cli([*argv, "--out", str(tmp_path / "s.npz")], capsys)
    assert re.search(rf"warning: {re.escape(str(video))} declares 20 frames; \d+ could be read", err), err


def test_track_where_nothing_was_tracked_fails_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder, template, camera = _track_inputs(tmp_path, 3)
    out = tmp_path / "shapes.npz"
    argv = ["track", str(folder), "--template", str(template), "--camera", str(camera), "-q", "--out", str(out)]
    code, err = _cli(argv, capsys)
    assert code == 1 and "no frame of the 3 was tracked" in err.strip().splitlines()[-1]
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".shapes")]


# ------------------------------------------------------------------ calibration: k3 fixed unless asked


def test_calibration_fixes_k3_and_tracks_better_with_that_file() -> None:
    from test_calibration import K_TRUE, SIZE, _views

    board = Board("chessboard", 9, 6, 0.03)
    views = _views(board)
    fixed, free = calibrate(views, board), calibrate(views, board, free_k3=True)
    assert fixed.camera.dist is not None and fixed.camera.dist[4] == 0.0
    assert free.camera.dist is not None and abs(free.camera.dist[4]) > 0.1  # measured: k3 = -0.54
    truth_camera = Camera(K_TRUE, None, SIZE)

    def worst_error_mm(camera: Camera) -> float:
        errors = []
        for kappa in (0.0, 5.0, -8.0):  # the sheet in an image corner, where k3 matters most
            truth = syn.cylinder_bend(SHEET.rest, kappa) + np.array([0.1, 0.08, 0.0])
            result = ShapeTracker(SHEET, camera).initialize_result(truth_camera.project(truth), np.arange(SHEET.n))
            errors.append(syn.rmse(result.shape, truth) * 1e3)
        return max(errors)

    fixed_mm, free_mm = worst_error_mm(fixed.camera), worst_error_mm(free.camera)
    assert fixed_mm < 2.0  # measured: 1.40 mm (the true camera: 1.19 mm)
    assert free_mm > 1.5 * fixed_mm  # measured: 4.69 mm
