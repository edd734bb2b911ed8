"""The servo loop: one step (track -> control -> IK -> command) and the simulated run around it.

:class:`ServoStep` is what a real cell runs as well: from the camera's matches and the current joint
angles it tracks the shape (Algorithm 1, warm start, the held particles known from the forward
kinematics), takes one control step and solves the IK of every arm for the next joint angles.
:func:`simulate` wires a scenario's world, perception, tracker and controller around it, records one
:class:`~shapeservo.sim.records.IterationRecord` per iteration, and builds the
:class:`~shapeservo.sim.records.ServoResult`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from shapeservo._validate import FloatArray
from shapeservo.control import ControlStep
from shapeservo.errors import TrackingDivergedError
from shapeservo.quality import loss_reason
from shapeservo.robots import Arm
from shapeservo.sim.perception import Observation
from shapeservo.sim.setup import IK_TOL_M, IK_TOL_RAD, ServoSetup
from shapeservo.tracker import ShapeTracker

__all__ = ["ArmsReach", "Controller", "ServoStep", "StepOutcome", "max_dist_mm"]


class Controller(Protocol):
    """A shape controller: the next gripper poses from the tracked and desired shapes."""

    def step(self, tracked: ArrayLike, desired: ArrayLike, camera_from_ee: ArrayLike) -> ControlStep: ...


@dataclass(frozen=True)
class StepOutcome:
    """One :class:`ServoStep`: the tracked shape, the control step, the next joint angles (None: stop).

    ``failure``: None, ``"tracking_diverged"`` (no finite shape) or ``"ik"`` (an arm cannot reach its next
    pose); ``message`` says more. Times in ms.
    """

    tracked: FloatArray
    control: ControlStep | None
    q_next: list[FloatArray] | None
    tracking_converged: bool
    tracking_ms: float
    control_ms: float = 0.0
    ik_ms: float = 0.0
    failure: str | None = None
    message: str = ""
    tracking_lost: bool = False  # the tracker's ``lost`` verdict on this frame (TrackResult.lost)
    lost_reason: str | None = None  # why it was lost (shapeservo.quality.loss_reason), None when not


class ArmsReach:
    """Whether the arms can follow a path of gripper poses from their joint angles ``qs``: the inverse
    kinematics of every waypoint from the last one's solution, as :class:`ServoStep` will solve them
    (the same tolerances). A :class:`~shapeservo.predictive.PredictiveController`'s ``feasible``;
    :class:`ServoStep` sets ``qs`` before each control step (None before the first: every path passes)."""

    def __init__(self, arms: list[Arm]) -> None:
        self.arms = arms
        self.qs: list[FloatArray] | None = None

    def __call__(self, path: list[FloatArray]) -> bool:
        if self.qs is None:
            return True
        qs = list(self.qs)
        for poses in path:
            for i, arm in enumerate(self.arms):
                res = arm.ik(poses[i], qs[i], tol_m=IK_TOL_M, tol_rad=IK_TOL_RAD)
                if not res.success:
                    return False
                qs[i] = res.q
        return True


class ServoStep:
    """track -> control -> IK of every arm, from one frame's matches and the current joint angles."""

    def __init__(
        self, setup: ServoSetup, *, tracker: ShapeTracker, controller: Controller, desired: FloatArray
    ) -> None:
        self.setup = setup
        self.tracker = tracker
        self.controller = controller
        self.desired = desired
        self._pinned = setup.pinned_ids

    def __call__(self, obs: Observation, qs: list[FloatArray], *, iteration: int = 0) -> StepOutcome:
        st = self.setup
        t0 = time.perf_counter()
        try:
            tr = self.tracker.track(obs.pixels, obs.ids, known_ids=self._pinned, known_points=st.known_points(qs))
        except TrackingDivergedError as exc:
            nan = np.full((st.true_template.n, 3), np.nan)
            return StepOutcome(nan, None, None, False, _ms(t0), failure="tracking_diverged", message=str(exc))
        shape = np.asarray(tr.shape)
        t1 = time.perf_counter()
        if not np.isfinite(shape).all():
            return StepOutcome(shape, None, None, tr.converged, _ms(t0), failure="tracking_diverged")
        reach = getattr(self.controller, "feasible", None)
        if isinstance(reach, ArmsReach):
            reach.qs = qs
        ctrl = self.controller.step(shape, self.desired, st.camera_from_ee(qs))
        t2 = time.perf_counter()
        new_qs = []
        for i, arm in enumerate(st.arms):
            res = arm.ik(ctrl.camera_from_next[i], qs[i], tol_m=IK_TOL_M, tol_rad=IK_TOL_RAD)
            if not res.success:
                msg = (
                    f"iteration {iteration}: arm {arm.name!r} cannot reach its next pose ({res.reason}; residual "
                    f"{res.position_error_m * 1000:.2f} mm, {np.degrees(res.rotation_error_rad):.3f} deg)"
                )
                return StepOutcome(shape, ctrl, None, tr.converged, _ms(t0, t1), _ms(t1, t2), _ms(t2), "ik", msg)
            new_qs.append(res.q)
        lost = bool(tr.lost)
        reason = loss_reason(tr.quality, self.tracker.loss) if lost else None
        return StepOutcome(
            shape, ctrl, new_qs, tr.converged, _ms(t0, t1), _ms(t1, t2), _ms(t2), tracking_lost=lost, lost_reason=reason
        )


def _ms(t0: float, t1: float | None = None) -> float:
    return ((time.perf_counter() if t1 is None else t1) - t0) * 1e3


def max_dist_mm(a: FloatArray, b: FloatArray) -> float:
    """The largest particle distance between two shapes, mm."""
    return float(np.linalg.norm(a - b, axis=1).max() * 1000.0)
