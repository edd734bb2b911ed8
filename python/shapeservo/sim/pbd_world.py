"""The PBD world: the true object is the template's own particle system with the true β.

It moves quasi-statically: after every robot motion the gripped particles are set
from the arms' forward kinematics (the world-fixed patches stay where they are)
and the object relaxes to equilibrium. The relaxation is the core's own
position-based-dynamics solver (Algorithm 1 without any line of sight): a
:class:`~shapeservo.tracker.ShapeTracker` on the TRUE template, no visible
particles, the patch particles pinned. It iterates ``x̂ = x + (1-μ) v``,
deformation constraints (2), pin the patches, until the RMS of the particle
velocities ``v`` falls below ``relax_eps`` (default 1e-8 m per iteration) or
``relax_iters`` (default 5000) is reached. A velocity-free fixed point of that
iteration is a configuration where one more constraint pass no longer moves any
particle: the distance constraints are balanced with the patches held, i.e. the
quasi-static equilibrium of the PBD model. Because the robots move in small steps
and the relaxation starts from the previous equilibrium, it ends in the
equilibrium branch the object is actually on (a sheet buckled up stays up unless
the grippers drive it across).

This world runs the model's own equations (only β differs from the tracker's and
the controller's template), so agreement with it proves consistency, not validity.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from shapeservo._validate import FloatArray, IntArray, points
from shapeservo.errors import InputError, WorldError
from shapeservo.sim.world import SettleInfo
from shapeservo.tracker import ShapeTracker

if TYPE_CHECKING:
    from shapeservo.camera import Camera
    from shapeservo.template import Template

__all__ = ["PbdWorld"]

_DAMPING = 0.2  # μ of the relaxation


class PbdWorld:
    """The PBD world (see the module docstring); the arguments are those of :func:`~shapeservo.sim.make_world`.

    ``config`` needs ``relax_iters``, ``relax_eps`` (m) and ``solver_iters``.
    """

    def __init__(
        self,
        *,
        template: Template,
        camera: Camera,
        camera_from_world: FloatArray,
        start_shape: FloatArray,
        pinned_ids: Sequence[int] | IntArray,
        patch_groups: Sequence[IntArray] = (),
        config: Any,
    ) -> None:
        if camera.size is None:
            raise InputError("the simulated camera needs an image size")
        self.template = template
        self.camera = camera
        self.pinned_ids = np.asarray(pinned_ids, dtype=np.int64)
        self._relaxer = ShapeTracker(
            template,
            camera,
            max_iters=int(config.relax_iters),
            solver_iters=int(config.solver_iters),
            eps=float(config.relax_eps),
            damping=_DAMPING,
        )
        self._shape = points("start_shape", start_shape, template.n).copy()

    @property
    def shape(self) -> FloatArray:
        """The current true shape (n, 3), a copy."""
        out: FloatArray = self._shape.copy()
        return out

    def settle(self, known_points: FloatArray) -> SettleInfo:
        """Sets the pinned particles to ``known_points`` (``pinned_ids`` order) and relaxes to equilibrium."""
        t0 = time.perf_counter()
        pts = points("known_points", known_points, len(self.pinned_ids))
        self._relaxer.reset(self._shape)
        res = self._relaxer.track(
            np.empty((0, 2)), np.empty(0, dtype=np.int64), known_ids=self.pinned_ids, known_points=pts
        )
        shape = np.array(res.shape, dtype=np.float64)
        if not np.isfinite(shape).all():
            raise WorldError("the PBD world blew up: non-finite particle positions after relaxation")
        self._shape = shape
        return SettleInfo(int(res.iterations), 0.0, bool(res.converged), (time.perf_counter() - t0) * 1e3)

    @classmethod
    def equilibrium(
        cls,
        *,
        template: Template,
        camera: Camera,
        camera_from_world: FloatArray,
        start_shape: FloatArray,
        pinned_ids: IntArray,
        patch_groups: Sequence[IntArray] = (),
        known_points: FloatArray,
        config: Any,
    ) -> FloatArray:
        """The rest shape with the pins at ``known_points``: 50x the relaxation budget, ε ≤ 1e-10 m."""
        from types import SimpleNamespace

        tight = SimpleNamespace(
            relax_iters=50 * int(config.relax_iters),
            relax_eps=min(float(config.relax_eps), 1e-10),
            solver_iters=int(config.solver_iters),
        )
        world = cls(
            template=template,
            camera=camera,
            camera_from_world=camera_from_world,
            start_shape=start_shape,
            pinned_ids=pinned_ids,
            patch_groups=patch_groups,
            config=tight,
        )
        world.settle(known_points)
        return world.shape
