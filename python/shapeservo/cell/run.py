"""The servo loop of a cell: camera frame -> :class:`~shapeservo.sim.loop.ServoStep` -> safety checks -> robots.

The step (track, control, IK) is the one ``simulate`` runs; around it, each iteration at the loop
rate reads a frame (later than ``camera.frame_timeout_s``: stop), reads the joint positions over
the links (no reply within ``deadline_s``: stop), and sends the next joint targets through the
:class:`~shapeservo.cell.safety.GuardedRobot` (a target beyond a limit is never sent: stop). Any
stop, an IK failure, a diverged tracker, more than ``max_lost_frames`` lost frames in a row, or Ctrl-C
tells every robot to stop. On a lost frame (the tracker's ``lost`` verdict, or no match at all) nothing
is commanded and the tracker restarts from scratch on the next frame's detections. Servo errors
are measured against the true shape when the cell is simulated, and estimated from the tracked
shape (tracked vs desired) otherwise.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from shapeservo._validate import FloatArray
from shapeservo.cell.build import Cell
from shapeservo.desired import infer_branch
from shapeservo.errors import CameraError, InputError, RobotLinkError, SafetyStopError, TrackingLostError
from shapeservo.sim.loop import ServoStep, StepOutcome, max_dist_mm
from shapeservo.sim.parts import make_controller, make_tracker, progress_bar, servo_result
from shapeservo.sim.perception import Observation
from shapeservo.sim.records import IterationRecord, ServoResult
from shapeservo.sim.start import Start
from shapeservo.viz.records import Recorder

__all__ = ["CellRun", "servo_cell"]

_STOPS = {CameraError: "camera", RobotLinkError: "link", SafetyStopError: "safety", TrackingLostError: "tracking_lost"}


@dataclass
class CellRun:
    """A cell run: the result (``simulate``'s keys) and what the cell adds (commands, link, timing)."""

    result: ServoResult
    commands: list[dict[str, Any]] = field(default_factory=list)
    late_iterations: int = 0
    link_round_trip_ms: list[float] = field(default_factory=list)
    errors_from: str = "truth"
    stopped_at: float | None = None  # time.monotonic() when the loop stopped commanding (None: it converged)
    lost_frames: int = 0  # frames on which tracking was lost and nothing was commanded
    signal: int | None = None  # the signal that ended an interrupted run (SIGTERM, SIGHUP); None: Ctrl-C or none

    def cell_dict(self, cell: Cell) -> dict[str, Any]:
        rt = self.link_round_trip_ms
        return {
            "cell": cell.spec.name,
            "loop_rate_hz": cell.spec.loop_rate_hz,
            "dry_run": cell.robot.dry_run,
            "errors_from": self.errors_from,
            "late_iterations": self.late_iterations,
            "lost_frames": self.lost_frames,
            "commands_sent": sum(c["sent"] for c in self.commands),
            "commands_refused": [c for c in self.commands if c["refused"]],
            "link_round_trip_ms_median": float(np.median(rt)) if rt else None,
            "link_round_trip_ms_p99": float(np.percentile(rt, 99)) if rt else None,
            "robot_faults": list(cell.robot.robot.faults()),
            "commands": self.commands,
        }


def _joint_list(cell: Cell) -> list[FloatArray]:
    q = cell.robot.read()  # checked: finite and within the limits
    return [q[a.name] for a in cell.setup.arms]


def _initial(cell: Cell) -> tuple[ServoStep, list[FloatArray], Start]:
    """As ``simulate`` starts: from-scratch SfT on still views of the desired and the current configuration,
    the buckle chosen by reprojection (:func:`shapeservo.desired.infer_branch`); a 3D goal is taken as is."""
    st, s = cell.setup, cell.setup.scenario
    tracker = make_tracker(st)
    timeout = cell.spec.camera.frame_timeout_s
    pinned = st.pinned_ids
    keep_alive = cell.robot.read  # a heartbeat per frame: the servers' watchdogs stay quiet
    des = None
    if st.desired_goal is None:
        d = cell.desired.static(s.init_frames, timeout, between=keep_alive)
        _enough_markers(len(d.ids), "desired.image", "the desired shape")
        des = infer_branch(tracker, d.pixels, d.ids, known_ids=pinned, known_points=st.known_points(st.q_desired))
    qs = _joint_list(cell)
    f = cell.perception.static(s.init_frames, timeout, between=keep_alive)
    _enough_markers(len(f.ids), "camera.source", "the first shape")
    first = infer_branch(tracker, f.pixels, f.ids, known_ids=pinned, known_points=st.known_points(qs))
    desired = st.desired_goal if des is None else des.shape
    assert desired is not None
    start = Start(desired, des, first)
    return ServoStep(st, tracker=tracker, controller=make_controller(st), desired=desired), qs, start


#: Markers a still view must show for a shape to be inferred from it (the grippers alone fix only their patches).
MIN_STILL_MARKERS = 3


def _enough_markers(found: int, key: str, what: str) -> None:
    """Refuses a still view with fewer than :data:`MIN_STILL_MARKERS` markers: a blank desired image gave a
    'desired shape' from the gripper poses alone and a servo error of 0.000 mm."""
    if found < MIN_STILL_MARKERS:
        raise InputError(
            f"{key}: {found} markers found in its view, {MIN_STILL_MARKERS} at least are needed for {what} "
            "(is the sheet in view, lit, and the marker file the printed one?)"
        )


def _errors(cell: Cell, out: StepOutcome, desired: FloatArray) -> tuple[float, float, FloatArray]:
    """(tracking error, servo error, the shape the errors are measured on) after a step's command."""
    if cell.sim is None:  # no truth in a real cell: the tracked shape stands in for it
        return float("nan"), max_dist_mm(out.tracked, desired), out.tracked
    truth = cell.sim.shape()
    return max_dist_mm(out.tracked, truth), max_dist_mm(truth, cell.setup.desired_shape), truth


def _hold(cell: Cell, step: ServoStep, qs: list[FloatArray], k: int, lost: int, reason: str) -> None:
    """A lost frame (``reason``: why): nothing is commanded; the tracker restarts from scratch on the next
    frame's detections (the buckle chosen by reprojection). More than ``max_lost_frames`` in a row stop the
    run, naming the last frame's reason."""
    if lost > cell.spec.max_lost_frames:
        raise TrackingLostError(
            f"iteration {k}: tracking lost on {lost} frames in a row (max_lost_frames = {cell.spec.max_lost_frames}); "
            f"the last: {reason}"
        )
    det, _ = cell.perception.detect(cell.spec.camera.frame_timeout_s)
    if len(det.ids):
        known = cell.setup.known_points(qs)
        infer_branch(step.tracker, det.pixels, det.ids, known_ids=cell.setup.pinned_ids, known_points=known)


def servo_cell(
    cell: Cell, *, iterations: int | None = None, progress: bool = False, recorder: Recorder | None = None
) -> CellRun:
    """Runs the loop (see the module docs); the robots are told to stop however it ends.

    ``recorder`` (:mod:`shapeservo.viz`) is started before the first iteration and given one frame per
    commanded iteration (as ``simulate`` gives it; the shape "seen" is the true one in a simulated cell,
    the tracked one otherwise); the caller closes it.
    """
    st, s = cell.setup, cell.setup.scenario
    n_iter = iterations or cell.spec.iterations or s.iterations
    names = [a.name for a in st.arms]
    step, qs, start = _initial(cell)
    desired = start.desired
    cell.robot.robot.resume()  # the loop's session starts now (a watchdog stop during the set-up is cleared)
    initial_err = (
        max_dist_mm(cell.sim.shape(), st.desired_shape) if cell.sim else max_dist_mm(step.tracker.shape, desired)
    )
    records: list[IterationRecord] = []
    true_traj = [cell.sim.shape() if cell.sim else np.asarray(step.tracker.shape)]
    q_traj = [np.concatenate(qs)]
    stopped, message, converged, late, lost, lost_total = None, "", False, 0, 0, 0
    signum: int | None = None  # the signal of a run that SIGTERM or SIGHUP ended
    bar = progress_bar(progress, n_iter, cell.spec.name)
    if recorder is not None:
        from shapeservo.viz.scene import record_frame, scene_from_setup

        recorder.start(scene_from_setup(st, desired_inferred=np.asarray(desired)))
    t_next = time.monotonic()
    try:
        for k in range(n_iter):
            t_next += cell.period_s
            obs, _ = cell.perception.frame(cell.spec.camera.frame_timeout_s)
            qs = _joint_list(cell)
            out = step(obs, qs, iteration=k)
            rec = _record(k, out, obs)
            if out.failure is not None:
                stopped, message = out.failure, out.message or f"iteration {k}: {out.failure}"
                records.append(rec)
                break
            if len(obs.ids) == 0 or out.tracking_lost:  # hold: no command, start the tracker afresh
                lost, lost_total = lost + 1, lost_total + 1
                _hold(cell, step, qs, k, lost, "no match detected" if len(obs.ids) == 0 else str(out.lost_reason))
                records.append(replace(rec, servo_error_mm=records[-1].servo_error_mm if records else initial_err))
                late += _pace(t_next)
                continue
            lost = 0
            assert out.q_next is not None
            cell.robot.command(k, dict(zip(names, qs, strict=True)), dict(zip(names, out.q_next, strict=True)))
            terr, err, shape = _errors(cell, out, desired)
            q_now = out.q_next if not cell.robot.dry_run else qs
            records.append(
                replace(
                    rec,
                    completed=True,
                    tracking_error_mm=terr,
                    servo_error_mm=err,
                    true_after=shape,
                    q_after=np.concatenate(q_now),
                )
            )
            if recorder is not None:
                recorder.record(record_frame(records[-1], st, seen=true_traj[-1], obs=obs, qs=qs))
            true_traj.append(shape)
            q_traj.append(np.concatenate(q_now))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(servo_mm=f"{err:.2f}")
            if err <= s.tolerance_mm:
                converged = True
                break
            late += _pace(t_next)
    except (CameraError, RobotLinkError, SafetyStopError, TrackingLostError) as exc:
        stopped, message = _STOPS[type(exc)], str(exc)
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM / SIGHUP in the program (Terminated)
        stopped = "interrupted"
        signum = getattr(exc, "signum", None)
        message = f"terminated by {signal.Signals(signum).name}" if signum else "interrupted by Ctrl-C"
    finally:
        stopped_at = time.monotonic()
        if bar is not None:
            bar.close()
        cell.robot.robot.stop("converged" if converged else (message or "loop ended"))
    run = _finish(cell, records, true_traj, q_traj, start, initial_err, converged, stopped, message, late, step)
    run.stopped_at = None if converged else stopped_at
    run.lost_frames = lost_total
    run.signal = signum
    return run


def _pace(t_next: float) -> int:
    """Sleeps until ``t_next``; 1 when the iteration overran its period (it then starts at once)."""
    wait = t_next - time.monotonic()
    if wait > 0:
        time.sleep(wait)
        return 0
    return 1


def _record(k: int, out: StepOutcome, obs: Observation) -> IterationRecord:
    return IterationRecord(
        iteration=k,
        completed=False,
        tracking_error_mm=float("nan"),
        servo_error_mm=float("nan"),
        tracking_ms=out.tracking_ms,
        control_ms=out.control_ms,
        ik_ms=out.ik_ms,
        tracking_converged=out.tracking_converged,
        snapped=bool(out.control is not None and out.control.snapped),
        detected=obs.detected,
        matches=len(obs.ids),
        tracked=out.tracked,
        predicted=None if out.control is None else np.asarray(out.control.predicted),
    )


def _finish(
    cell: Cell,
    records: list[IterationRecord],
    true_traj: list[FloatArray],
    q_traj: list[FloatArray],
    start: Start,
    initial_err: float,
    converged: bool,
    stopped: str | None,
    message: str,
    late: int,
    step: ServoStep,
) -> CellRun:
    done = [r for r in records if r.completed]
    if records and not records[-1].completed:  # the failed iteration repeats the last servo error
        last = done[-1].servo_error_mm if done else initial_err
        records[-1] = replace(records[-1], servo_error_mm=last)
    result = servo_result(
        cell.setup,
        records,
        true=true_traj,
        q=q_traj,
        start=start,
        initial_err=initial_err,
        name=cell.spec.name,
        seed=cell.spec.seed,
        perception="camera",
        converged=converged,
        stopped=stopped,
        message=message,
        controller=step.controller,
    )
    result.overrides = dict(cell.setup.scenario.overrides)  # servo --set
    rt = [t * 1e3 for link in cell.links for t in link.round_trip_s]
    commands = [vars(c) for c in cell.robot.log]
    return CellRun(result, commands, late, rt, errors_from="truth" if cell.sim else "tracking")
