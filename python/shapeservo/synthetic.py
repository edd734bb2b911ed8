"""Synthetic scenes: sheets bent isometrically around cylinders, seen by a pinhole camera."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from shapeservo._validate import FloatArray, IntArray, choice, float_array, integer, points, real
from shapeservo.camera import Camera
from shapeservo.template import Template

#: The A4 sheet's sides, m (x: the side the benchmark's cylinder bends).
A4_WIDTH_M, A4_HEIGHT_M = 0.297, 0.210


def a4_sheet(*, rows: int = 8, cols: int = 10, bending: float = 1.0) -> Template:
    """The paper's A4 sheet (0.297 x 0.210 m) as a rows x cols grid (default 10 x 8 = 80 particles)."""
    return Template.grid(rows, cols, A4_WIDTH_M, A4_HEIGHT_M, bending=bending)


def default_camera() -> Camera:
    """640 x 480 pinhole camera, f = 600 px, principal point at the centre."""
    return Camera.pinhole(600.0, 640, 480)


def cylinder_bend(rest: ArrayLike, curvature: float, *, depth: float = 0.5) -> FloatArray:
    """Rolls a flat rest shape (z = 0) around an axis parallel to y: an exact isometry.

    ``curvature`` is 1/radius in 1/m (0: flat; > 0 bends the sheet's x-ends away
    from the camera); the result is moved ``depth`` metres along the optical axis.
    """
    p = points("rest", rest)
    x, y = p[:, 0], p[:, 1]
    if abs(curvature) < 1e-12:
        bent = np.column_stack([x, y, np.zeros_like(x)])
    else:
        r = 1.0 / curvature
        bent = np.column_stack([r * np.sin(x / r), y, r * (1.0 - np.cos(x / r))])
    bent[:, 2] += depth
    return bent


def observe(
    camera: Camera, shape: FloatArray, ids: IntArray, *, sigma_px: float, rng: np.random.Generator
) -> FloatArray:
    """Pixels of the given particles with Gaussian noise of sigma_px."""
    px = camera.project(shape[ids])
    return px + rng.normal(0.0, sigma_px, px.shape) if sigma_px > 0 else px


def with_random_matches(
    pixels: FloatArray, *, fraction: float, size: tuple[int, int], rng: np.random.Generator
) -> FloatArray:
    """A copy of ``pixels`` with ``fraction`` of the rows (rounded) replaced by uniform random pixels.

    ``size`` is the image's (width, height); the wrong matches of the outlier tests.
    """
    px = float_array("pixels", pixels, (None, 2))
    count = round(real("fraction", fraction, 0.0, 1.0) * len(px))
    bad = rng.choice(len(px), size=count, replace=False)
    out: FloatArray = px.copy()
    out[bad] = rng.uniform([0, 0], size, size=(count, 2))
    return out


def grid_patch(rows: int, cols: int, *, side: str, size: int = 2) -> IntArray:
    """Ids of a size x size block at the middle of the left or right edge of a rows x cols grid.

    ``side`` is "left" or "right"; ``size`` is at most ``rows`` and ``cols`` (InputError otherwise).
    """
    choice("side", side, ("left", "right"))
    rows, cols = integer("rows", rows, 1), integer("cols", cols, 1)
    size = integer("size", size, 1, min(rows, cols))
    r0 = (rows - size) // 2
    c0 = 0 if side == "left" else cols - size
    return np.array([(r0 + r) * cols + c0 + c for r in range(size) for c in range(size)], dtype=np.int64)


@dataclass(frozen=True)
class BendSequence:
    """A sheet whose bend grows frame by frame, held by two gripped 2 x 2 patches.

    Attributes:
        template: the sheet's template.
        shapes: true shapes (frames, n, 3).
        curvatures: the bend of each frame, 1/m.
        patches: ids of the two gripped patches (2, 4).
    """

    template: Template
    shapes: FloatArray
    curvatures: FloatArray
    patches: IntArray


def bend_sequence(
    *, frames: int = 100, max_curvature: float = 8.0, rows: int = 8, cols: int = 10, depth: float = 0.5
) -> BendSequence:
    """The tracking benchmark: the A4 sheet bent from flat to ``max_curvature`` over ``frames`` frames."""
    template = a4_sheet(rows=rows, cols=cols)
    curvatures = np.linspace(0.0, max_curvature, frames)
    shapes = np.stack([cylinder_bend(template.rest, k, depth=depth) for k in curvatures])
    patches = np.stack([grid_patch(rows, cols, side="left"), grid_patch(rows, cols, side="right")])
    return BendSequence(template, shapes, curvatures, patches)


def rmse(a: ArrayLike, b: ArrayLike) -> float:
    """Root mean square of the particle distances between two shapes, metres."""
    pa, pb = points("a", a), points("b", b)
    return float(np.sqrt(np.mean(np.sum((pa - pb) ** 2, axis=1))))
