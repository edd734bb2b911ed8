"""The simulated world of a shape-servoing run: the true object, its quasi-static motion and the camera.

The true object is the template's particle system with its own (true) β. It
moves quasi-statically: after every robot motion the gripped particles are set
from the arms' forward kinematics (and the world-fixed patches stay where they
are) and the object relaxes to equilibrium. The relaxation is the core's own
position-based-dynamics solver (Algorithm 1 without any line of sight): a
:class:`~shapeservo.tracker.ShapeTracker` on the TRUE template, no visible
particles, the patch particles pinned. It iterates
``x̂ = x + (1-μ) v``, deformation constraints (2), pin the patches, until the
RMS of the particle velocities ``v`` falls below ``eps`` (default 1e-8 m per
iteration) or ``max_iters`` (default 5000) is reached. A velocity-free fixed
point of that iteration is a configuration where one more constraint pass no
longer moves any particle: the distance constraints are balanced with the
patches held, i.e. the quasi-static equilibrium of the PBD model. Because the
robots move in small steps and the relaxation starts from the previous
equilibrium, it ends in the equilibrium branch the object is actually on
(a sheet buckled up stays up unless the grippers drive it across).

All positions are in the camera frame, metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shapeservo._validate import FloatArray, IntArray, points
from shapeservo.camera import Camera
from shapeservo.errors import ShapeServoError
from shapeservo.template import Template
from shapeservo.tracker import ShapeTracker

__all__ = ["Observation", "RelaxResult", "World", "rigid_fit"]


@dataclass(frozen=True)
class Observation:
    """One camera frame: pixels (k, 2) of the observed particles ``ids`` (k,)."""

    pixels: FloatArray
    ids: IntArray


@dataclass(frozen=True)
class RelaxResult:
    """Outcome of one quasi-static relaxation: iterations used and final RMS velocity (m)."""

    iterations: int
    residual: float
    converged: bool


def rigid_fit(source: FloatArray, target: FloatArray) -> FloatArray:
    """4x4 rigid transform ``T`` minimising ``sum |T source_i - target_i|^2`` (Kabsch, no scaling)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    h = (source - cs).T @ (target - ct)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = ct - r @ cs
    return t


class World:
    """The true object seen by the camera.

    Args:
        template: the TRUE template (rest shape, mesh and the true β).
        camera: the simulated camera (pinhole with an image size).
        shape: the starting true shape (n, 3), camera frame.
        pinned_ids: all particles held rigidly (robot and world-fixed patches).
        relax_iters, relax_eps: budget and RMS-velocity threshold (m) of the relaxation.
        solver_iters: constraint passes per relaxation iteration.
    """

    def __init__(
        self,
        template: Template,
        camera: Camera,
        shape: object,
        *,
        pinned_ids: Sequence[int] | IntArray,
        relax_iters: int = 5000,
        relax_eps: float = 1e-8,
        solver_iters: int = 2,
    ) -> None:
        if camera.size is None:
            raise ShapeServoError("the simulated camera needs an image size")
        self.template = template
        self.camera = camera
        self.pinned_ids = np.asarray(pinned_ids, dtype=np.int64)
        self._relaxer = ShapeTracker(
            template,
            camera,
            max_iters=int(relax_iters),
            solver_iters=int(solver_iters),
            eps=float(relax_eps),
            damping=0.2,
        )
        self._shape = points("shape", shape, template.n).copy()
        self._relaxer.reset(self._shape)

    @property
    def shape(self) -> FloatArray:
        """The current true shape (n, 3), a copy."""
        return self._shape.copy()

    def relax(self, pinned_points: object) -> RelaxResult:
        """Sets the pinned particles to ``pinned_points`` (in ``pinned_ids`` order) and relaxes to equilibrium."""
        pts = points("pinned_points", pinned_points, len(self.pinned_ids))
        self._relaxer.reset(self._shape)
        res = self._relaxer.track(
            np.empty((0, 2)), np.empty(0, dtype=np.int64), known_ids=self.pinned_ids, known_points=pts
        )
        self._shape = np.array(res.shape, dtype=np.float64)
        return RelaxResult(int(res.iterations), float(res.residual), bool(res.converged))

    def visible_ids(self, shape: FloatArray | None = None) -> IntArray:
        """Particles in front of the camera whose projection falls inside the image."""
        x = self._shape if shape is None else shape
        front = np.flatnonzero(x[:, 2] > 1e-6)
        if front.size == 0:
            return front
        inside = self.camera.in_image(self.camera.project(x[front]))
        return front[inside]

    def observe(
        self, rng: np.random.Generator, *, count: int, sigma_px: float, shape: FloatArray | None = None
    ) -> Observation:
        """Projections of ``count`` random visible particles (fewer if fewer are visible) with noise σ (px).

        Particles behind the camera or outside the image are never observed; a
        noisy pixel that falls outside the image is dropped too.
        """
        x = self._shape if shape is None else shape
        vis = self.visible_ids(x)
        k = min(int(count), len(vis))
        ids = np.sort(rng.choice(vis, size=k, replace=False)) if k else np.zeros(0, dtype=np.int64)
        px = self.camera.project(x[ids]) if k else np.empty((0, 2))
        if sigma_px > 0 and k:
            px = px + rng.normal(0.0, sigma_px, px.shape)
        keep = self.camera.in_image(px) if k else np.zeros(0, dtype=bool)
        return Observation(np.ascontiguousarray(px[keep]), ids[keep].astype(np.int64))
