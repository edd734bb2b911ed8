"""A simulated run: the scenario's world, perception, tracker and controller around :class:`ServoStep`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shapeservo._validate import FloatArray, instance, integer
from shapeservo.desired import infer_branch
from shapeservo.errors import InputError, WorldError
from shapeservo.scenario import Scenario, load_scenario
from shapeservo.scenario_schema import MAX_ITERATIONS
from shapeservo.sim.loop import ServoStep, StepOutcome, max_dist_mm
from shapeservo.sim.parts import make_controller, make_tracker, progress_bar, servo_result, slow_stage
from shapeservo.sim.perception import Perception, SyntheticPerception
from shapeservo.sim.records import IterationRecord, ServoResult
from shapeservo.sim.setup import ServoSetup, build_setup
from shapeservo.sim.start import infer_start
from shapeservo.sim.world import World
from shapeservo.viz.records import Recorder

__all__ = ["make_perception", "simulate"]

PERCEPTIONS = ("synthetic", "images")


_NO_DETECTIONS = (
    "detection_jitter_px is for perception = 'images' (detected markers); the synthetic matches' noise is "
    "the scenario's noise.sigma_px"
)


def make_perception(st: ServoSetup, perception: str, *, detection_jitter_px: float | None = None) -> Perception:
    """``"synthetic"`` (:class:`SyntheticPerception`) or ``"images"`` (:class:`~shapeservo.sim.rendered.RenderedView`).

    ``detection_jitter_px`` (images only, default 0: the detections as they are): Gaussian noise added to
    every detected marker centre.
    """
    if perception not in PERCEPTIONS:
        raise InputError(f"perception = {perception!r} must be 'synthetic' or 'images'")
    if perception == "synthetic":
        if detection_jitter_px is not None:
            raise InputError(_NO_DETECTIONS)
        return SyntheticPerception(st.camera, sigma_px=st.scenario.sigma_px)
    from shapeservo.sim.rendered import RenderedView

    return RenderedView(
        st.true_template,
        st.camera,
        st.patch_groups,
        reference_shape=st.initial_shape,
        jitter_px=0.0 if detection_jitter_px is None else float(detection_jitter_px),
    )


@dataclass
class _Run:
    """The mutable state of one run: records, trajectory and the stop reason."""

    records: list[IterationRecord] = field(default_factory=list)
    true: list[FloatArray] = field(default_factory=list)
    diverged: bool = False
    stopped: str | None = None
    message: str = ""
    converged: bool = False

    def last_error(self, initial: float) -> float:
        return self.records[-1].servo_error_mm if self.records else initial


def simulate(
    scenario: Scenario | str | Path,
    *,
    seed: int | None = None,
    iterations: int | None = None,
    out_dir: str | Path | None = None,
    overwrite: bool = False,
    progress: bool = False,
    setup: ServoSetup | None = None,
    perception: str = "synthetic",
    detection_jitter_px: float | None = None,
    recorder: Recorder | None = None,
) -> ServoResult:
    """Runs the closed loop; writes result.json, errors.png, shapes.png, trajectory.npz to ``out_dir`` if given.

    ``perception = "synthetic"``: each iteration observes random visible particles' projections plus
    Gaussian pixel noise (``noise.sigma_px``). ``perception = "images"``: each iteration renders the
    camera image of the true shape (the printed marker sheet, the gripped and clamped patches hidden by
    occluders, see :class:`~shapeservo.sim.rendered.RenderedView`) and the matches are ArUco detections
    in it, ``noise.matches`` of them drawn among the detected markers; the desired and the first shape
    are inferred from ``noise.init_frames`` rendered images of the static scene (detections averaged).
    ``detection_jitter_px`` (images only): Gaussian noise added to every detected marker centre.

    An unreachable IK target stops the run (``stopped = "ik"``, ``message`` names the arm); a world
    that blows up stops it (``stopped = "world"``); a tracked shape further than
    ``tracker.divergence_mm`` from the truth is flagged (``tracking_diverged = True``, ``message``) and
    the run goes on; a non-finite one stops it. ``out_dir`` is checked before the run: an existing
    non-empty folder is refused unless ``overwrite``.

    ``seed`` draws the noise and the matches, and with a ``[vary]`` table the run's conditions too
    (:mod:`shapeservo.sim.vary`: the desired patch poses, the world's β; ``result.varied`` says what
    was drawn). ``setup`` (a prebuilt :class:`~shapeservo.sim.setup.ServoSetup`) is refused then.

    ``recorder`` (:mod:`shapeservo.viz`: a Rerun recording, a video) is started before the first
    iteration, given one frame per completed iteration and closed when the loop ends.
    """
    from shapeservo._io import check_output
    from shapeservo.sim.outputs import RUN_FILES

    s = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    seed = s.seed if seed is None else _seed(seed)
    n_iter = s.iterations if iterations is None else integer("iterations", iterations, 1, MAX_ITERATIONS)
    if perception not in PERCEPTIONS:
        raise InputError(f"perception = {perception!r} must be 'synthetic' or 'images'")
    if perception == "synthetic" and detection_jitter_px is not None:
        raise InputError(_NO_DETECTIONS)
    if out_dir is not None:
        check_output(out_dir, overwrite=overwrite, outputs=RUN_FILES)
    drawn = None
    if setup is not None:
        instance("setup", setup, ServoSetup)
        if s.vary.active:
            raise InputError(
                "setup= is given, but the scenario draws its conditions per seed ([vary]): pass the scenario alone"
            )
        st = setup
    else:
        with slow_stage(progress, s.name, "relaxing the true initial and desired shapes (the set-up)"):
            if s.vary.active:
                from shapeservo.sim.vary import varied_setup

                st, drawn = varied_setup(s, seed)
            else:
                st = build_setup(s)
    with slow_stage(progress, s.name, f"preparing the {perception} perception"):
        view = make_perception(st, perception, detection_jitter_px=detection_jitter_px)
    result = _run(st, seed, n_iter, view, progress, recorder)
    if drawn is not None:
        result.varied = drawn.summary()
    result.overrides = dict(s.overrides)
    if out_dir is not None:
        from shapeservo.sim.outputs import write_outputs

        write_outputs(result, st, out_dir, overwrite=overwrite)
    return result


def _seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed <= 2**63 - 1:
        raise InputError(f"seed = {seed!r} must be an integer from 0 to 2**63 - 1 (as a scenario's and a sweep's)")
    return int(seed)


def _run(
    st: ServoSetup, seed: int, n_iter: int, view: Perception, progress: bool, recorder: Recorder | None = None
) -> ServoResult:
    s = st.scenario
    rng = np.random.default_rng(seed)
    world = st.make_world()
    tracker = make_tracker(st)
    with slow_stage(progress, s.name, "inferring the desired and the first shape from scratch"):
        start = infer_start(st, view, rng, tracker, world.shape)
    qs = [q.copy() for q in st.q_initial]
    step = ServoStep(st, tracker=tracker, controller=make_controller(st), desired=start.desired)
    if recorder is not None:
        from shapeservo.viz.scene import record_frame, scene_from_setup

        recorder.start(scene_from_setup(st, desired_inferred=np.asarray(start.desired)))
    run = _Run(true=[world.shape])
    q_traj = [np.concatenate(qs)]
    initial_err = max_dist_mm(st.initial_shape, st.desired_shape)
    bar = progress_bar(progress, n_iter, s.name)
    lo, hi = s.matches
    restart = False
    for k in range(n_iter):
        obs = view.frame(rng, world.shape, int(rng.integers(lo, hi + 1)))
        if restart and len(obs.ids) + len(st.pinned_ids) >= 3:  # tracking was lost: start over from scratch
            infer_branch(tracker, obs.pixels, obs.ids, known_ids=st.pinned_ids, known_points=st.known_points(qs))
            restart = False
        out = step(obs, qs, iteration=k)
        rec = _record(run, k, out, obs, world, initial_err, s.tracker.divergence_mm)
        if rec is None:
            break
        q_seen = qs
        if out.tracking_lost:  # nothing is commanded while the tracked shape does not explain the matches
            restart = True
        else:
            qs = out.q_next or qs
        try:
            info = world.settle(st.known_points(qs))
        except WorldError as exc:
            run.stopped, run.message = "world", f"iteration {k}: {exc}"
            run.records.append(rec)
            break
        true = world.shape
        err = max_dist_mm(true, st.desired_shape)
        rec = _done(rec, err, info, true, np.concatenate(qs))
        if recorder is not None:  # the one recording call per iteration
            recorder.record(record_frame(rec, st, seen=run.true[-1], obs=obs, qs=q_seen, view=view))
        run.records.append(rec)
        run.true.append(true)
        q_traj.append(np.concatenate(qs))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(servo_mm=f"{err:.2f}", track_mm=f"{rec.tracking_error_mm:.2f}")
        if err <= s.tolerance_mm:
            run.converged = True
            break
    if bar is not None:
        bar.close()
    if recorder is not None:
        recorder.close()
    return servo_result(
        st,
        run.records,
        true=run.true,
        q=q_traj,
        start=start,
        initial_err=initial_err,
        name=s.name,
        seed=seed,
        perception=view.name,
        converged=run.converged,
        stopped=run.stopped,
        message=run.message,
        diverged=run.diverged,
        controller=step.controller,
    )


def _record(
    run: _Run, k: int, out: StepOutcome, obs: Any, world: World, initial_err: float, divergence_mm: float
) -> IterationRecord | None:
    """The record of a step before the world moves; None (and the run stopped) if the step failed."""
    truth = world.shape
    finite = bool(np.isfinite(out.tracked).all())
    terr = max_dist_mm(out.tracked, truth) if finite else float("inf")
    rec = IterationRecord(
        iteration=k,
        completed=False,
        tracking_error_mm=terr,
        servo_error_mm=run.last_error(initial_err),
        tracking_ms=out.tracking_ms,
        control_ms=out.control_ms,
        ik_ms=out.ik_ms,
        tracking_converged=out.tracking_converged,
        snapped=bool(out.control is not None and out.control.snapped),
        detected=obs.detected,
        matches=len(obs.ids),
        tracking_lost=out.tracking_lost,
        tracked=out.tracked,
        predicted=None if out.control is None else np.asarray(out.control.predicted),
    )
    if not finite:
        run.diverged, run.stopped = True, "tracking_diverged"
        run.message = f"tracking diverged at iteration {k}: " + (out.message or "non-finite tracked shape")
        run.records.append(rec)
        return None
    if terr > divergence_mm and not run.diverged:  # flagged (first time noted), the run goes on
        run.diverged = True
        run.message = f"tracking diverged at iteration {k}: max tracking error {terr:.1f} mm > {divergence_mm:g} mm"
    if out.failure is not None:
        run.stopped, run.message = out.failure, out.message
        run.records.append(rec)
        return None
    return rec


def _done(rec: IterationRecord, err: float, info: Any, true: FloatArray, q: FloatArray) -> IterationRecord:
    from dataclasses import replace

    return replace(
        rec,
        completed=True,
        servo_error_mm=err,
        world_ms=info.wall_ms,
        world_steps=info.steps,
        world_settled=info.settled,
        true_after=true,
        q_after=q,
    )
