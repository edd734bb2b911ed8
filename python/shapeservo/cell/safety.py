"""Client-side safety: every joint target is checked before it is sent; a refused one is never sent.

Checks per arm, in this order, each naming the arm, the joint or axis, the value and the limit:

* position limits: ``lower <= q <= upper`` (rad, or m for prismatic joints);
* velocity limits: ``|q_next - q_now| / period_s <= velocity`` (rad/s), the step between two
  commands over the loop period (the loop never runs faster than its period, so the real speed
  is at most this);
* the workspace box: the gripper's position ``world_from_camera @ fk(q_next)`` lies inside the
  arm's axis-aligned box (world frame, m).

Every joint reading the loop uses is checked too (:meth:`GuardedRobot.read`): each arm present with
its joint count, finite, and within its position limits by at most :data:`READ_TOLERANCE`. A reading
outside them means the robot is where no target may put it (a faulty reading, joints in another
order, a model that does not match the robot); the forward kinematics of the gripped patches and the
velocity check would be computed from it (a NaN made the velocity check pass), so the loop stops.

:class:`GuardedRobot` wraps any backend: it checks, then sends (or, in a dry run, only logs), and
keeps a log of every command computed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from shapeservo._validate import FloatArray
from shapeservo.cell.robot import RobotBackend, check_target
from shapeservo.errors import InputError, SafetyStopError

__all__ = ["READ_TOLERANCE", "ArmLimits", "CommandRecord", "GuardedRobot", "WorkspaceBox"]

#: How far (rad, or m for a prismatic joint) a measured joint position may lie beyond its position limit
#: before the loop stops: an arm's controller settles on a target at its limit to within its encoder's
#: resolution and servo error (a Franka Panda: ~1e-4 rad), never a milliradian beyond it.
READ_TOLERANCE = 1e-3


@dataclass(frozen=True)
class ArmLimits:
    """One arm's joint limits: positions (rad) and speeds (rad/s), one value per joint."""

    lower: FloatArray
    upper: FloatArray
    velocity: FloatArray

    def __post_init__(self) -> None:
        n = len(self.lower)
        for name in ("lower", "upper", "velocity"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (n,) or not np.isfinite(v).all():
                raise InputError(f"{name} must hold {n} finite values, got {v.tolist()}")
            object.__setattr__(self, name, v)
        if (self.lower > self.upper).any() or (self.velocity <= 0).any():
            raise InputError("joint limits need lower <= upper and velocity > 0")


@dataclass(frozen=True)
class WorkspaceBox:
    """An axis-aligned box in the world frame (m): where one gripper may go."""

    lower: FloatArray
    upper: FloatArray

    def __post_init__(self) -> None:
        for name in ("lower", "upper"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise InputError(f"workspace box {name} must be 3 finite values (x, y, z in m), got {v.tolist()}")
            object.__setattr__(self, name, v)
        if (self.lower >= self.upper).any():
            raise InputError(f"workspace box needs lower < upper, got {self.lower.tolist()}, {self.upper.tolist()}")

    def violation(self, p_world: FloatArray) -> str | None:
        """None when ``p_world`` is inside; else which axis leaves the box and by how much."""
        for axis, name in enumerate("xyz"):
            lo, hi, v = self.lower[axis], self.upper[axis], p_world[axis]
            if not lo <= v <= hi:
                return f"{name} = {v:.4f} m outside [{lo:.4f}, {hi:.4f}]"
        return None


@dataclass
class CommandRecord:
    """One command the loop computed: the target, whether it was sent, and why not."""

    iteration: int
    q: dict[str, list[float]]
    sent: bool
    refused: str = ""


@dataclass
class GuardedRobot:
    """A backend behind the safety checks; ``dry_run`` computes and logs every command without sending any.

    Args:
        robot: the backend.
        limits: per arm, its joint limits.
        boxes: per arm, its gripper's workspace box.
        world_from_ee: per arm, forward kinematics ``q -> world_from_ee`` (4, 4).
        period_s: the loop period (velocity limits are checked on it).
    """

    robot: RobotBackend
    limits: Mapping[str, ArmLimits]
    boxes: Mapping[str, WorkspaceBox]
    world_from_ee: Mapping[str, Callable[[FloatArray], FloatArray]]
    period_s: float
    dry_run: bool = False
    log: list[CommandRecord] = field(default_factory=list)

    def read(self) -> dict[str, FloatArray]:
        """The backend's joint positions, checked (see the module docs).

        Raises:
            SafetyStopError: an arm missing or with another joint count, a value that is not finite, or one
                beyond a position limit by more than :data:`READ_TOLERANCE` (naming the arm, joint, value
                and limit).
        """
        q = self.robot.read()
        for arm, lim in self.limits.items():
            if arm not in q:
                raise SafetyStopError(f"the robot's reading has no arm {arm!r} (it has {', '.join(q) or 'none'})")
            v = np.asarray(q[arm], dtype=np.float64).reshape(-1)
            if v.shape != lim.lower.shape:
                raise SafetyStopError(f"arm {arm!r}: the robot reported {v.size} joints, the arm has {lim.lower.size}")
            bad = np.flatnonzero(~np.isfinite(v) | (v < lim.lower - READ_TOLERANCE) | (v > lim.upper + READ_TOLERANCE))
            if bad.size:
                j = int(bad[0])
                raise SafetyStopError(
                    f"arm {arm!r} joint {j}: the robot reported {v[j]:.6g}, outside its position limits "
                    f"[{lim.lower[j]:.4f}, {lim.upper[j]:.4f}] (a faulty reading, or an arm model that does not "
                    "match the robot)"
                )
            q[arm] = v
        return q

    def check(self, q_now: Mapping[str, FloatArray], q_next: Mapping[str, FloatArray]) -> None:
        """Raises SafetyStopError naming the first violated limit."""
        lim = self.limits
        target = check_target(
            q_next,
            {k: len(v.lower) for k, v in lim.items()},
            {k: v.lower for k, v in lim.items()},
            {k: v.upper for k, v in lim.items()},
        )
        for arm, q in target.items():
            speed = np.abs(q - q_now[arm]) / self.period_s
            over = np.flatnonzero(speed > lim[arm].velocity)
            if over.size:
                j = int(over[0])
                raise SafetyStopError(
                    f"arm {arm!r} joint {j}: step {q[j] - q_now[arm][j]:+.4f} rad in {self.period_s * 1e3:.0f} ms is "
                    f"{speed[j]:.3f} rad/s > its velocity limit {lim[arm].velocity[j]:.3f} rad/s"
                )
            where = self.boxes[arm].violation(self.world_from_ee[arm](q)[:3, 3])
            if where is not None:
                raise SafetyStopError(f"arm {arm!r}: the gripper would leave its workspace box ({where})")

    def command(self, iteration: int, q_now: Mapping[str, FloatArray], q_next: Mapping[str, FloatArray]) -> None:
        """Checks, then sends (unless a dry run); every command is logged. A refused one is never sent."""
        record = CommandRecord(iteration, {k: np.asarray(v).tolist() for k, v in q_next.items()}, sent=False)
        self.log.append(record)
        try:
            self.check(q_now, q_next)
        except SafetyStopError as exc:
            record.refused = str(exc)
            raise
        if not self.dry_run:
            self.robot.command(q_next)
            record.sent = True
