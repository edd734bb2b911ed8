"""What a run records: one :class:`IterationRecord` per loop iteration, and the :class:`ServoResult` built from them."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from shapeservo._validate import FloatArray

__all__ = ["IterationRecord", "ServoResult"]


@dataclass(frozen=True)
class IterationRecord:
    """One loop iteration (lengths in mm, times in ms).

    ``completed``: the command was sent and the world settled (False for the iteration a run stopped
    in: tracking non-finite or an IK failure; then ``servo_error_mm`` repeats the previous value and the
    shapes after the step are absent). ``tracking_lost``: the tracker declared the frame lost
    (:attr:`shapeservo.TrackResult.lost`), so the arms were held where they were and the tracker starts
    again from scratch on the next frame.
    """

    iteration: int
    completed: bool
    tracking_error_mm: float
    servo_error_mm: float
    tracking_ms: float = float("nan")
    control_ms: float = float("nan")
    ik_ms: float = float("nan")
    world_ms: float = float("nan")
    tracking_converged: bool = False
    snapped: bool = False
    detected: int | None = None
    matches: int = 0
    tracking_lost: bool = False  # the tracker's ``lost`` verdict: nothing was commanded on this frame
    world_steps: int = 0
    world_settled: bool = True
    tracked: FloatArray | None = field(default=None, repr=False)
    predicted: FloatArray | None = field(default=None, repr=False)
    true_after: FloatArray | None = field(default=None, repr=False)
    q_after: FloatArray | None = field(default=None, repr=False)

    def summary(self) -> dict[str, Any]:
        """The numbers of this record (no shapes), for result.json."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _SHAPES}
        d["loop_ms"] = self.loop_ms
        return d

    @property
    def loop_ms(self) -> float:
        """Tracking + control + IK (the world excluded)."""
        return self.tracking_ms + self.control_ms + self.ik_ms


_SHAPES = ("tracked", "predicted", "true_after", "q_after")


def _median(v: list[float]) -> float:
    return float(np.median(v)) if v else float("nan")


@dataclass
class ServoResult:
    """Outcome of :func:`~shapeservo.sim.loop.simulate` (lengths in mm, times in ms)."""

    scenario: str
    seed: int
    iterations: int
    converged: bool
    final_max_servo_error_mm: float
    final_max_tracking_error_mm: float
    initial_max_servo_error_mm: float
    desired_max_inference_error_mm: float
    max_servo_error_mm: list[float]
    max_tracking_error_mm: list[float]
    tracking_ms_median: float
    control_ms_median: float
    ik_ms_median: float
    loop_ms_median: float
    relax_ms_median: float
    tracking_diverged: bool = False
    tracking_not_converged: int = 0
    stopped: str | None = None
    message: str = ""
    perception: str = "synthetic"
    detected_per_iteration: list[int] = field(default_factory=list)
    desired_doubtful: bool = False
    initial_doubtful: bool = False
    desired_reprojection_px: float = float("nan")
    desired_alternative_px: float = float("nan")
    desired_branch_swapped: bool = False
    desired_branch_distance_mm: float = float("nan")
    varied: dict[str, Any] | None = None  # what the seed drew ([vary], shapeservo.sim.vary); None: nothing
    overrides: dict[str, Any] = field(default_factory=dict)  # the scenario keys set on top of its file (--set)
    excursions: dict[str, int] | None = None  # predictive: searches, and best plans refused as out of reach
    trajectory: dict[str, FloatArray] = field(default_factory=dict, repr=False)
    records: list[IterationRecord] = field(default_factory=list, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """The JSON-able summary: every field but the trajectory, the records without their shapes."""
        d = {f.name: copy.copy(getattr(self, f.name)) for f in fields(self) if f.name != "trajectory"}
        d["records"] = [r.summary() for r in self.records]
        return d

    @classmethod
    def from_records(
        cls,
        records: list[IterationRecord],
        *,
        scenario: str,
        seed: int,
        perception: str,
        converged: bool,
        initial_error_mm: float,
        desired_inference_error_mm: float,
        trajectory: dict[str, FloatArray],
        tracking_diverged: bool = False,
        stopped: str | None = None,
        message: str = "",
    ) -> ServoResult:
        """Summarises ``records`` (medians over the completed iterations)."""
        done = [r for r in records if r.completed]
        return cls(
            scenario=scenario,
            seed=seed,
            iterations=len(done),
            converged=converged,
            final_max_servo_error_mm=records[-1].servo_error_mm if records else initial_error_mm,
            final_max_tracking_error_mm=records[-1].tracking_error_mm if records else float("nan"),
            initial_max_servo_error_mm=initial_error_mm,
            desired_max_inference_error_mm=desired_inference_error_mm,
            max_servo_error_mm=[r.servo_error_mm for r in records],
            max_tracking_error_mm=[r.tracking_error_mm for r in records],
            tracking_ms_median=_median([r.tracking_ms for r in done]),
            control_ms_median=_median([r.control_ms for r in done]),
            ik_ms_median=_median([r.ik_ms for r in done]),
            loop_ms_median=_median([r.loop_ms for r in done]),
            relax_ms_median=_median([r.world_ms for r in done]),
            tracking_diverged=tracking_diverged,
            tracking_not_converged=sum(not r.tracking_converged for r in records if np.isfinite(r.tracking_error_mm)),
            stopped=stopped,
            message=message,
            perception=perception,
            detected_per_iteration=[r.detected for r in records if r.detected is not None],
            trajectory=trajectory,
            records=records,
        )
