"""``sweep.png``: per combination the median max servo error against the iteration with its quartile band,
and the success rates with their 95 % Wilson intervals.

Drawn on a bare ``matplotlib.figure.Figure`` (the Agg canvas, no pyplot), with plain-text log tick
labels (mathtext's parser costs a fifth of a second to build) and margins computed from the label
lengths instead of ``tight_layout`` (which lays every text out once more), no minor ticks on the
log axis: the figure is the one step of a sweep that waits for every run, so it is kept to a
drawing and a PNG (:mod:`~shapeservo.sweep.drawer` says where it is drawn).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from shapeservo._io import atomic_file
from shapeservo._validate import FloatArray
from shapeservo.sweep.summary import Layout, Records, SweepSummary

__all__ = ["Frame", "draw", "error_curves", "plot_sweep"]

_CHAR_IN = 0.058  # the mean width of a 7 pt character (inches), for the margin of the rate panel's labels


def error_curves(runs: Records, label: str) -> FloatArray:
    """(runs, iterations + 1) max servo error (mm), index 0 the initial error; a run that ended early
    (converged or stopped) keeps its last value, so every column counts every run with a result."""
    curves = [
        [d["initial_max_servo_error_mm"], *(np.nan if x is None else x for x in d["max_servo_error_mm"])]
        for _, d in runs[label]
        if "max_servo_error_mm" in d
    ]
    if not curves:
        return np.empty((0, 0))
    n = max(len(c) for c in curves)
    return np.array([c + [c[-1]] * (n - len(c)) for c in curves], dtype=np.float64)


def plot_sweep(summary: SweepSummary, runs: Records, path: Path) -> Path:
    """Writes the two-panel figure atomically to ``path``."""
    return draw(summary, {row.combination: error_curves(runs, row.combination) for row in summary.rows}, path)


class Frame:
    """The figure without its data: size, panels, labels, titles, the rate panel's combinations.

    ``warm=True`` lays it out once (``draw_without_rendering``: the fonts loaded, the text measured,
    the ticks made): a drawing process does that while the runs compute, which takes a fifth off
    what :meth:`finish` then costs (adding the data and writing the PNG, 80 ms of CPU).
    """

    def __init__(self, layout: Layout, *, warm: bool = False) -> None:
        from shapeservo.plots import load_matplotlib

        load_matplotlib()
        from matplotlib.figure import Figure
        from matplotlib.ticker import LogFormatter, NullLocator

        self.layout = layout
        labels = list(layout.labels)
        self.fig = Figure(figsize=(12, 0.9 + max(3.6, 0.35 * len(labels))))
        self.ax_err, self.ax_rate = _axes(self.fig, labels)
        self.ax_err.set(
            xlabel="iteration", ylabel="max servo error (mm)", yscale="log", title="median and quartiles over seeds"
        )
        self.ax_err.yaxis.set_major_formatter(LogFormatter())
        self.ax_err.yaxis.set_minor_locator(NullLocator())  # the grid follows the decades; minor ticks cost a quarter
        self.ax_err.grid(True, alpha=0.3)
        self.ax_rate.set_yticks(np.arange(len(labels)), labels, fontsize=7)
        self.ax_rate.set(xlim=(-2, 102), xlabel="success rate (%) with 95 % Wilson interval", title="converged runs")
        self.ax_rate.invert_yaxis()
        self.ax_rate.grid(True, axis="x", alpha=0.3)
        self.fig.suptitle(f"{layout.scenario}: {layout.seeds} seeds per combination")
        if warm:
            self.fig.draw_without_rendering()

    def finish(self, summary: SweepSummary, error_curves_mm: Mapping[str, FloatArray], path: Path) -> Path:
        """Adds the data (once) and writes the PNG atomically to ``path``."""
        import matplotlib

        rows = summary.rows
        colours = matplotlib.colormaps["viridis"](np.linspace(0.0, 0.9, max(1, len(rows))))
        plotted = 0
        for row, colour in zip(rows, colours, strict=True):
            curves = error_curves_mm[row.combination]
            if curves.size == 0:
                continue
            plotted += 1
            k = np.arange(curves.shape[1])
            q1, med, q3 = np.nanpercentile(curves, [25, 50, 75], axis=0)
            self.ax_err.plot(k, med, color=colour, label=row.combination)
            self.ax_err.fill_between(k, q1, q3, color=colour, alpha=0.2, linewidth=0)
        if plotted and len(rows) <= 12:  # no curve (every run refused or crashed): no legend, and no warning about it
            self.ax_err.legend(fontsize=7, loc="upper right")
        rate = np.array([r.success_rate for r in rows]) * 100
        err = np.array([[r.success_rate - r.success_ci95_low, r.success_ci95_high - r.success_rate] for r in rows]).T
        err = np.maximum(np.nan_to_num(err), 0.0)
        self.ax_rate.errorbar(rate, np.arange(len(rows)), xerr=err * 100, fmt="o", color="tab:blue", capsize=3)
        with atomic_file(path, overwrite=True) as tmp:
            # zlib level 1: the PNG is 15 % larger and encoded in 16 ms instead of 22 (the default, 6)
            self.fig.savefig(tmp, dpi=110, format="png", pil_kwargs={"compress_level": 1})
        return path


def _axes(fig: Any, labels: list[str]) -> tuple[Any, Any]:
    """The two panels side by side, the gap between them wide enough for the rate panel's labels."""
    width, height = fig.get_size_inches()
    left, right, bottom, top = 0.75, 0.2, 0.6, 0.75  # inches: tick labels and axis labels, titles
    gap = 0.35 + _CHAR_IN * max((len(label) for label in labels), default=0)
    panel = (width - left - right - gap) / 2
    rect = [bottom / height, (height - bottom - top) / height]
    ax_err = fig.add_axes([left / width, rect[0], panel / width, rect[1]])
    ax_rate = fig.add_axes([(left + panel + gap) / width, rect[0], panel / width, rect[1]])
    return ax_err, ax_rate


def draw(summary: SweepSummary, error_curves_mm: Mapping[str, FloatArray], path: Path) -> Path:
    """:func:`plot_sweep` from each combination's :func:`error_curves` (what a drawing process is sent)."""
    return Frame(Layout.of(summary)).finish(summary, error_curves_mm, path)
