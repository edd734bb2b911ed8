"""Figures of the evaluations: eval-sft per frame, eval-tracking against the number of matches (Fig. 4)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from shapeservo._io import atomic_file
from shapeservo.plots import COLUMN_IN, _plt, colour, figure_path, paper_style

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from shapeservo.evaluation import MatchCountReport, Report

__all__ = ["plot_match_counts", "plot_sft_frames"]


def plot_sft_frames(report: Report, path: str | Path, *, title: str = "", overwrite: bool = True) -> Path:
    """Per frame: the RMSE against the ground truth (mm, the mean dashed) and the inference time (ms)."""
    plt = _plt()
    frames = np.array([f.frame for f in report.frames])
    rmse = np.array([f.rmse_mm for f in report.frames])
    ms = np.array([f.ms for f in report.frames])
    with plt.rc_context(paper_style()):
        fig, (a, b) = plt.subplots(2, 1, figsize=(COLUMN_IN, 3.2), sharex=True, height_ratios=(3, 2))
        a.bar(frames, rmse, color=colour("tracked"), width=0.7, label="RMSE per frame")
        a.axhline(report.mean_rmse_mm, color="0.2", linestyle="--", label=f"mean {report.mean_rmse_mm:.2f} mm")
        a.set_ylabel("RMSE (mm)")
        a.set_ylim(0, rmse.max() * 1.45)  # room for the legend above the bars
        a.legend(loc="upper left", ncol=2)
        if title:
            a.set_title(title, loc="left")
        b.plot(frames, ms, marker="o", markersize=3, color=colour("true"), label="from-scratch inference")
        b.axhline(report.median_ms, color="0.2", linestyle=":", label=f"median {report.median_ms:.2f} ms")
        b.set_ylabel("time (ms)")
        b.set_ylim(0, max(ms.max(), 1e-3) * 1.6)
        b.legend(loc="upper left", ncol=2)
        b.set_xlabel("frame")
        b.set_xticks(frames)
        return _save(fig, path, overwrite=overwrite)


def plot_match_counts(report: MatchCountReport, path: str | Path, *, overwrite: bool = True) -> Path:
    """Tracking RMS error (mean ± 1 std, max) and time per frame against the number of matches (Fig. 4).

    The x axis is labelled with the requested match counts; where fewer markers were detected than
    requested, the point sits at the number actually used (mean over frames and draws).
    """
    plt = _plt()
    used = np.array([r.used_mean for r in report.rows])
    with plt.rc_context(paper_style()):
        fig, (a, b) = plt.subplots(2, 1, figsize=(COLUMN_IN, 3.6), sharex=True)
        err = np.array([r.rmse_mm_mean for r in report.rows])
        std = np.array([r.rmse_mm_std for r in report.rows])
        a.errorbar(
            used, err, yerr=std, marker="o", markersize=3, capsize=2, color=colour("tracked"), label="mean ± 1 std"
        )
        a.plot(used, [r.rmse_mm_max for r in report.rows], "v--", markersize=3, color="0.4", label="worst frame")
        a.set_ylabel("RMS error (mm)")
        a.legend(loc="lower left")
        a.set_title(f"{report.frames} frames x {report.draws} draws per count", loc="left")
        b.plot(used, [r.ms_mean for r in report.rows], "o-", markersize=3, color=colour("true"), label="mean")
        b.plot(used, [r.ms_median for r in report.rows], "s--", markersize=3, color=colour("predicted"), label="median")
        b.set_ylabel("time per frame (ms)")
        b.set_ylim(bottom=0)
        b.legend(loc="upper left")
        b.set_xscale("log")
        b.set_xticks(used, [str(r.matches) for r in report.rows])
        b.minorticks_off()
        b.set_xlabel("number of matches per frame")
        return _save(fig, path, overwrite=overwrite)


def _save(fig: Figure, path: str | Path, *, overwrite: bool) -> Path:
    try:
        with atomic_file(figure_path(path), overwrite=overwrite) as tmp:
            fig.savefig(tmp)
    finally:
        _plt().close(fig)  # a refused path left the figure open in pyplot
    return Path(path)
