"""Camera files (OpenCV YAML / JSON) and calibration on rendered board views."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest
from shapeservo import Camera
from shapeservo.calibration import Board, calibrate, render_board_view
from shapeservo.cli import main
from shapeservo.errors import InputError, ShapeServoError

K_TRUE = np.array([[620.0, 0.0, 318.0], [0.0, 615.0, 243.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)


@pytest.mark.parametrize("ext", ["yaml", "yml", "xml", "json"])
def test_camera_file_round_trip(tmp_path, ext):
    cam = Camera(K_TRUE, [0.1, -0.02, 0.001, 0.002, 0.01], SIZE)
    cam.save(tmp_path / f"c.{ext}")
    back = Camera.load(tmp_path / f"c.{ext}")
    assert np.allclose(back.K, cam.K) and np.allclose(back.dist, cam.dist) and back.size == SIZE
    pix = np.array([[10.0, 20.0], [600.0, 400.0]])
    assert np.allclose(back.rays(pix), cam.rays(pix))


def test_camera_save_replaces_a_file_only_when_asked(tmp_path) -> None:
    # the refusal said "pass overwrite=True", which Camera.save did not take (a TypeError)
    cam = Camera(K_TRUE, None, SIZE)
    cam.save(tmp_path / "c.json")
    with pytest.raises(InputError, match="overwrite"):
        Camera(K_TRUE * [[2], [2], [1]], None, SIZE).save(tmp_path / "c.json")
    assert np.allclose(Camera.load(tmp_path / "c.json").K, K_TRUE)
    Camera(K_TRUE * [[2], [2], [1]], None, SIZE).save(tmp_path / "c.json", overwrite=True)
    assert Camera.load(tmp_path / "c.json").K[0, 0] == 2 * K_TRUE[0, 0]


def test_a_camera_yaml_that_does_not_parse_is_one_line_naming_where(tmp_path) -> None:
    Camera(K_TRUE, None, SIZE).save(tmp_path / "c.yaml")
    text = (tmp_path / "c.yaml").read_text()
    (tmp_path / "tab.yaml").write_text(text.replace("rows:", "\trows:", 1))  # 3-6 lines of PyYAML's context
    with pytest.raises(InputError) as info:
        Camera.load(tmp_path / "tab.yaml")
    assert "\n" not in str(info.value) and re.search(r"at line \d+, column \d+$", str(info.value)), info.value
    wide = text.replace("rows: 3", "rows: 1", 1).replace("cols: 3", "cols: 9", 1)  # was reshaped to 3 x 3
    (tmp_path / "wide.yaml").write_text(wide)
    with pytest.raises(InputError, match=r"K must have shape \(3, 3\), got \(1, 9\)"):
        Camera.load(tmp_path / "wide.yaml")


def test_camera_yaml_is_opencv_readable(tmp_path):
    Camera(K_TRUE, None, SIZE).save(tmp_path / "c.yaml")
    fs = cv2.FileStorage(str(tmp_path / "c.yaml"), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("camera_matrix").mat(), K_TRUE)
    assert fs.getNode("distortion_coefficients").mat().size == 5
    assert int(fs.getNode("image_width").real()) == 640


def test_bad_camera_files(tmp_path):
    with pytest.raises(ShapeServoError, match="does not exist"):
        Camera.load(tmp_path / "none.yaml")
    good = {
        "camera_matrix": K_TRUE.tolist(),
        "distortion_coefficients": [0, 0, 0, 0, 0],
        "image_width": 640,
        "image_height": 480,
    }
    for key in ("camera_matrix", "image_width"):
        bad = dict(good)
        del bad[key]
        (tmp_path / "c.json").write_text(json.dumps(bad))
        with pytest.raises(ShapeServoError, match=key):
            Camera.load(tmp_path / "c.json")
    for key, value in (
        ("camera_matrix", [[1, 2], [3, 4]]),
        ("camera_matrix", "abc"),
        ("distortion_coefficients", [1, 2, 3]),
        ("image_width", 640.5),
    ):
        bad = dict(good, **{key: value})
        (tmp_path / "c.json").write_text(json.dumps(bad))
        with pytest.raises(ShapeServoError):
            Camera.load(tmp_path / "c.json")
    (tmp_path / "c.json").write_text("{not json")
    with pytest.raises(ShapeServoError):
        Camera.load(tmp_path / "c.json")
    (tmp_path / "c.yaml").write_text("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n")
    with pytest.raises(ShapeServoError, match="camera_matrix"):
        Camera.load(tmp_path / "c.yaml")


def _views(board: Board, n: int = 10) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [
        render_board_view(
            board,
            K_TRUE,
            SIZE,
            rng.normal(0, 0.35, 3),
            np.array([-0.12, -0.08, 0.55]) + rng.normal(0, 0.03, 3),
            ppm=2500.0,
        )
        for _ in range(n)
    ]


@pytest.mark.parametrize("kind", ["chessboard", "charuco"])
def test_calibration_recovers_intrinsics_within_1_percent(kind):
    board = Board(kind, 9, 6, 0.03, 0.022 if kind == "charuco" else 0.0)
    views = [*_views(board), np.full((480, 640), 128, np.uint8)]
    result = calibrate(views, board)
    assert len(result.used) == 10 and result.rejected == ("view 10",)
    fx, fy, cx, cy = result.camera.K[0, 0], result.camera.K[1, 1], result.camera.K[0, 2], result.camera.K[1, 2]
    for got, want in ((fx, 620.0), (fy, 615.0), (cx, 318.0), (cy, 243.0)):
        assert abs(got - want) <= 0.01 * want  # measured: within 0.3 %
    assert result.rms < 0.3


def test_views_that_cannot_determine_the_focal_length_are_refused() -> None:
    # four parallel views gave fx = 21,700,528 px with an RMS of 0.0001 px, written with exit 0
    board = Board("chessboard", 9, 6, 0.03)
    parallel = [
        render_board_view(board, K_TRUE, SIZE, [0.3, 0.0, 0.0], [x, y, 0.55], ppm=2500.0)
        for x, y in [(-0.14, -0.08), (-0.12, -0.07), (-0.1, -0.09), (-0.13, -0.06)]
    ]
    with pytest.raises(InputError, match=r"same orientation in all 4 views \(their normals are within 0\.\d deg"):
        calibrate(parallel, board)
    views = _views(board, 4)
    with pytest.raises(InputError, match="views view 1 and view 3 are the same image"):  # fx 876 for 600
        calibrate([views[0], views[1], views[2], views[1].copy()], board)
    assert calibrate(views, board).tilt_spread_deg > 30.0


def test_calibrate_command(tmp_path, capsys):
    board = Board("chessboard", 9, 6, 0.03)
    paths = []
    for i, img in enumerate(_views(board, 6)):
        paths.append(str(tmp_path / f"v{i}.png"))
        cv2.imwrite(paths[-1], img)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    out = tmp_path / "cam.yaml"
    assert (
        main(
            [
                "calibrate",
                *paths,
                str(blank),
                "--board",
                "chessboard",
                "--cols",
                "9",
                "--rows",
                "6",
                "--square",
                "0.03",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    assert "used 6 of 7 views" in captured.out and "reprojection RMS" in captured.out
    assert "blank.png" in captured.err
    assert abs(Camera.load(out).K[0, 0] - 620.0) < 6.2
    assert main(["calibrate", *paths, "--out", str(out)]) == 2  # the camera file exists: not overwritten unasked
    assert "pass --overwrite" in capsys.readouterr().err
    assert main(["calibrate", str(blank), "--out", str(out), "--overwrite"]) == 2  # too few views: a clear error
    assert "at least 3 views" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["cam.yaml", "cam.json"])
def test_a_camera_file_that_does_not_read_back_is_an_output_error(tmp_path, monkeypatch, name) -> None:
    """OpenCV's FileStorage reports no failed write: on a full disk it leaves an empty file."""
    import errno

    from shapeservo import calibration
    from shapeservo.errors import OutputError

    camera = Camera(np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]]), size=(640, 480))
    calibration.save_camera(camera, tmp_path / "ok" / name)
    assert np.array_equal(calibration.load_camera(tmp_path / "ok" / name).K, camera.K)

    def full_disk(_camera, path, _rms) -> None:
        if path.suffix == ".json":
            raise OSError(errno.ENOSPC, "No space left on device")
        path.write_bytes(b"")  # what FileStorage leaves on a full disk, raising nothing

    monkeypatch.setattr(calibration, "_write_camera", full_disk)
    with pytest.raises(OutputError, match=r"cannot write .*bad[/\\]cam\.(yaml|json)"):
        calibration.save_camera(camera, tmp_path / "bad" / name)
    assert list((tmp_path / "bad").iterdir()) == []
