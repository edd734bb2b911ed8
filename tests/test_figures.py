"""The figures: where the ε_c snap took over, the NOT-converged mark, column width, eval-sft's per-frame figure."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from conftest import kinect_path_or_skip
from shapeservo.cli import main
from shapeservo.plots import COLUMN_IN, first_snap, plot_errors
from shapeservo.servo import ServoResult


def _result(servo: list[float], *, converged: bool, detected: list[int] | None = None) -> ServoResult:
    n = len(servo)
    desired = np.zeros((4, 3))
    # tracked shape k sits 50, 40, ... mm from the desired one (RMS over the 4 particles)
    tracked = np.stack([desired + np.array([0.05 - 0.01 * k, 0.0, 0.0]) for k in range(n)])
    return ServoResult(
        scenario="test",
        seed=0,
        iterations=n,
        converged=converged,
        final_max_servo_error_mm=servo[-1],
        final_max_tracking_error_mm=1.0,
        initial_max_servo_error_mm=100.0,
        desired_max_inference_error_mm=0.1,
        max_servo_error_mm=servo,
        max_tracking_error_mm=[1.0] * n,
        tracking_ms_median=0.1,
        control_ms_median=0.1,
        ik_ms_median=0.1,
        loop_ms_median=0.3,
        relax_ms_median=1.0,
        detected_per_iteration=detected or [],
        trajectory={"tracked": tracked, "desired_inferred": desired},
    )


def test_first_snap_is_where_the_tracked_shape_came_within_eps_c() -> None:
    r = _result([90.0, 50.0, 20.0, 5.0, 0.1], converged=True)
    assert first_snap(r, 0.02) == 4  # RMS 50, 40, 30, 20 (not < 20), 10 mm
    assert first_snap(r, 0.035) == 2
    assert first_snap(r, 0.001) is None
    # with records, the controller's own flag decides (the predictive controller never snaps)
    from shapeservo.sim.records import IterationRecord

    r.records = [IterationRecord(k, True, 1.0, 1.0, snapped=k >= 3) for k in range(5)]
    assert first_snap(r, 0.035) == 3
    r.records = [IterationRecord(k, True, 1.0, 1.0) for k in range(5)]
    assert first_snap(r, 0.035) is None


def _red_pixels(png: Path) -> int:
    img = cv2.imread(str(png)).astype(int)
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    return int(((r > 180) & (g < 90) & (b < 90)).sum())


def test_errors_figure_marks_a_run_that_did_not_converge(tmp_path: Path) -> None:
    bad = plot_errors(_result([95.0, 92.0, 91.0], converged=False), tmp_path / "bad.png", tolerance_mm=0.5)
    good = plot_errors(_result([50.0, 5.0, 0.3], converged=True), tmp_path / "good.png", tolerance_mm=0.5, snap=1)
    assert _red_pixels(bad) > 2000  # the red "NOT converged" box and marker
    assert _red_pixels(good) < 50
    width_in = cv2.imread(str(good)).shape[1] / 300  # saved at 300 dpi
    assert 0.85 * COLUMN_IN < width_in < 1.1 * COLUMN_IN  # one column wide
    images = plot_errors(_result([9.0, 8.0], converged=False, detected=[40, 38]), tmp_path / "img.png")
    assert cv2.imread(str(images)).shape[0] > cv2.imread(str(bad)).shape[0]  # a third panel: markers detected


def test_eval_sft_writes_its_per_frame_figure(tmp_path: Path) -> None:
    data = kinect_path_or_skip()
    out = tmp_path / "sft.json"
    assert main(["eval-sft", str(data), "--out", str(out)]) == 0
    png = cv2.imread(str(out.with_suffix(".png")))
    assert png is not None and png.shape[1] > 800


_INTERRUPTED_IMPORT = """
import os, signal, sys, threading
from shapeservo.plots import _plt, load_matplotlib
threading.Timer(0.03, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
try:
    load_matplotlib()  # about 0.3 s: Ctrl-C lands inside it
    print("not interrupted")
except KeyboardInterrupt:
    print("interrupted")
fig = _plt().figure()
fig.savefig(sys.argv[1])
print("drawn")
"""


def test_a_figure_after_ctrl_c_interrupted_the_first_matplotlib_import(tmp_path: Path) -> None:
    # the half-initialised matplotlib modules it left made every later figure fail
    # ("module 'matplotlib' has no attribute 'get_data_path'"), and a later sweep lost its sweep.png
    import subprocess
    import sys

    out = tmp_path / "after.png"
    done = subprocess.run(
        [sys.executable, "-c", _INTERRUPTED_IMPORT, str(out)], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.stdout.split() == ["interrupted", "drawn"], done.stderr
    assert cv2.imread(str(out)) is not None
