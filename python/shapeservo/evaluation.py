"""Accuracy and speed evaluations: from-scratch SfT on a dataset, tracking on a synthetic sequence."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from shapeservo._core import DEFAULT_INIT_BENDING
from shapeservo.camera import Camera
from shapeservo.errors import ShapeServoError
from shapeservo.synthetic import bend_sequence, default_camera, observe, rmse
from shapeservo.template import Template
from shapeservo.tracker import ShapeTracker

_SCALE_TO_M = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


@dataclass(frozen=True)
class FrameReport:
    """One frame of an evaluation."""

    frame: int
    rmse_mm: float
    iterations: int
    ms: float


@dataclass(frozen=True)
class Report:
    """All frames, with the mean RMSE and the median time."""

    frames: list[FrameReport]

    @property
    def mean_rmse_mm(self) -> float:
        return float(np.mean([f.rmse_mm for f in self.frames]))

    @property
    def max_rmse_mm(self) -> float:
        return float(np.max([f.rmse_mm for f in self.frames]))

    @property
    def median_ms(self) -> float:
        return float(np.median([f.ms for f in self.frames]))

    def to_dict(self) -> dict[str, object]:
        return {
            "frames": [asdict(f) for f in self.frames],
            "mean_rmse_mm": self.mean_rmse_mm,
            "median_ms": self.median_ms,
        }

    def table(self) -> str:
        lines = [f"{'frame':>5}  {'RMSE mm':>8}  {'iterations':>10}  {'ms':>8}"]
        lines += [f"{f.frame:>5}  {f.rmse_mm:>8.3f}  {f.iterations:>10}  {f.ms:>8.3f}" for f in self.frames]
        lines.append(f"mean RMSE {self.mean_rmse_mm:.3f} mm, median time {self.median_ms:.3f} ms")
        return "\n".join(lines)


def load_sft_dataset(path: str | PathLike[str]) -> dict[str, np.ndarray]:
    """Reads a dataset in the Kinect-paper layout (P_gt, q_px, vis, K, units, template_frame)."""
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            out = {k: data[k] for k in ("P_gt", "q_px", "vis", "K", "units", "template_frame")}
    except (OSError, ValueError) as exc:
        raise ShapeServoError(f"cannot read dataset {path}: {exc}") from exc
    except KeyError as exc:
        raise ShapeServoError(f"dataset {path} lacks key {exc}") from exc
    frames, three, n = out["P_gt"].shape
    if three != 3 or out["q_px"].shape != (frames, 2, n) or out["vis"].shape != (frames, n):
        raise ShapeServoError(f"dataset {path}: P_gt (F,3,N), q_px (F,2,N) and vis (F,N) disagree")
    if str(out["units"]) not in _SCALE_TO_M:
        raise ShapeServoError(f"dataset {path}: unknown units {out['units']!r}")
    return out


def eval_sft(path: str | PathLike[str], *, bending: float = DEFAULT_INIT_BENDING) -> Report:
    """Infers every non-template frame of a dataset from scratch and compares with its ground truth.

    The template is the ground truth of ``template_frame`` (Delaunay mesh);
    ``bending`` is the β of the from-scratch inference.
    """
    data = load_sft_dataset(path)
    scale = _SCALE_TO_M[str(data["units"])]
    gt = np.transpose(data["P_gt"], (0, 2, 1)) * scale
    t0 = int(data["template_frame"])
    template = Template(gt[t0], bending=bending)
    camera = Camera(data["K"])
    tracker = ShapeTracker(template, camera, init_bending=bending)
    reports = []
    for k in range(len(gt)):
        if k == t0:
            continue
        ids = np.flatnonzero(data["vis"][k])
        pixels = data["q_px"][k].T[ids]
        start = time.perf_counter()
        result = tracker.initialize_result(pixels, ids)
        ms = (time.perf_counter() - start) * 1e3
        reports.append(FrameReport(k, rmse(result.shape, gt[k]) * 1e3, result.iterations, ms))
    return Report(reports)


def eval_tracking(
    *, frames: int = 100, visible: int = 3, sigma_px: float = 0.0, seed: int = 0, max_curvature: float = 8.0
) -> Report:
    """The tracking benchmark: a growing bend, two gripped 2 x 2 patches known, a few random matches.

    The first frame is inferred from scratch with every particle visible;
    each later frame is warm-started from the previous one.
    """
    seq = bend_sequence(frames=frames, max_curvature=max_curvature)
    camera = default_camera()
    rng = np.random.default_rng(seed)
    tracker = ShapeTracker(seq.template, camera)
    known = seq.patches.ravel()
    all_ids = np.arange(seq.template.n)
    tracker.initialize(observe(camera, seq.shapes[0], all_ids, sigma_px=sigma_px, rng=rng), all_ids)
    reports = []
    for k, truth in enumerate(seq.shapes):
        ids = np.sort(rng.choice(seq.template.n, size=visible, replace=False))
        pixels = observe(camera, truth, ids, sigma_px=sigma_px, rng=rng)
        start = time.perf_counter()
        result = tracker.track(pixels, ids, known_ids=known, known_points=truth[known])
        ms = (time.perf_counter() - start) * 1e3
        reports.append(FrameReport(k, rmse(result.shape, truth) * 1e3, result.iterations, ms))
    return Report(reports)
