"""Figures of a shape-servoing run (matplotlib, Agg): error curves (Fig. 6) and 3D shapes (Fig. 5 top)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from shapeservo.servo import ServoResult, ServoSetup


def _plt() -> Any:  # the matplotlib.pyplot module, imported on first use
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_errors(result: ServoResult, path: str | Path) -> Path:
    """Max servo error and max tracking error (mm) per iteration."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    k = np.arange(1, len(result.max_servo_error_mm) + 1)
    axes[0].plot(k, result.max_servo_error_mm, color="tab:blue")
    axes[0].set_title("max servo error |x - x_des| (true shapes)")
    kt = np.arange(1, len(result.max_tracking_error_mm) + 1)
    axes[1].plot(kt, result.max_tracking_error_mm, color="tab:orange")
    axes[1].set_title("max tracking error |x_tr - x|")
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.set_ylabel("mm")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{result.scenario} (seed {result.seed}): final servo {result.final_max_servo_error_mm:.2f} mm")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_shapes(result: ServoResult, setup: ServoSetup, path: str | Path) -> Path:
    """3D views of the initial, two intermediate and final true shapes (blue) with the desired one (red)."""
    plt = _plt()
    true = result.trajectory["true"]
    desired = result.trajectory["desired_true"]
    tri = setup.true_template.triangles
    w_from_c = setup.scenario.world_from_camera

    def world(x: np.ndarray) -> np.ndarray:
        return x @ w_from_c[:3, :3].T + w_from_c[:3, 3]

    last = len(true) - 1
    picks = sorted({0, last // 3, (2 * last) // 3, last})
    fig = plt.figure(figsize=(4 * len(picks), 4.6))
    d = world(desired)
    allp = np.concatenate([world(true[i]) for i in picks] + [d])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2 + 1e-3
    for j, i in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), j + 1, projection="3d")
        x = world(true[i])
        ax.plot_trisurf(d[:, 0], d[:, 1], d[:, 2], triangles=tri, color="tab:red", alpha=0.35, edgecolor="none")
        ax.plot_trisurf(
            x[:, 0],
            x[:, 1],
            x[:, 2],
            triangles=tri,
            color="tab:blue",
            alpha=0.6,
            edgecolor="k",
            linewidth=0.2,
        )
        ax.scatter(*x[setup.pinned_ids].T, color="k", s=8)
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        err = float(np.linalg.norm(true[i] - desired, axis=1).max() * 1000)
        ax.set_title(f"iteration {i}: max error {err:.1f} mm", pad=0)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.view_init(elev=20, azim=-70)
    from matplotlib.patches import Patch as Swatch

    handles = [
        Swatch(color="tab:blue", alpha=0.6, label="true current shape"),
        Swatch(color="tab:red", alpha=0.35, label="true desired shape"),
    ]
    fig.legend(handles=handles, loc="upper center", ncol=2, frameon=False)
    fig.suptitle(
        f"{result.scenario} (seed {result.seed}), world frame; gripped particles in black", y=0.995, x=0.02, ha="left"
    )
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)
