"""The robot backend: what the servo loop needs from a robot, whether simulated, local or across the network.

A backend serves one or more named arms. Joint positions are in radians (metres for prismatic
joints), in each arm's joint order (:meth:`RobotBackend.joint_names`). Implementations:
:class:`~shapeservo.cell.sim_robot.SimulatedRobot` (the simulated world's arms, in-process) and
:class:`~shapeservo.cell.link.LinkRobot` (a robot server across the ZeroMQ link, e.g. the reference
:class:`~shapeservo.cell.server.RobotServer` wrapping a simulated robot, or a real controller).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from shapeservo._validate import FloatArray
from shapeservo.errors import SafetyStopError

__all__ = ["MultiRobot", "RobotBackend", "check_target"]


@runtime_checkable
class RobotBackend(Protocol):
    """Read joint positions, command joint targets, stop, report faults."""

    @property
    def arm_names(self) -> tuple[str, ...]:
        """The arms this backend drives, in a fixed order."""
        ...

    def joint_names(self) -> dict[str, tuple[str, ...]]:
        """Each arm's joint names, in the order of its joint vectors."""
        ...

    def read(self) -> dict[str, FloatArray]:
        """The current joint positions of every arm (copies)."""
        ...

    def command(self, q: Mapping[str, FloatArray]) -> None:
        """Moves every named arm to its joint target.

        Raises:
            SafetyStopError: the backend refused the target (stopped, or outside its limits).
            RobotLinkError: a networked backend got no valid reply in time.
        """
        ...

    def stop(self, reason: str) -> None:
        """Stops every arm now (best effort: never raises). Targets are refused until :meth:`resume`."""
        ...

    def resume(self) -> None:
        """Clears a stop so that targets are accepted again (a new session)."""
        ...

    @property
    def stopped(self) -> bool:
        """True after :meth:`stop` (or a watchdog stop) until :meth:`resume`."""
        ...

    def faults(self) -> tuple[str, ...]:
        """The faults reported so far (e.g. why the arms stopped), oldest first."""
        ...


def check_target(
    q: Mapping[str, ArrayLike], nq: Mapping[str, int], lower: Mapping[str, FloatArray], upper: Mapping[str, FloatArray]
) -> dict[str, FloatArray]:
    """Checks a joint target against the arms' names, sizes and position limits; returns float arrays.

    Raises:
        SafetyStopError: an unknown arm, a wrong number of joints, a non-finite value, or a value
            outside the position limits (naming the arm, joint, value and limit).
    """
    out: dict[str, FloatArray] = {}
    for arm, values in q.items():
        if arm not in nq:
            raise SafetyStopError(f"target for unknown arm {arm!r} (arms: {', '.join(nq)})")
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.shape != (nq[arm],):
            raise SafetyStopError(f"target for arm {arm!r} has {v.size} joints, the arm has {nq[arm]}")
        if not np.isfinite(v).all():
            raise SafetyStopError(f"target for arm {arm!r} is not finite: {v.tolist()}")
        bad = np.flatnonzero((v < lower[arm]) | (v > upper[arm]))
        if bad.size:
            j = int(bad[0])
            raise SafetyStopError(
                f"arm {arm!r} joint {j}: target {v[j]:.4f} outside its position limits "
                f"[{lower[arm][j]:.4f}, {upper[arm][j]:.4f}]"
            )
        out[arm] = v
    return out


class MultiRobot:
    """Several backends as one: each arm is driven by the backend that serves it."""

    def __init__(self, backends: list[RobotBackend]) -> None:
        self.backends = backends
        self._owner = {arm: b for b in backends for arm in b.arm_names}

    @property
    def arm_names(self) -> tuple[str, ...]:
        return tuple(self._owner)

    def joint_names(self) -> dict[str, tuple[str, ...]]:
        return {k: v for b in self.backends for k, v in b.joint_names().items()}

    def read(self) -> dict[str, FloatArray]:
        return {k: v for b in self.backends for k, v in b.read().items()}

    def command(self, q: Mapping[str, FloatArray]) -> None:
        unknown = sorted(set(q) - set(self._owner))
        if unknown:
            raise SafetyStopError(f"target for unknown arm(s) {unknown} (arms: {', '.join(self._owner)})")
        for b in self.backends:
            part = {k: v for k, v in q.items() if self._owner.get(k) is b}
            if part:
                b.command(part)

    def stop(self, reason: str) -> None:
        for b in self.backends:
            b.stop(reason)

    def resume(self) -> None:
        for b in self.backends:
            b.resume()

    @property
    def stopped(self) -> bool:
        return any(b.stopped for b in self.backends)

    def faults(self) -> tuple[str, ...]:
        return tuple(f for b in self.backends for f in b.faults())
