"""Every shell command of README.md's ```bash blocks runs as written, and does what the README says.

The commands run in README order, through bash, in one empty folder standing for the clone's root:
none of them reads a file of the repository (the package is installed), and what they write stays
out of the work tree. A ``shared`` link beside that folder points at the project's ``shared/``
(beside the real clone, as on the development machines and CI), so ``../shared/...`` resolves as
the README says. The inputs a user brings (photos of a calibration board, a video of the marker
sheet, hand-eye views and robot poses) are rendered just before the command that reads them.
Without ../shared data the data command is left out with a warning; under CI=true the test fails.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import make_pose, rotation_angle
from shapeservo import synthetic as syn
from shapeservo.calibration import Board, load_camera, render_board_view
from shapeservo.camera import Camera
from shapeservo.cli import build_parser
from shapeservo.cli._common import charuco_options
from shapeservo.cli.calibrate_handeye import HANDEYE_MARKER
from shapeservo.printable import load_marker_template
from shapeservo.render import Renderer

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED = REPO_ROOT.parent / "shared"

# Left out, each for its reason; test_the_left_out_commands_are_exactly_these keeps this list exact,
# so a new README command cannot escape the test silently.
LEFT_OUT = {
    "pip install .": "builds and installs the package: these tests run against the installed one",
    'pip install ".[test]"': "installs the test extras: these tests run with them installed",
    'pip install ".[docs]"': "installs the docs extra (part of the test extra)",
    "cargo test": "the Rust test suite: CI runs it itself (the same README line)",
    "python -m pytest": "this test suite itself",
    "shapeservo view runs/a4.rrd --web": "serves a viewer until stopped (tests/test_viewing_browser.py covers it)",
    "shapeservo cell-server a4-sheet --keys keys/": "a server that runs until stopped (`servo sim-a4-sheet` runs it)",
    "mkdocs serve": "serves the docs until stopped (tests/test_docs.py builds them)",
    "cargo bench -p pbd_core": "a benchmark (minutes), not a test",
    "python benches/bench_tracking.py": "a benchmark (minutes), not a test",
    "python benches/bench_contention.py": "a benchmark, not a test",
}
# A long study made short: (the README's words, what the test runs instead).
SHORTER = {"shapeservo sweep a4-sheet --seeds 0-99": ("--seeds 0-99", "--seeds 0-1")}

K_TRUE = np.array([[620.0, 0.0, 318.0], [0.0, 615.0, 243.0], [0.0, 0.0, 1.0]])  # the camera "in the user's hands"
SIZE = (640, 480)


def readme_commands() -> list[str]:
    """Every command of the ```bash blocks: comments removed, lines split at ``&&`` and ``;``."""
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.splitlines():
            line = re.sub(r"(^|\s+)#.*$", "", line).strip()
            out += [c.strip() for c in re.split(r"&&|;", line) if c.strip()]
    return out


def _args(command: str) -> argparse.Namespace:
    """The command parsed by shapeservo's own parser, so the inputs follow the README's options."""
    return build_parser().parse_args(shlex.split(command)[1:])


def _pose(rvec: object, t: object) -> np.ndarray:
    return make_pose(cv2.Rodrigues(np.asarray(rvec, np.float64))[0], np.asarray(t, np.float64))


def calibration_views(command: str, cwd: Path) -> None:
    """views/*.png: 8 views of the board the command names, seen by K_TRUE."""
    a = _args(command)
    board = Board(a.board, a.cols, a.rows, a.square, a.marker or 0.0, a.dict)
    rng = np.random.default_rng(100)
    folder = cwd / Path(a.images[0]).parent
    folder.mkdir()
    for i in range(8):
        t = np.array([-0.12, -0.08, 0.55]) + rng.normal(0, 0.03, 3)
        img = render_board_view(board, K_TRUE, SIZE, rng.normal(0, 0.35, 3), t, ppm=2500.0)
        cv2.imwrite(str(folder / f"view{i}.png"), img)


def sheet_shapes(cwd: Path) -> list[np.ndarray]:
    """The true shapes of video.mp4 (camera frame, metres)."""
    rest = load_marker_template(cwd / "sheet.npz")[0].rest
    return [syn.cylinder_bend(rest, c, depth=0.45) for c in np.linspace(2.0, 6.0, 10)]


def sheet_video(command: str, cwd: Path) -> None:
    """video.mp4: the sheet of make-template (sheet.npz) bending from 1/r = 2 to 6 /m, 0.45 m from K_TRUE."""
    template, spec = load_marker_template(cwd / "sheet.npz")
    renderer = Renderer(template, spec, Camera(K_TRUE, size=SIZE))
    video = cv2.VideoWriter(str(cwd / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, SIZE, isColor=False)
    for shape in sheet_shapes(cwd):
        video.write(renderer.render(shape))
    video.release()


def handeye_inputs(command: str, cwd: Path) -> None:
    """handeye-views/ and poses.json: a fixed camera (K_TRUE) sees the board held by the gripper in 12 poses."""
    a = _args(command)
    board = Board(a.board, a.cols, a.rows, a.square, *charuco_options(a, marker=HANDEYE_MARKER))  # as the command
    rng = np.random.default_rng(101)
    camera_from_base = np.linalg.inv(HANDEYE_TRUTH)
    ee_from_board = _pose([0.0, 0.2, 0.5], [0.02, 0.01, 0.06])
    folder = cwd / Path(a.images)
    folder.mkdir()
    poses = []
    for i in range(12):
        c_b = _pose(
            rng.uniform(-0.4, 0.4, 3), [rng.uniform(-0.15, 0.0), rng.uniform(-0.1, 0.0), rng.uniform(0.55, 0.7)]
        )
        cv2.imwrite(
            str(folder / f"view{i:02d}.png"),
            render_board_view(board, K_TRUE, SIZE, cv2.Rodrigues(c_b[:3, :3])[0], c_b[:3, 3]),
        )
        poses.append(np.linalg.inv(camera_from_base) @ c_b @ np.linalg.inv(ee_from_board))
    (cwd / a.poses).write_text(json.dumps({"base_from_ee": [p.tolist() for p in poses]}))


HANDEYE_TRUTH = np.linalg.inv(_pose([0.3, -0.2, 0.1], [0.1, -0.2, 1.2]))  # world_from_camera
PREPARE: dict[str, Callable[[str, Path], None]] = {
    "shapeservo calibrate ": calibration_views,
    "shapeservo track ": sheet_video,
    "shapeservo calibrate-handeye ": handeye_inputs,
}


def _json(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def _rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(rotation_angle(a[:3, :3].T @ b[:3, :3])))


def check_outputs(command: str, cwd: Path) -> None:
    """What the README says the command writes, with its numbers where they are known."""
    a = _args(command)
    if a.command == "simulate":
        out = cwd / (a.out or "runs/a4-sheet-seed0")
        result = _json(out / "result.json")
        assert result["converged"] and result["seed"] == (a.seed or 0)
        assert result["final_max_servo_error_mm"] <= 1.0  # a4-sheet's tolerance_mm
        assert all((out / f).stat().st_size > 1000 for f in ("errors.png", "shapes.png", "trajectory.npz"))
        assert a.record is None or (cwd / a.record).stat().st_size > 1000
        assert a.sets in ([], ["noise.sigma_px=0"]), a.sets  # the README's two simulate lines
        assert result["overrides"] == ({"noise.sigma_px": 0} if a.sets else {})
    elif a.command == "sweep":
        rows = _json(cwd / a.out / "summary.json")["rows"]
        vary = " vary.desired_position_m=0.02"
        assert [r["combination"] for r in rows] == [f"noise.sigma_px=0{vary}", f"noise.sigma_px=3{vary}"]
        assert [r["runs"] for r in rows] == [2, 2] and all(r["successes"] == 2 for r in rows)  # seeds 0-1
        assert all(r["distinct_paths"] == 2 for r in rows)  # [vary]: each seed its own goal
    elif a.command == "make-template":
        assert all((cwd / f"{a.out}.{ext}").stat().st_size > 0 for ext in ("npz", "json", "png", "pdf"))
    elif a.command == "calibrate":
        K = load_camera(cwd / a.out).K
        print(f"calibrate: K relative error {np.abs(K - K_TRUE).max() / 620:.4f}")
        assert np.abs(K - K_TRUE).max() < 0.01 * 620, K  # within 1 % (measured: 0.24 %)
    elif a.command == "track":
        with np.load(cwd / a.out) as data:
            tracked, ok = data["shapes"], data["ok"]
        truth = np.stack(sheet_shapes(cwd))
        assert tracked.shape == truth.shape and ok.all()
        rmse_mm = 1e3 * np.sqrt(np.mean(np.sum((tracked - truth) ** 2, axis=2), axis=1))
        print(f"track: RMSE per frame {np.round(rmse_mm, 2)} mm")
        assert rmse_mm.max() < TRACK_RMSE_MM, rmse_mm
        assert (cwd / a.overlay).stat().st_size > 10_000
    elif a.command == "servo":
        assert _json(cwd / a.out / "result.json")["converged"] and (cwd / a.out / "cell.json").is_file()
    elif a.command == "cell-keys":
        assert all((cwd / a.folder / f).is_file() for f in ("server.key", "server.key_secret", "client.key_secret"))
    elif a.command == "calibrate-handeye":
        got = np.array(_json(cwd / a.out)["world_from_camera"])
        mm, deg = np.linalg.norm(got[:3, 3] - HANDEYE_TRUTH[:3, 3]) * 1e3, _rotation_deg(got, HANDEYE_TRUTH)
        print(f"calibrate-handeye: {mm:.2f} mm, {deg:.3f} deg from the true world_from_camera")
        assert mm < HANDEYE_MM and deg < HANDEYE_DEG
    elif a.command == "eval-sft":
        assert _json(cwd / a.out)["mean_rmse_mm"] < 5.0  # the README's row: 3.48 mm
    elif a.command == "eval-tracking":
        assert (cwd / a.out / "eval_tracking.json").is_file() and (cwd / a.out / "eval_tracking.png").is_file()
    elif a.command == "demo":
        frames = _json(cwd / a.out)["frames"]
        assert len(frames) == a.frames and max(f["rmse_mm"] for f in frames) < 5.0  # the README's target
    else:
        raise AssertionError(f"no check for {command!r}: add one")


TRACK_RMSE_MM = 3.0  # measured: 1.2-1.4 mm per frame (calibrated camera, mp4v video)
HANDEYE_MM, HANDEYE_DEG = 2.0, 0.5  # measured: 0.40 mm, 0.15 deg


def _left_out(command: str) -> bool:
    return command in LEFT_OUT


def test_the_left_out_commands_are_exactly_these() -> None:
    commands = readme_commands()
    assert sorted(c for c in commands if _left_out(c)) == sorted(LEFT_OUT)
    assert commands[:5] == [
        "pip install .",
        "shapeservo simulate a4-sheet",
        'pip install ".[test]"',
        "cargo test",
        "python -m pytest",
    ]  # the README starts with its two commands
    for prefix, (words, _shorter) in SHORTER.items():
        assert [c for c in commands if c.startswith(prefix) and words in c], prefix


def _data_paths(command: str) -> list[str]:
    return [w for w in shlex.split(command) if w.startswith("../shared/")]


def test_readme_commands_run_as_written(tmp_path: Path) -> None:
    cwd = tmp_path / "clone"
    cwd.mkdir()
    if SHARED.is_dir():
        (tmp_path / "shared").symlink_to(SHARED)
    env = {**os.environ, "MPLBACKEND": "Agg", "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    ran, no_data = [], []
    for command in readme_commands():
        if _left_out(command):
            continue
        missing = [p for p in _data_paths(command) if not (cwd / p).exists()]
        if missing:
            if os.environ.get("CI") == "true":
                pytest.fail(f"{command}: {missing} not found (a clone next to shared/ has it), and CI=true")
            warnings.warn(f"left out for want of data: {command}", stacklevel=1)
            no_data.append(command)
            continue
        for prefix, prepare in PREPARE.items():
            if command.startswith(prefix):
                prepare(command, cwd)
        run = command
        for prefix, (words, shorter) in SHORTER.items():
            if command.startswith(prefix):
                run = command.replace(words, shorter)
        proc = subprocess.run(["bash", "-c", run], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, f"{run}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
        check_outputs(run, cwd)
        ran.append(command)
    assert len(ran) + len(no_data) == len([c for c in readme_commands() if not _left_out(c)]) >= 12
