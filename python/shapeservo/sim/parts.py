"""What a servo run is assembled from, the same for :func:`~shapeservo.sim.run.simulate` and a cell's
:func:`~shapeservo.cell.run.servo_cell`: the scenario's tracker and controller, the progress bar, and the
:class:`~shapeservo.sim.records.ServoResult` built from a run's records."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np

from shapeservo._validate import FloatArray
from shapeservo.control import ShapeController
from shapeservo.predictive import PredictiveController, PredictiveParams
from shapeservo.sim.loop import ArmsReach, Controller, max_dist_mm
from shapeservo.sim.records import IterationRecord, ServoResult
from shapeservo.sim.setup import ServoSetup
from shapeservo.sim.start import Start, branch_notes
from shapeservo.tracker import ShapeTracker

if TYPE_CHECKING:
    from tqdm import tqdm

__all__ = ["SLOW_STAGE_S", "make_controller", "make_tracker", "progress_bar", "servo_result", "slow_stage"]

#: Seconds after which a step before the first iteration (:func:`slow_stage`) says what it is doing.
SLOW_STAGE_S = 2.0


def make_tracker(st: ServoSetup) -> ShapeTracker:
    """The scenario's ``[tracker]``: a :class:`~shapeservo.tracker.ShapeTracker` of the MODEL template."""
    tp = st.scenario.tracker
    return ShapeTracker(
        st.model_template,
        st.camera,
        max_iters=tp.max_iters,
        solver_iters=tp.solver_iters,
        eps=tp.eps,
        damping=tp.damping,
    )


def make_controller(st: ServoSetup) -> Controller:
    """The scenario's ``[control]``: a :class:`~shapeservo.predictive.PredictiveController` for
    ``method = "predictive"`` (its excursions checked against the arms' reach, :class:`ArmsReach`), else
    Algorithm 2's :class:`~shapeservo.control.ShapeController`."""
    c = st.scenario.control
    if c.method == "predictive":
        params = PredictiveParams(max_step_m=c.max_step_m, max_step_rad=c.max_step_rad, eps_c=c.eps_c)
        return PredictiveController(
            st.model_template,
            st.patches,
            fixed_ids=st.fixed_ids,
            fixed_points=st.fixed_points,
            params=params,
            feasible=ArmsReach(st.arms),
        )
    return ShapeController(
        st.model_template,
        st.patches,
        lam=c.lam,
        solver_iters=c.solver_iters,
        eps_c=c.eps_c,
        max_step_m=c.max_step_m,
        max_step_rad=c.max_step_rad,
    )


def progress_bar(on: bool, total: int, name: str) -> tqdm[NoReturn] | None:
    """A tqdm bar of ``total`` iterations labelled ``name``, or None when ``on`` is False."""
    if not on:
        return None
    from shapeservo._progress import bar

    return bar(total=total, desc=name, unit="it")  # type: ignore[no-any-return]


@contextmanager
def slow_stage(on: bool, name: str, what: str) -> Iterator[None]:
    """Says on stderr ``NAME: WHAT ...`` if the block still runs after :data:`SLOW_STAGE_S` seconds,
    and how long it took when it ends, so that the set-up of a large template (minutes of relaxing
    the true shapes before the first iteration and its progress bar) does not look like a hang; says
    nothing for a block that ends sooner, or when ``on`` is False."""
    if not on:
        yield
        return
    start = time.perf_counter()
    said = threading.Event()

    def say() -> None:
        said.set()
        print(f"{name}: {what} ...", file=sys.stderr, flush=True)

    timer = threading.Timer(SLOW_STAGE_S, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:  # an error or Ctrl-C says itself
        timer.cancel()
        timer.join()
    if said.is_set():
        print(f"{name}: {what}: done in {time.perf_counter() - start:.1f} s", file=sys.stderr, flush=True)


def servo_result(
    st: ServoSetup,
    records: list[IterationRecord],
    *,
    true: list[FloatArray],
    q: list[FloatArray],
    start: Start,
    initial_err: float,
    name: str,
    seed: int,
    perception: str,
    converged: bool,
    stopped: str | None,
    message: str,
    diverged: bool = False,
    controller: Controller | None = None,
) -> ServoResult:
    """The result of a run from its records, the true shapes ``true`` and the joint angles ``q`` before and
    after each completed iteration; an unconverged run's message says so (after a stop's or a divergence's
    message), and the buckle notes of ``start`` go first. With a predictive ``controller`` its excursion
    searches and the best-scored plans it refused as out of the arms' reach are recorded (``excursions``)."""
    desired = start.desired
    result = ServoResult.from_records(
        records,
        scenario=name,
        seed=seed,
        perception=perception,
        converged=converged,
        initial_error_mm=initial_err,
        desired_inference_error_mm=max_dist_mm(desired, st.desired_shape),
        trajectory=_trajectory(st, records, true, q, desired),
        tracking_diverged=diverged,
        stopped=stopped,
        message=message,
    )
    if not converged and (not result.message or diverged):
        result.message = (result.message + "; " if result.message else "") + (
            f"not converged after {result.iterations} iterations: final max servo error "
            f"{result.final_max_servo_error_mm:.2f} mm > {st.scenario.tolerance_mm:g} mm"
        )
    if isinstance(controller, PredictiveController):
        result.excursions = {"searches": controller.searches, "refused": controller.infeasible}
    branch_notes(result, start)
    return result


def _trajectory(
    st: ServoSetup, records: list[IterationRecord], true: list[FloatArray], q: list[FloatArray], desired: FloatArray
) -> dict[str, FloatArray]:
    n_all = st.true_template.n
    done = [r for r in records if r.completed]

    def stack(rows: list[Any]) -> FloatArray:
        return np.stack(rows) if rows else np.empty((0, n_all, 3))

    return {
        "true": np.stack(true),
        "tracked": stack([r.tracked for r in done]),
        "predicted": stack([r.predicted for r in done]),
        "q": np.stack(q),
        "desired_true": st.desired_shape,
        "desired_inferred": np.asarray(desired),
    }
