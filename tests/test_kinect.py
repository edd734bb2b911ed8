"""From-scratch Shape-from-Template on the real Kinect-paper frames (10 frames, 90 points)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import kinect_path_or_skip
from shapeservo import InputError, evaluation

TARGET_MEAN_RMSE_MM = 3.5  # the accuracy target on this subset, for Particle-SfT alone


@pytest.fixture(scope="module")
def kinect_report() -> evaluation.SftReport:
    return evaluation.eval_sft(kinect_path_or_skip(), refine=False)


def test_dataset_layout() -> None:
    data = evaluation.load_sft_dataset(kinect_path_or_skip())
    assert data["P_gt"].shape == (10, 3, 90)
    assert data["q_px"].shape == (10, 2, 90)
    assert data["vis"].shape == (10, 90) and data["vis"].all()
    assert str(data["units"]) == "mm" and int(data["template_frame"]) == 0


def test_every_frame_is_finite(kinect_report: evaluation.SftReport) -> None:
    assert [f.frame for f in kinect_report.frames] == list(range(1, 10))
    for f in kinect_report.frames:
        assert np.isfinite(f.rmse_mm) and f.rmse_mm > 0
        assert np.isfinite(f.ms) and f.ms >= 0
        assert f.iterations >= 1
    # no frame fell into a mirrored or collapsed shape (those are tens of mm off)
    assert kinect_report.max_rmse_mm < 10.0


def test_mean_rmse_meets_the_target(kinect_report: evaluation.SftReport) -> None:
    per_frame = ", ".join(f"{f.rmse_mm:.2f}" for f in kinect_report.frames)
    assert kinect_report.mean_rmse_mm <= TARGET_MEAN_RMSE_MM, (
        f"mean RMSE {kinect_report.mean_rmse_mm:.3f} mm > {TARGET_MEAN_RMSE_MM} mm (frames: {per_frame})"
    )


def test_cli_json_matches_the_schema(tmp_path, kinect_report: evaluation.SftReport) -> None:
    out_json = tmp_path / "kinect.json"
    out = subprocess.run(
        [sys.executable, "-m", "shapeservo", "eval-sft", str(kinect_path_or_skip()), "--out", str(out_json)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    report = json.loads(out_json.read_text())
    assert set(report) == {"frames", "refine", "pixel_origin", "mean_rmse_mm", "mean_pbd_rmse_mm", "median_ms"}
    assert report["refine"] is False  # eval-sft refines only with --refine
    assert report["pixel_origin"] == 0
    assert len(report["frames"]) == 9
    for row in report["frames"]:
        assert set(row) == {"frame", "rmse_mm", "iterations", "ms", "pbd_rmse_mm", "refined", "refine_reason"}
        assert row["refined"] is None and row["pbd_rmse_mm"] == row["rmse_mm"]  # not asked for
        assert isinstance(row["frame"], int) and isinstance(row["iterations"], int)
        assert isinstance(row["rmse_mm"], float) and np.isfinite(row["rmse_mm"])
        assert isinstance(row["ms"], float) and row["ms"] >= 0
    assert [r["frame"] for r in report["frames"]] == list(range(1, 10))
    assert report["mean_rmse_mm"] == pytest.approx(np.mean([r["rmse_mm"] for r in report["frames"]]))
    assert report["median_ms"] == pytest.approx(np.median([r["ms"] for r in report["frames"]]))
    assert np.isfinite(report["mean_rmse_mm"]) and report["mean_rmse_mm"] < 10.0
    assert f"mean RMSE {report['mean_rmse_mm']:.3f} mm" in out.stdout
    assert report["mean_pbd_rmse_mm"] == pytest.approx(kinect_report.mean_rmse_mm, rel=1e-9)


def test_the_pixels_count_from_1_against_the_ground_truth() -> None:
    # The file was converted from MATLAB: its ground truth projects 1 px up and left of q_px in
    # every frame (1.4 px RMS), and 0.15-0.36 px RMS once 1 is subtracted (benches/kinect_diagnosis.py).
    data = evaluation.load_sft_dataset(kinect_path_or_skip())
    for gt, q in zip(np.transpose(data["P_gt"], (0, 2, 1)), np.transpose(data["q_px"], (0, 2, 1)), strict=True):
        p = gt @ data["K"].T
        d = p[:, :2] / p[:, 2:] - q
        np.testing.assert_allclose(d.mean(axis=0), [-1.0, -1.0], atol=0.06)
        assert np.sqrt(((d + 1.0) ** 2).sum(axis=1).mean()) <= 0.4


def test_pixel_origin_1_lowers_the_error_by_the_offset(kinect_report: evaluation.SftReport) -> None:
    # measured 3.48 -> 3.13 mm: the 1 px offset is 1.4 mm across the lines of sight at 0.55 m
    shifted = evaluation.eval_sft(kinect_path_or_skip(), refine=False, pixel_origin=1)
    assert shifted.pixel_origin == 1 and shifted.to_dict()["pixel_origin"] == 1
    assert shifted.mean_rmse_mm <= kinect_report.mean_rmse_mm - 0.25, (shifted.mean_rmse_mm, kinect_report.mean_rmse_mm)
    assert shifted.mean_rmse_mm <= 3.2


@pytest.mark.parametrize("origin", [2, -1, 0.5])
def test_pixel_origin_other_than_0_or_1_is_refused(origin: object) -> None:
    with pytest.raises(InputError, match="pixel_origin must be 0 or 1"):
        evaluation.eval_sft("not-read.npz", pixel_origin=origin)  # type: ignore[arg-type]
