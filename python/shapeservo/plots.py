"""Figures of a shape-servoing run, printed like a paper's (the seed paper's Figs. 5-6).

One column wide (3.5 in) unless a figure needs the page (7.2 in), 8 pt type, units on every axis,
legends that name every colour and line, integer iteration ticks starting at iteration 0.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from shapeservo._io import as_path
from shapeservo.errors import InputError
from shapeservo.viz.style import COLOURS

if TYPE_CHECKING:
    from shapeservo.servo import ServoResult, ServoSetup

__all__ = ["COLUMN_IN", "PAGE_IN", "first_snap", "paper_style", "plot_errors", "plot_shapes"]

COLUMN_IN = 3.5
_FLOOR_MM = 1e-4
PAGE_IN = 7.2


#: The matplotlib modules every figure here needs, imported together by :func:`load_matplotlib`.
_MATPLOTLIB = ("matplotlib", "matplotlib.backend_bases", "matplotlib.figure", "matplotlib.backends.backend_agg")


def load_matplotlib() -> None:
    """Imports matplotlib's core (:data:`_MATPLOTLIB`) once. An import that Ctrl-C interrupts leaves no
    half-initialised matplotlib module behind: those it left made every later figure in the process fail
    ("module 'matplotlib' has no attribute 'get_data_path'", and a sweep without its sweep.png)."""
    if all(name in sys.modules for name in _MATPLOTLIB):
        return
    before = set(sys.modules)
    try:
        for name in _MATPLOTLIB:
            importlib.import_module(name)
    except BaseException:
        for name in set(sys.modules) - before:
            if name.partition(".")[0] in ("matplotlib", "mpl_toolkits"):
                del sys.modules[name]
        raise


def _plt() -> Any:  # the matplotlib.pyplot module, imported on first use
    load_matplotlib()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_path(path: object) -> Path:
    """``path`` as a Path whose suffix names a format matplotlib writes; an :class:`InputError` otherwise
    (matplotlib's own was "Format '' is not supported", naming a temporary file)."""
    load_matplotlib()
    from matplotlib.backend_bases import FigureCanvasBase

    p = as_path(path, "figure file")
    formats = FigureCanvasBase.get_supported_filetypes()
    if p.suffix.lower().lstrip(".") not in formats:
        listed = ", ".join(f".{f}" for f in sorted(formats))
        raise InputError(f"figure file {str(p)!r}: give a name ending in an image format ({listed})")
    return p


def paper_style() -> dict[str, Any]:
    """matplotlib rc settings for column-width figures (use with ``plt.rc_context``)."""
    return {
        "font.size": 8,
        "axes.titlesize": 8,
        "axes.labelsize": 8,
        "legend.fontsize": 7,
        "xtick.labelsize": 7,
        "ytick.labelsize": 7,
        "lines.linewidth": 1.2,
        "axes.grid": True,
        "grid.alpha": 0.3,
        "savefig.dpi": 300,
        "savefig.bbox": "tight",
    }


def colour(name: str) -> tuple[float, float, float]:
    """A :data:`~shapeservo.viz.style.COLOURS` entry as a matplotlib colour: the figures, the videos and the
    recordings use the same colour for the same thing."""
    r, g, b = COLOURS[name]
    return (r / 255, g / 255, b / 255)


def first_snap(result: ServoResult, eps_c_m: float) -> int | None:
    """The first iteration where the controller's prediction snapped to the goal (x^pred = x^des); None if it
    never did. From the run's records when it has them (the controller's own flag: the predictive
    controller never snaps); else the iteration whose tracked shape first came within ``eps_c`` (RMS)
    of the inferred desired one, Algorithm 2's test."""
    records = getattr(result, "records", None)
    if records:
        return next((r.iteration for r in records if r.snapped), None)
    tracked = result.trajectory.get("tracked")
    desired = result.trajectory.get("desired_inferred")
    if tracked is None or desired is None or not len(tracked):
        return None
    rms = np.sqrt(np.mean(np.sum((tracked - desired) ** 2, axis=2), axis=1))  # as the core: RMS over particles
    hits = np.flatnonzero(rms < eps_c_m)
    return int(hits[0]) if hits.size else None


def plot_errors(
    result: ServoResult, path: str | Path, *, tolerance_mm: float | None = None, snap: int | None = None
) -> Path:
    """Max servo error and max tracking error (mm, log scale) per iteration; the detected markers in images mode.

    Iteration 0 is the start (the servo error of the initial shape); the servo error at iteration k is
    measured after the k-th step, the tracking error is that of the shape tracked at the k-th step.
    """
    path = figure_path(path)
    plt = _plt()
    images = bool(result.detected_per_iteration)
    with plt.rc_context(paper_style()):
        fig, axes = plt.subplots(3 if images else 2, 1, figsize=(COLUMN_IN, 4.6 if images else 3.4), sharex=True)
        # log scale: an exact 0 (the world's equations match the model's once the snap took over) drawn at 1e-4 mm
        servo = np.maximum([result.initial_max_servo_error_mm, *result.max_servo_error_mm], _FLOOR_MM)
        _servo_panel(axes[0], servo, result, tolerance_mm, snap)
        track = np.array(result.max_tracking_error_mm)
        axes[1].semilogy(np.arange(len(track)), track, color=colour("tracked"), label="max |x_tr - x|")
        axes[1].set_ylabel("tracking error (mm)")
        axes[1].legend(loc="upper right")
        if images:
            det = np.array(result.detected_per_iteration)
            axes[2].plot(np.arange(len(det)), det, color=colour("detected"), drawstyle="steps-mid")
            axes[2].set_ylabel("markers detected")
            axes[2].set_ylim(0, max(det.max(), 1) * 1.1)
        axes[-1].set_xlabel("iteration")
        axes[-1].xaxis.set_major_locator(plt.MaxNLocator(integer=True))
        axes[-1].set_xlim(0, max(len(servo) - 1, 1) + 0.5)
        axes[0].set_title(f"{result.scenario}, seed {result.seed}", loc="left")
        fig.savefig(path)
        plt.close(fig)
    return Path(path)


def _servo_panel(ax: Any, servo: np.ndarray, result: ServoResult, tolerance_mm: float | None, snap: int | None) -> None:
    k = np.arange(len(servo))
    ax.semilogy(k, servo, color=colour("true"), label="max |x - x_des|")
    if tolerance_mm is not None:
        ax.axhline(tolerance_mm, color="0.35", linestyle="--", linewidth=0.9, label=f"tolerance {tolerance_mm:g} mm")
    if snap is not None:
        ax.axvline(snap + 1, color=colour("predicted"), linestyle=":", linewidth=1.0, label="ε_c snap: x_pred = x_des")
    if result.converged:
        ax.plot(k[-1], servo[-1], marker="*", markersize=9, color=colour("predicted"), linestyle="none")
        ax.annotate(
            f"converged at {k[-1]}\n{servo[-1]:.3f} mm",
            (k[-1], servo[-1]),
            textcoords="offset points",
            xytext=(-6, 8),
            ha="right",
            fontsize=7,
        )
    else:
        ax.plot(k[-1], servo[-1], marker="X", markersize=8, color=colour("desired"), linestyle="none")
        ax.text(
            0.98,
            0.5,
            f"NOT converged\nfinal {servo[-1]:.2f} mm",
            transform=ax.transAxes,
            ha="right",
            va="center",
            color=colour("desired"),
            fontweight="bold",
            bbox={"facecolor": "white", "edgecolor": colour("desired"), "boxstyle": "round,pad=0.3"},
        )
    ax.set_ylabel("servo error (mm)")
    ax.legend(loc="lower left")


def plot_shapes(result: ServoResult, setup: ServoSetup, path: str | Path) -> Path:
    """3D views (world frame, mm) at the start, two intermediate iterations and the end: the true current
    shape, the tracked shape (the loop's belief) and the true desired shape."""
    path = figure_path(path)
    plt = _plt()
    true = result.trajectory["true"]
    tracked = result.trajectory["tracked"]
    desired = result.trajectory["desired_true"]
    tri = setup.true_template.triangles
    w_from_c = setup.scenario.world_from_camera

    def world_mm(x: np.ndarray) -> np.ndarray:
        mm: np.ndarray = (x @ w_from_c[:3, :3].T + w_from_c[:3, 3]) * 1e3
        return mm

    last = len(true) - 1
    picks = sorted({0, last // 3, (2 * last) // 3, last})
    d = world_mm(desired)
    allp = np.concatenate([world_mm(true[i]) for i in picks] + [d])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2 + 1.0
    with plt.rc_context({**paper_style(), "axes.grid": False}):
        fig = plt.figure(figsize=(PAGE_IN, 2.3))
        for j, i in enumerate(picks):
            ax = fig.add_subplot(1, len(picks), j + 1, projection="3d")
            x = world_mm(true[i])
            ax.plot_trisurf(*d.T, triangles=tri, color=colour("desired"), alpha=0.3, edgecolor="none")
            ax.plot_trisurf(*x.T, triangles=tri, color=colour("true"), alpha=0.55, edgecolor="k", linewidth=0.15)
            # the shape tracked at step i (the loop's belief about true[i]); none after the last step
            if i < len(tracked) and np.isfinite(tracked[i]).all():
                ax.plot_trisurf(
                    *world_mm(tracked[i]).T, triangles=tri, color="none", edgecolor=colour("tracked"), linewidth=0.4
                )
            ax.scatter(*x[setup.pinned_ids].T, color="k", s=4)
            for setter, ci in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), c, strict=True):
                setter(ci - r, ci + r)
            err = float(np.linalg.norm(true[i] - desired, axis=1).max() * 1000)
            ax.set_title(f"iteration {i}: {err:.1f} mm", pad=-2)
            ax.set_xlabel("x (mm)", labelpad=-8)
            ax.set_ylabel("y (mm)", labelpad=-8)
            ax.set_zlabel("z (mm)", labelpad=-8)
            ax.tick_params(pad=-3, labelsize=5)
            ax.view_init(elev=20, azim=-70)
        _shape_legend(fig)
        fig.savefig(path)
        plt.close(fig)
    return Path(path)


def _shape_legend(fig: Any) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch as Swatch

    handles = [
        Swatch(color=colour("true"), alpha=0.55, label="true current shape"),
        Line2D([], [], color=colour("tracked"), label="tracked shape (wireframe)"),
        Swatch(color=colour("desired"), alpha=0.3, label="true desired shape"),
        Line2D([], [], color="k", marker="o", markersize=2, linestyle="none", label="gripped particles"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=4, frameon=False, bbox_to_anchor=(0.5, 0.0))
    fig.subplots_adjust(bottom=0.12)
