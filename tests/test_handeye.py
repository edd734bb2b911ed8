"""Hand-eye calibration on rendered ChArUco views with known ground truth, image noise and robot-pose noise.

The views are drawn around the camera (board 0.55-0.8 m away, tilted up to 26 deg about each axis); the
robot poses follow from the true hand-eye transforms, perturbed by 0.05 mm / 0.005 deg (a robot's FK
repeatability); the images get Gaussian noise of 2 gray levels. Seeds 120-121 were not used for tuning.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from shapeservo.calibration import Board, render_board_view, save_camera
from shapeservo.camera import Camera
from shapeservo.cell.handeye import calibrate_handeye, load_handeye
from shapeservo.cli import main
from shapeservo.errors import InputError

BOARD = Board("charuco", 7, 5, 0.04, 0.03, "DICT_4X4_50")
K = np.array([[900.0, 0, 640], [0, 900, 480], [0, 0, 1]])
SIZE = (1280, 960)
CAMERA = Camera(K, size=SIZE)


def pose(rvec: object, t: object) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64))[0]
    out[:3, 3] = t
    return out


def views(seed: int, mode: str, n: int = 20) -> tuple[list[tuple[str, np.ndarray]], list[np.ndarray], np.ndarray]:
    """(images, base_from_ee poses, the true camera pose: base_from_camera or ee_from_camera)."""
    rng = np.random.default_rng(seed)
    z = pose([0.3, -0.2, 0.1], [0.1, -0.2, 1.2])  # camera_from_base (eye-to-hand) or camera_from_ee
    x = pose([0.0, 0.2, 0.5], [0.02, 0.01, 0.06])  # ee_from_board (eye-to-hand) or base_from_board
    images, poses = [], []
    for i in range(n):
        t = [rng.uniform(-0.2, 0.05), rng.uniform(-0.15, 0.05), rng.uniform(0.55, 0.8)]
        c_b = pose(rng.uniform(-0.45, 0.45, 3), t)
        img = render_board_view(BOARD, K, SIZE, cv2.Rodrigues(c_b[:3, :3])[0], c_b[:3, 3])
        images.append((f"view{i:02d}", np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)))
        b_e = np.linalg.inv(z) @ c_b @ np.linalg.inv(x)  # eye-to-hand: base_from_ee
        if mode == "eye-in-hand":  # c_b = camera_from_ee @ ee_from_base @ base_from_board
            b_e = np.linalg.inv(b_e)
        poses.append(b_e @ pose(rng.normal(0, np.radians(0.005), 3), rng.normal(0, 0.05e-3, 3)))
    return images, poses, np.linalg.inv(z)


def errors(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    d = estimate[:3, :3].T @ truth[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(d) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) * 1e3), float(angle)


@pytest.mark.parametrize(("mode", "seed"), [("eye-to-hand", 120), ("eye-in-hand", 121)])
def test_handeye_recovers_the_camera_pose_within_1mm_and_0_1deg(mode: str, seed: int) -> None:
    images, poses, truth = views(seed, mode)
    he, dropped = calibrate_handeye(images, poses, BOARD, CAMERA, mode=mode)  # type: ignore[arg-type]
    pos_mm, rot_deg = errors(he.camera_pose, truth)
    assert dropped == [] and len(he.residuals) == 20
    assert pos_mm <= 1.0 and rot_deg <= 0.1, (pos_mm, rot_deg)
    assert max(r.reprojection_px for r in he.residuals) < 1.0
    assert max(r.position_mm for r in he.residuals) < 3.0


def test_cli_writes_world_from_camera_and_refuses_the_wrong_kind(tmp_path: Path) -> None:
    images, poses, truth = views(122, "eye-to-hand", n=12)
    folder = tmp_path / "views"
    folder.mkdir()
    for name, img in images:
        cv2.imwrite(str(folder / f"{name}.png"), img)
    cv2.imwrite(str(folder / "view99.png"), np.full((SIZE[1], SIZE[0]), 90, np.uint8))  # no board in it
    (tmp_path / "poses.json").write_text(json.dumps({"base_from_ee": [p.tolist() for p in [*poses, np.eye(4)]]}))
    save_camera(CAMERA, tmp_path / "camera.yaml")
    out = tmp_path / "handeye.json"
    args = [str(folder), "--poses", str(tmp_path / "poses.json"), "--camera", str(tmp_path / "camera.yaml")]
    assert main(["calibrate-handeye", *args, "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["kind"] == "shapeservo-handeye" and len(data["residuals"]) == 12
    pos_mm, rot_deg = errors(load_handeye(out, mode="eye-to-hand"), truth)
    assert pos_mm <= 1.0 and rot_deg <= 0.1
    assert main(["calibrate-handeye", *args, "--out", str(out)]) == 2  # no overwrite unasked
    with pytest.raises(InputError, match=r"calibration = .*'eye-to-hand' calibration, this cell needs 'eye-in-hand'"):
        load_handeye(out, mode="eye-in-hand")
    with pytest.raises(InputError, match="not a hand-eye calibration file"):
        load_handeye(tmp_path / "poses.json", mode="eye-to-hand")


def test_cli_refuses_poses_that_do_not_match_the_images(tmp_path: Path) -> None:
    (tmp_path / "views").mkdir()
    cv2.imwrite(str(tmp_path / "views" / "a.png"), np.zeros((SIZE[1], SIZE[0]), np.uint8))
    (tmp_path / "poses.json").write_text(json.dumps({"q": [[0.0] * 7, [0.0] * 7]}))
    save_camera(CAMERA, tmp_path / "camera.yaml")
    base = [str(tmp_path / "views"), "--poses", str(tmp_path / "poses.json"), "--camera", str(tmp_path / "camera.yaml")]
    assert main(["calibrate-handeye", *base, "--out", str(tmp_path / "he.json")]) == 2  # q without --robot
    assert main(["calibrate-handeye", *base, "--robot", "panda", "--out", str(tmp_path / "he.json")]) == 2
    assert not (tmp_path / "he.json").exists()


def test_cli_with_joint_vectors_uses_the_arms_forward_kinematics(tmp_path: Path) -> None:
    """A Panda holds the board above a camera that looks up at it; the poses file gives joint vectors only."""
    from shapeservo.robots import Arm

    arm = Arm.panda(name="arm")
    rng = np.random.default_rng(140)
    base_from_camera = pose([0.0, 0.0, 0.0], [0.3, 0.0, -0.15])  # 0.75 m below the flange, looking up
    ee_from_board = pose([np.pi, 0.0, 0.3], [-0.12, -0.08, 0.02])  # the board faces down, at the camera
    (tmp_path / "views").mkdir()
    qs = []
    for i in range(16):
        q = arm.q_neutral + rng.uniform(-0.25, 0.25, arm.nq)
        c_b = np.linalg.inv(base_from_camera) @ arm.fk(q) @ ee_from_board
        img = render_board_view(BOARD, K, SIZE, cv2.Rodrigues(c_b[:3, :3])[0], c_b[:3, 3])
        cv2.imwrite(str(tmp_path / "views" / f"v{i:02d}.png"), np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255))
        qs.append((q + rng.normal(0, 1e-5, arm.nq)).tolist())  # encoder noise, 1e-5 rad
    (tmp_path / "poses.json").write_text(json.dumps({"q": qs}))
    save_camera(CAMERA, tmp_path / "camera.yaml")
    args = ["--poses", str(tmp_path / "poses.json"), "--camera", str(tmp_path / "camera.yaml"), "--robot", "panda"]
    assert main(["calibrate-handeye", str(tmp_path / "views"), *args, "--out", str(tmp_path / "he.json")]) == 0
    pos_mm, rot_deg = errors(load_handeye(tmp_path / "he.json", mode="eye-to-hand"), base_from_camera)
    assert pos_mm <= 1.0 and rot_deg <= 0.1, (pos_mm, rot_deg)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[np.ndarray]]:
    """8 eye-to-hand views written as PNGs, their poses and the camera file (seed 123)."""
    tmp = tmp_path_factory.mktemp("he")
    images, poses, _ = views(123, "eye-to-hand", n=8)
    (tmp / "views").mkdir()
    for name, img in images:
        cv2.imwrite(str(tmp / "views" / f"{name}.png"), img)
    save_camera(CAMERA, tmp / "camera.yaml")
    return tmp, poses


def _run(tmp: Path, poses: object, capsys: pytest.CaptureFixture[str], *extra: str) -> tuple[int, str, str]:
    (tmp / "p.json").write_text(json.dumps({"base_from_ee": poses}))
    out = tmp / "out" / "he.json"
    args = [str(tmp / "views"), "--poses", str(tmp / "p.json"), "--camera", str(tmp / "camera.yaml")]
    code = main(["calibrate-handeye", *args, "--out", str(out), "--overwrite", *extra])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return code, captured.out, captured.err


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda p: p * np.diag([2.0, 2.0, 2.0, 1.0]), "rotation is not orthonormal"),
        (lambda p: np.diag([1.0, 1.0, -1.0, 1.0]) @ p, "det -1, need \\+1"),
        (lambda p: np.vstack([p[:3], [1.0, 2.0, 3.0, 4.0]]), r"last row must be \[0, 0, 0, 1\]"),
        (lambda p: [["a"] * 4] * 4, "must be a 4x4 numeric matrix"),
        (lambda p: [[1.0, 0.0], [0.0]], "must be a 4x4 numeric matrix"),
    ],
    ids=["scaled", "reflected", "last row", "strings", "ragged"],
)
def test_a_pose_that_is_not_a_rigid_transform_is_refused(
    written: tuple[Path, list[np.ndarray]], capsys: pytest.CaptureFixture[str], edit: object, match: str
) -> None:
    # these were solved with and written (residuals of 35-3908 mm, exit 0) or raised a numpy traceback
    tmp, poses = written
    bad = [p.tolist() for p in poses]
    value = edit(poses[3])  # type: ignore[operator]
    bad[3] = value.tolist() if isinstance(value, np.ndarray) else value
    code, _, err = _run(tmp, bad, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "base_from_ee[3]" in err and re.search(match, err), err
    assert not (tmp / "out" / "he.json").exists()


def test_poses_without_distinct_rotations_are_refused(
    written: tuple[Path, list[np.ndarray]], capsys: pytest.CaptureFixture[str]
) -> None:
    tmp, poses = written  # one pose for every view: cv2.error "determinant(R) is null" as a traceback
    code, _, err = _run(tmp, [poses[0].tolist()] * len(poses), capsys)
    assert code == 2 and "has no unique solution" in err and len(err.strip().splitlines()) == 1, err


def test_a_wrong_mode_is_written_with_a_warning(
    written: tuple[Path, list[np.ndarray]], capsys: pytest.CaptureFixture[str]
) -> None:
    tmp, poses = written  # eye-to-hand data solved as eye-in-hand: a median residual of hundreds of mm
    code, out, _ = _run(tmp, [p.tolist() for p in poses], capsys, "--mode", "eye-in-hand")
    assert code == 0 and "shapeservo: warning: a median residual of" in out and "check --mode" in out
    code, out, _ = _run(tmp, [p.tolist() for p in poses], capsys)
    assert code == 0 and "warning" not in out


def test_the_out_file_must_be_json(written: tuple[Path, list[np.ndarray]], capsys: pytest.CaptureFixture[str]) -> None:
    tmp, poses = written  # --out he.yaml got JSON
    (tmp / "p.json").write_text(json.dumps({"base_from_ee": [p.tolist() for p in poses]}))
    args = [str(tmp / "views"), "--poses", str(tmp / "p.json"), "--camera", str(tmp / "camera.yaml")]
    assert main(["calibrate-handeye", *args, "--out", str(tmp / "he.yaml")]) == 2
    assert "--out " in capsys.readouterr().err and not (tmp / "he.yaml").exists()
