"""Accuracy and speed evaluations: from-scratch SfT on a dataset, tracking on a synthetic sequence."""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from shapeservo._core import DEFAULT_INIT_BENDING
from shapeservo._load import read_npz, scalar
from shapeservo._validate import float_array, integer, noise_within_image, real
from shapeservo.camera import Camera
from shapeservo.errors import InputError
from shapeservo.synthetic import bend_sequence, default_camera, observe, rmse
from shapeservo.template import Template
from shapeservo.tracker import ShapeTracker

_SCALE_TO_M = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}
#: The longest synthetic sequence (frames) and the most draws an evaluation accepts.
MAX_FRAMES = 1_000_000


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

    def table(self, *, summary: bool = True) -> str:
        """One line per frame, then (with ``summary``) the mean RMSE and median time."""
        lines = [f"{'frame':>5}  {'RMSE mm':>8}  {'iterations':>10}  {'ms':>8}"]
        lines += [f"{f.frame:>5}  {f.rmse_mm:>8.3f}  {f.iterations:>10}  {f.ms:>8.3f}" for f in self.frames]
        if summary:
            lines.append(f"mean RMSE {self.mean_rmse_mm:.3f} mm, median time {self.median_ms:.3f} ms")
        return "\n".join(lines)


def load_sft_dataset(path: str | PathLike[str]) -> dict[str, Any]:
    """Reads a dataset in the Kinect-paper layout (P_gt (F, 3, N), q_px (F, 2, N), vis (F, N), K (3, 3),
    units, template_frame in [0, F)); InputError naming the file and the key for anything else."""
    data = read_npz(path, "dataset")
    where = f"dataset {path}"
    missing = [k for k in ("P_gt", "q_px", "vis", "K", "units", "template_frame") if k not in data]
    if missing:
        raise InputError(f"{where} lacks key {missing[0]!r}")
    gt = float_array(f"{where}: P_gt", data["P_gt"], (None, None, None))
    q_px = float_array(f"{where}: q_px", data["q_px"], (None, None, None))
    vis = np.asarray(data["vis"])
    frames, n = len(gt), gt.shape[2]
    if gt.shape[1] != 3 or q_px.shape != (frames, 2, n) or vis.shape != (frames, n):
        raise InputError(
            f"{where}: P_gt (F,3,N), q_px (F,2,N) and vis (F,N) disagree: {gt.shape}, {q_px.shape}, {vis.shape}"
        )
    if vis.dtype.kind not in "biu":
        raise InputError(f"{where}: vis must be boolean, got {vis.dtype}")
    units = scalar(data, "units", where)
    if not isinstance(units, str) or units not in _SCALE_TO_M:
        raise InputError(f"{where}: unknown units {units!r} (expected one of {sorted(_SCALE_TO_M)})")
    t0 = integer(f"{where}: template_frame", scalar(data, "template_frame", where), 0, frames - 1)
    if frames < 2:  # the report and its figure had no frame to show (a ValueError traceback, a JSON alone)
        raise InputError(f"{where} has {frames} frame: nothing to evaluate besides the template frame")
    behind = np.argwhere(gt[:, 2, :] <= 0)
    if behind.size:  # a camera sees nothing at or behind its plane (a sign flip: 1,096 mm "errors")
        f, i = (int(v) for v in behind[0])
        raise InputError(f"{where}: P_gt of point {i} in frame {f} is at or behind the camera (z = {gt[f, 2, i]:.4g})")
    return {"P_gt": gt, "q_px": q_px, "vis": vis.astype(bool), "K": data["K"], "units": units, "template_frame": t0}


@dataclass(frozen=True)
class SftFrame(FrameReport):
    """One frame of :func:`eval_sft`.

    Attributes (besides :class:`FrameReport`'s, whose ``rmse_mm`` is that of the
    returned shape and ``ms`` the time of the whole inference):
        pbd_rmse_mm: RMSE of the Particle-SfT shape alone (no refinement).
        refined: the refinement converged and its shape was returned (None: not asked for).
        refine_reason: why the refinement did not converge, else None.
    """

    pbd_rmse_mm: float
    refined: bool | None = None
    refine_reason: str | None = None


@dataclass(frozen=True)
class SftReport(Report):
    """Every frame of :func:`eval_sft` (:class:`SftFrame`), with and without refinement."""

    refine: bool = False
    pixel_origin: int = 0

    def _sft(self) -> list[SftFrame]:
        return [f for f in self.frames if isinstance(f, SftFrame)]

    @property
    def mean_pbd_rmse_mm(self) -> float:
        return float(np.mean([f.pbd_rmse_mm for f in self._sft()]))

    def to_dict(self) -> dict[str, object]:
        extra = {"refine": self.refine, "pixel_origin": self.pixel_origin, "mean_pbd_rmse_mm": self.mean_pbd_rmse_mm}
        return {**super().to_dict(), **extra}

    def table(self, *, summary: bool = True) -> str:
        head = f"{'frame':>5}  {'PBD mm':>8}  {'refined mm':>10}  {'refined':>7}  {'iterations':>10}  {'ms':>8}"
        lines = [head]
        for f in self._sft():
            ref = f"{f.rmse_mm:>10.3f}" if self.refine else f"{'-':>10}"
            flag = {None: "-", True: "yes", False: "no"}[f.refined]
            lines.append(f"{f.frame:>5}  {f.pbd_rmse_mm:>8.3f}  {ref}  {flag:>7}  {f.iterations:>10}  {f.ms:>8.3f}")
            if f.refine_reason:
                lines.append(f"       frame {f.frame}: refinement kept the PBD shape: {f.refine_reason}")
        mean = f"mean RMSE {self.mean_rmse_mm:.3f} mm"
        if self.refine:
            mean += f" (PBD alone {self.mean_pbd_rmse_mm:.3f} mm)"
        if summary:
            lines.append(f"{mean}, median time {self.median_ms:.3f} ms")
        return "\n".join(lines)


def eval_sft(
    path: str | PathLike[str], *, bending: float = DEFAULT_INIT_BENDING, refine: bool = False, pixel_origin: int = 0
) -> SftReport:
    """Infers every non-template frame of a dataset from scratch and compares with its ground truth.

    The template is the ground truth of ``template_frame`` (Delaunay mesh);
    ``bending`` is the β of the from-scratch inference. With ``refine`` each
    frame is inferred with and without the maximum-likelihood refinement (the
    time is that of the inference with it). ``pixel_origin`` is the coordinate
    of the first pixel's centre in ``q_px`` under the convention of ``K``: 0
    (the convention of ``K``), or 1 for pixels counted from 1 as in MATLAB
    against a 0-based ``K`` (the Kinect paper subset, converted from a .mat
    file: its ground truth reprojects 1.0 px below and left of ``q_px`` in
    every frame, 1.4 px RMS, and 0.15-0.36 px RMS once that is removed;
    ``python benches/kinect_diagnosis.py``).
    """
    if pixel_origin not in (0, 1):
        raise InputError(f"pixel_origin must be 0 or 1, got {pixel_origin!r}")
    data = load_sft_dataset(path)
    scale = _SCALE_TO_M[data["units"]]
    gt = np.transpose(data["P_gt"], (0, 2, 1)) * scale
    t0 = data["template_frame"]
    template = Template(gt[t0], bending=bending)
    tracker = ShapeTracker(template, Camera(data["K"]), init_bending=bending)
    frames: list[FrameReport] = []
    for k in range(len(gt)):
        if k == t0:
            continue
        ids = np.flatnonzero(data["vis"][k])
        pixels = data["q_px"][k].T[ids] - pixel_origin
        start = time.perf_counter()
        result = tracker.initialize_result(pixels, ids, refine=refine)
        ms = (time.perf_counter() - start) * 1e3
        pbd = tracker.initialize_result(pixels, ids, refine=False) if refine else result
        ref = result.refinement
        frames.append(
            SftFrame(
                frame=k,
                rmse_mm=rmse(result.shape, gt[k]) * 1e3,
                iterations=result.iterations,
                ms=ms,
                pbd_rmse_mm=rmse(pbd.shape, gt[k]) * 1e3,
                refined=None if ref is None else ref.converged,
                refine_reason=None if ref is None else ref.reason,
            )
        )
    return SftReport(frames, refine=refine, pixel_origin=pixel_origin)


def eval_tracking(
    *, frames: int = 100, visible: int = 3, sigma_px: float = 0.0, seed: int = 0, max_curvature: float = 8.0
) -> Report:
    """The tracking benchmark: a growing bend, two gripped 2 x 2 patches known, a few random matches.

    The first frame is inferred from scratch with every particle visible;
    each later frame is warm-started from the previous one.
    """
    _check_sequence(frames, seed, max_curvature)
    real("sigma_px", sigma_px, 0.0)
    seq = bend_sequence(frames=frames, max_curvature=max_curvature)
    integer("visible", visible, 0, seq.template.n)
    camera = default_camera()
    noise_within_image(f"sigma_px = {sigma_px:g}", sigma_px, camera.size)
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


# ------------------------------------------------------------------ tracking against the number of matches (Fig. 4)

DEFAULT_MATCH_COUNTS = (1, 2, 3, 5, 10, 20, 40, 80)


@dataclass(frozen=True)
class MatchCountRow:
    """One number of matches: the tracking RMS error and time per frame, over every frame and draw."""

    matches: int
    used_mean: float
    rmse_mm_mean: float
    rmse_mm_std: float
    rmse_mm_max: float
    ms_mean: float
    ms_median: float


@dataclass(frozen=True)
class MatchCountReport:
    """:func:`eval_tracking_matches`: one row per number of matches, plus the sequence's detection statistics."""

    rows: list[MatchCountRow]
    frames: int
    draws: int
    detected_mean: float
    detected_min: int
    detection_error_px_median: float
    render_ms_median: float
    detect_ms_median: float

    def to_dict(self) -> dict[str, object]:
        return {
            "frames": self.frames,
            "draws": self.draws,
            "detected_mean": self.detected_mean,
            "detected_min": self.detected_min,
            "detection_error_px_median": self.detection_error_px_median,
            "render_ms_median": self.render_ms_median,
            "detect_ms_median": self.detect_ms_median,
            "rows": [asdict(r) for r in self.rows],
        }

    def table(self) -> str:
        lines = [f"{'matches':>7}  {'used':>6}  {'RMS mm':>7}  {'std':>6}  {'max':>7}  {'ms mean':>7}  {'ms med':>7}"]
        lines += [
            f"{r.matches:>7}  {r.used_mean:>6.1f}  {r.rmse_mm_mean:>7.3f}  {r.rmse_mm_std:>6.3f}  "
            f"{r.rmse_mm_max:>7.3f}  {r.ms_mean:>7.3f}  {r.ms_median:>7.3f}"
            for r in self.rows
        ]
        lines.append(
            f"{self.frames} frames x {self.draws} draws; markers detected per frame: mean {self.detected_mean:.1f}, "
            f"min {self.detected_min}; centre error median {self.detection_error_px_median:.3f} px; render "
            f"{self.render_ms_median:.1f} ms, detection {self.detect_ms_median:.2f} ms per frame"
        )
        return "\n".join(lines)

    def plot(self, path: str | PathLike[str]) -> Path:
        """Error and time against the number of matches, the paper's Fig. 4 (see eval_plots.plot_match_counts)."""
        from shapeservo.eval_plots import plot_match_counts

        return plot_match_counts(self, Path(path))


def eval_tracking_matches(
    *,
    frames: int = 100,
    counts: tuple[int, ...] | list[int] = DEFAULT_MATCH_COUNTS,
    draws: int = 5,
    seed: int = 0,
    max_curvature: float = 8.0,
    noise_sigma: float = 2.0,
    progress: bool = False,
) -> MatchCountReport:
    """Tracking accuracy and speed against the number of matches on a rendered bend sequence (Fig. 4).

    ``progress``: progress bars (tqdm, on stderr) for the rendering and for the tracking.

    The benchmark sheet of :func:`eval_tracking` (10 x 8 A4, bent from flat to ``max_curvature``) is
    rendered with its printed markers (the two gripped patches hidden by occluders, image noise
    ``noise_sigma`` gray levels); the markers are detected by an :class:`~shapeservo.perception.ArucoMatcher`.
    For every count and draw the first frame is inferred from scratch from all detections, then every
    frame is tracked (warm start) from ``count`` detections drawn at random (all of them when fewer are
    detected) and the two gripped patches' true positions as known points.
    """
    from shapeservo.world import RenderedView

    _check_sequence(frames, seed, max_curvature, min_frames=2)
    real("noise_sigma", noise_sigma, 0.0)
    integer("draws", draws, 1, MAX_FRAMES)
    if isinstance(counts, str | bytes) or not isinstance(counts, Iterable):  # bytes b"\x03" read as [3]
        raise InputError(f"counts must be a list of numbers of matches, got {type(counts).__name__} {counts!r}")
    cs = sorted({integer("a count of matches", c, 1, MAX_FRAMES) for c in counts})
    if not cs:
        raise InputError("counts must list at least one number of matches")
    seq = bend_sequence(frames=frames, max_curvature=max_curvature)
    camera = default_camera()
    view = RenderedView(seq.template, camera, list(seq.patches), reference_shape=seq.shapes[0], noise_sigma=noise_sigma)
    rng = np.random.default_rng(seed)
    from shapeservo._progress import bar as tqdm

    dets, t_render, t_det, det_err = [], [], [], []
    for truth in tqdm(seq.shapes, desc="rendering and detecting", unit="frame", disable=not progress):
        t0 = time.perf_counter()
        img = view.image(truth, rng)
        t1 = time.perf_counter()
        res = view.matcher.match(img)
        t_render.append((t1 - t0) * 1e3)
        t_det.append((time.perf_counter() - t1) * 1e3)
        dets.append((res.ids.astype(np.int64), np.asarray(res.pixels, dtype=np.float64)))
        if res.n_seen:
            det_err.append(np.linalg.norm(res.pixels - camera.project(truth)[res.ids], axis=1))
    known = seq.patches.ravel()
    rows = []
    bar = tqdm(total=len(cs) * draws, desc="tracking", unit="draw", disable=not progress)
    for c in cs:
        rms, ms, used = [], [], []
        for d in range(draws):
            draw_rng = np.random.default_rng([seed, c, d])
            tracker = ShapeTracker(seq.template, camera)
            ids0, px0 = dets[0]
            tracker.initialize(px0, ids0, known_ids=known, known_points=seq.shapes[0][known])
            per = []
            for (ids, px), truth in zip(dets, seq.shapes, strict=True):
                k = min(c, len(ids))
                pick = np.sort(draw_rng.choice(len(ids), size=k, replace=False))
                start = time.perf_counter()
                result = tracker.track(px[pick], ids[pick], known_ids=known, known_points=truth[known])
                ms.append((time.perf_counter() - start) * 1e3)
                per.append(rmse(result.shape, truth) * 1e3)
                used.append(k)
            rms.append(per)
            bar.update()
        r = np.asarray(rms)
        rows.append(
            MatchCountRow(
                matches=c,
                used_mean=float(np.mean(used)),
                rmse_mm_mean=float(r.mean()),
                rmse_mm_std=float(r.mean(axis=1).std()),
                rmse_mm_max=float(r.max()),
                ms_mean=float(np.mean(ms)),
                ms_median=float(np.median(ms)),
            )
        )
    n_det = [len(i) for i, _ in dets]
    bar.close()
    return MatchCountReport(
        rows=rows,
        frames=frames,
        draws=draws,
        detected_mean=float(np.mean(n_det)),
        detected_min=int(np.min(n_det)),
        detection_error_px_median=float(np.median(np.concatenate(det_err))) if det_err else float("nan"),
        render_ms_median=float(np.median(t_render)),
        detect_ms_median=float(np.median(t_det)),
    )


def _check_sequence(frames: int, seed: int, max_curvature: float, *, min_frames: int = 1) -> None:
    """The arguments every synthetic evaluation shares: frames, seed and the final curvature (1/m)."""
    integer("frames", frames, min_frames, MAX_FRAMES)
    integer("seed", seed, 0)
    k = real("curvature", max_curvature)
    from shapeservo.synthetic import A4_WIDTH_M

    one_turn = 2.0 * np.pi / A4_WIDTH_M  # beyond it the rolled sheet passes through itself
    if abs(k) > one_turn:
        raise InputError(
            f"curvature = {k:g} 1/m rolls the {A4_WIDTH_M} m benchmark sheet {abs(k) / one_turn:.3g} times around "
            f"its cylinder, through itself: at most {one_turn:.1f} 1/m in magnitude (one turn)"
        )
