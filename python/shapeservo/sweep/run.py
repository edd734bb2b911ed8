"""One run of a sweep: what it is (:class:`RunSpec`), what it gave (:class:`RunRecord`), and its folder on disk.

A run executes in a worker (a pool process or a Ray task) and returns its record to the
driver, which writes ``runs/<combination>/seed-N/`` atomically (``result.json`` and
``trajectory.npz``); the folder exists only once it is complete. A run that raises or
exceeds its time limit gives a failed record with the reason (``refused`` for an
:class:`~shapeservo.errors.InputError`, e.g. a ``[vary]`` draw that cannot be realised; ``crash``
for any other exception; ``timeout``)
and the message, instead of stopping the sweep.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from shapeservo._io import atomic_dir, write_json
from shapeservo._validate import FloatArray
from shapeservo.errors import InputError, RunError
from shapeservo.sweep.spec import Combination, run_folder

if TYPE_CHECKING:
    from shapeservo.scenario import Scenario

__all__ = [
    "RunFn",
    "RunRecord",
    "RunSpec",
    "execute",
    "failure_reason",
    "read_record",
    "simulate_run",
    "write_record",
]


@dataclass(frozen=True)
class RunSpec:
    """One run: a validated scenario (a combination of overrides applied) and a seed."""

    combination: Combination
    seed: int
    scenario: Scenario
    fingerprint: str  # of the sweep's base scenario document

    @property
    def folder(self) -> str:
        """The run's folder relative to the sweep folder."""
        return run_folder(self.combination, self.seed)


@dataclass
class RunRecord:
    """What a run gave: the simulate result (``None`` after a crash or timeout), its arrays and how it ended."""

    folder: str
    seed: int
    combination: str
    assignments: dict[str, Any]
    fingerprint: str
    result: dict[str, Any] | None
    arrays: dict[str, FloatArray] = field(default_factory=dict, repr=False)
    reason: str | None = None  # None: converged
    message: str = ""
    wall_s: float = float("nan")
    cpu_s: float = float("nan")  # CPU time of the worker process (user + system) during the run
    max_rss_mb: float = float("nan")  # the worker process's peak resident memory so far

    @property
    def ok(self) -> bool:
        return self.reason is None

    def meta(self) -> dict[str, Any]:
        """The ``sweep`` block of result.json: how the run was made and how it ended."""
        return {
            "combination": self.combination,
            "assignments": self.assignments,
            "seed": self.seed,
            "scenario_fingerprint": self.fingerprint,
            "status": "ok" if self.ok else "failed",
            "reason": self.reason,
            "message": self.message,
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "max_rss_mb": self.max_rss_mb,
        }


RunOutput = tuple[dict[str, Any], dict[str, FloatArray]]
#: What a worker calls for one run: the result fields and the arrays to store.
RunFn = Callable[[RunSpec], RunOutput]


def simulate_run(spec: RunSpec) -> RunOutput:
    """The default run: :func:`shapeservo.servo.simulate` of the spec's scenario and seed, no files."""
    from shapeservo.servo import simulate

    result = simulate(spec.scenario, seed=spec.seed)
    arrays = {k: np.asarray(v) for k, v in result.trajectory.items()}
    return result.to_dict(), arrays


def failure_reason(result: Mapping[str, Any]) -> str | None:
    """Why a run did not succeed, read from its result fields; ``None`` when it converged.

    ``ik`` (an arm could not reach its next pose), ``divergence`` (tracking diverged),
    ``mirrored desired`` (``desired_doubtful``: the desired shape's buckle could not be told from its
    mirror image), another ``stopped`` value
    as it is, else ``stall`` (the iterations ran out before the tolerance was reached).
    """
    if result.get("converged"):
        return None
    stopped = result.get("stopped")
    if stopped == "ik":
        return "ik"
    if stopped == "tracking_diverged" or result.get("tracking_diverged"):
        return "divergence"
    if result.get("desired_doubtful"):  # the two buckles reproject too alike to choose
        return "mirrored desired"
    return str(stopped) if stopped else "stall"


class _Timeout(BaseException):
    """Raised by the alarm inside a worker when a run exceeds its limit (a BaseException: no handler swallows it)."""


def execute(spec: RunSpec, timeout_s: float | None = None, run_fn: RunFn = simulate_run) -> RunRecord:
    """Runs one spec in this process and returns its record; never raises for a failing run.

    ``timeout_s`` arms a ``SIGALRM`` timer (main thread only: pool workers and Ray tasks run
    there): it interrupts the run between two Python bytecodes, so the core's bounded calls
    finish first. Importing the loop's modules (the first run of a worker) is not counted.
    """
    record = RunRecord(
        spec.folder, spec.seed, spec.combination.label, dict(spec.combination.assignments), spec.fingerprint, None
    )
    import shapeservo.servo  # noqa: F401  (the first run in a worker imports the loop: not part of its time)

    t0, c0 = time.perf_counter(), time.process_time()
    armed = timeout_s is not None and threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGALRM, _raise_timeout) if armed else None
    try:
        if armed:
            signal.setitimer(signal.ITIMER_REAL, float(timeout_s))  # type: ignore[arg-type]
        record.result, record.arrays = run_fn(spec)
        record.reason = failure_reason(record.result)
        record.message = str(record.result.get("message", ""))
    except _Timeout:
        record.reason, record.message = "timeout", f"the run exceeded --timeout {timeout_s:g} s"
    except InputError as exc:  # the run's own conditions refused (e.g. no realisable [vary] draw): not a bug
        record.reason, record.message = "refused", str(exc)
    except Exception as exc:
        tb = traceback.extract_tb(exc.__traceback__)[-1]
        record.reason = "crash"
        record.message = f"{type(exc).__name__}: {exc} (at {Path(tb.filename).name}:{tb.lineno})"
    finally:
        if armed:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, previous)
    record.wall_s, record.cpu_s = time.perf_counter() - t0, time.process_time() - c0
    record.max_rss_mb = _peak_rss_mb()
    return record


def _peak_rss_mb() -> float:
    try:
        import resource
    except ImportError:  # pragma: no cover - Windows
        return float("nan")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return peak / (2**20 if sys.platform == "darwin" else 2**10)


def _raise_timeout(signum: int, frame: Any) -> None:
    raise _Timeout


def crashed(spec: RunSpec, message: str) -> RunRecord:
    """The record of a run whose worker died (the driver writes it)."""
    return RunRecord(
        spec.folder,
        spec.seed,
        spec.combination.label,
        dict(spec.combination.assignments),
        spec.fingerprint,
        None,
        reason="crash",
        message=message,
    )


def write_record(sweep_dir: Path, record: RunRecord) -> Path:
    """Writes ``result.json`` (the result fields and a ``sweep`` block) and ``trajectory.npz`` in one atomic folder."""
    final = sweep_dir / record.folder
    if final.exists():  # atomic_dir would say "pass --overwrite", which a sweep has not: it never replaces a run
        raise RunError(
            f"run folder {final} was written meanwhile by another process (two sweeps into one folder at once?); "
            "its run is kept: run the command again once the other has finished"
        )
    with atomic_dir(final) as tmp:
        data = dict(record.result or {})
        data["sweep"] = record.meta()
        write_json(tmp / "result.json", data)
        if record.arrays:
            np.savez_compressed(tmp / "trajectory.npz", **record.arrays)  # type: ignore[arg-type]
    return final


def read_record(sweep_dir: Path, folder: str) -> dict[str, Any] | None:
    """The result.json of a completed run, or ``None`` when its folder does not exist (not run yet)."""
    path = sweep_dir / folder / "result.json"
    if not path.is_file():
        return None
    data: dict[str, Any] = json.loads(path.read_text())
    return data
