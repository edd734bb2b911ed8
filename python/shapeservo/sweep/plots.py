"""``sweep.png``: per combination the median max servo error against the iteration with its quartile band,
and the success rates with their 95 % Wilson intervals."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shapeservo._io import atomic_file
from shapeservo._validate import FloatArray
from shapeservo.plots import _plt
from shapeservo.sweep.summary import Records, SweepSummary

__all__ = ["error_curves", "plot_sweep"]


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
    plt = _plt()
    rows = summary.rows
    fig, (ax_err, ax_rate) = plt.subplots(1, 2, figsize=(12, 0.9 + max(3.6, 0.35 * len(rows))))
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, max(1, len(rows))))
    for row, colour in zip(rows, colours, strict=True):
        curves = error_curves(runs, row.combination)
        if curves.size == 0:
            continue
        k = np.arange(curves.shape[1])
        q1, med, q3 = np.nanpercentile(curves, [25, 50, 75], axis=0)
        ax_err.plot(k, med, color=colour, label=row.combination)
        ax_err.fill_between(k, q1, q3, color=colour, alpha=0.2, linewidth=0)
    ax_err.set(xlabel="iteration", ylabel="max servo error (mm)", yscale="log", title="median and quartiles over seeds")
    ax_err.grid(True, alpha=0.3)
    if len(rows) <= 12:
        ax_err.legend(fontsize=7)
    y = np.arange(len(rows))
    rate = np.array([r.success_rate for r in rows]) * 100
    err = np.array([[r.success_rate - r.success_ci95_low, r.success_ci95_high - r.success_rate] for r in rows]).T
    err = np.maximum(np.nan_to_num(err), 0.0)
    ax_rate.errorbar(rate, y, xerr=err * 100, fmt="o", color="tab:blue", capsize=3)
    ax_rate.set_yticks(y, [r.combination for r in rows], fontsize=7)
    ax_rate.set(xlim=(-2, 102), xlabel="success rate (%) with 95 % Wilson interval", title="converged runs")
    ax_rate.invert_yaxis()
    ax_rate.grid(True, axis="x", alpha=0.3)
    fig.suptitle(f"{summary.scenario}: {len(summary.seeds)} seeds per combination")
    fig.tight_layout()
    with atomic_file(path, overwrite=True) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
