"""The sweep driver: checks everything, runs what is missing on a backend, writes each run, then the summary.

A finished sweep given again is answered from the files' metadata (:mod:`shapeservo.sweep.resume`)
before anything heavy is imported: the modules that validate scenarios, run the loop, start
workers or draw (pydantic, Pinocchio, the pool, matplotlib) are imported here only when needed.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shapeservo._io import as_path, atomic_file, json_clean, write_json
from shapeservo.errors import InputError, Terminated
from shapeservo.sweep.resume import OUTPUTS, finished_summary, write_manifest
from shapeservo.sweep.spec import (
    MAX_RUNS,
    SEED_MAX,
    Combination,
    ScenarioSource,
    SetSpec,
    check_keys,
    combinations,
    first_repeat,
    parse_seeds,
    parse_set,
    read_scenario,
    run_folder,
    whole,
)
from shapeservo.sweep.summary import Layout, SweepSummary, summarise, write_runs_csv

if TYPE_CHECKING:
    from shapeservo.sweep.drawer import Drawer
    from shapeservo.sweep.pool import Backend
    from shapeservo.sweep.run import RunFn, RunSpec

__all__ = ["plan", "sweep"]


#: The most worker processes and the longest time limit of a run a sweep takes (a C int and a timer overflowed).
MAX_WORKERS = 1024
MAX_TIMEOUT_S = 1e7


def plan(
    scenario: str | Path, *, seeds: str | Sequence[int], sets: Sequence[str | SetSpec] = ()
) -> tuple[ScenarioSource, list[RunSpec]]:
    """Every run of a sweep, each combination validated: seeds outer, combinations inner."""
    grid = _grid(scenario, seeds, sets)
    return grid.source, grid.validated()


class _Grid:
    """What a sweep is asked to run, parsed but not validated: enough to name every run's folder."""

    def __init__(self, source: ScenarioSource, seeds: tuple[int, ...], sets: list[SetSpec]) -> None:
        self.source, self.seeds, self.sets = source, seeds, sets
        self.combinations = combinations(sets)
        runs = len(seeds) * len(self.combinations)
        if runs > MAX_RUNS:
            raise InputError(
                f"{len(self.combinations):,} combinations x {len(seeds):,} seeds = {runs:,} runs, more than a "
                f"sweep's {MAX_RUNS:,}"
            )

    def layout(self) -> Layout:
        """What sweep.png shows before any run is done (the rows of the summary, in its order)."""
        return Layout(self.source.source, len(self.seeds), tuple(c.label for c in self.combinations))

    def folders(self) -> list[str]:
        return [run_folder(combo, seed) for seed in self.seeds for combo in self.combinations]

    def validated(self) -> list[RunSpec]:
        """The runs, every key and combination checked by the scenario validator."""
        from shapeservo.scenario import load_scenario
        from shapeservo.sweep.run import RunSpec

        load_scenario(self.source.source)  # the scenario itself must be valid before any override is looked at
        check_keys(self.source, self.sets)
        loaded: list[tuple[Combination, Any]] = [(c, self.source.load(c)) for c in self.combinations]
        fingerprint = self.source.fingerprint  # a hash of the whole document: once, not per run
        return [RunSpec(c, seed, scen, fingerprint) for seed in self.seeds for c, scen in loaded]


def _grid(scenario: str | Path, seeds: str | Sequence[int], sets: Sequence[str | SetSpec]) -> _Grid:
    source = read_scenario(scenario)
    if isinstance(seeds, str):
        seed_list = parse_seeds(seeds)
    else:
        try:
            seed_list = tuple(whole("seeds", s) for s in seeds)
        except TypeError:  # not iterable
            raise InputError(f"seeds must be a range like '0-99' or integers, got {type(seeds).__name__}") from None
    if not seed_list:
        raise InputError("seeds is empty: give at least one seed")
    bad = next((s for s in seed_list if not 0 <= s <= SEED_MAX), None)
    if bad is not None:
        raise InputError(f"seeds: {bad} is not a seed (an integer from 0 to {SEED_MAX})")
    twice = first_repeat(seed_list)
    if twice is not None:
        raise InputError(f"seeds: {twice} is given twice")
    if isinstance(sets, str):  # a str is a sequence of one-letter sets
        raise InputError(f"sets must be a list of KEY=VALUE strings, got the string {sets!r}: give [{sets!r}]")
    if isinstance(sets, bytes) or not isinstance(sets, Iterable):
        raise InputError(f"sets must be a list of KEY=VALUE strings, got {type(sets).__name__} {sets!r}")
    sets = list(sets)
    wrong = next((s for s in sets if not isinstance(s, str | SetSpec)), None)
    if wrong is not None:
        raise InputError(f"sets: {wrong!r} is not a KEY=VALUE string")
    return _Grid(source, seed_list, [parse_set(s) if isinstance(s, str) else s for s in sets])


def _open_out(out: Path, source: ScenarioSource) -> None:
    """Creates the sweep folder or checks that an existing one holds a sweep of the same scenario."""
    meta_path = out / "sweep.json"
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        if meta.get("scenario_fingerprint") != source.fingerprint:
            raise InputError(
                f"{out} holds a sweep of another scenario ({meta.get('scenario')!r} with different values); "
                "give a new --out"
            )
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out} exists and is not a sweep folder (no sweep.json); give a new --out")
    else:
        from shapeservo._core import __version__

        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot write {out}: {exc.strerror or exc}") from exc
        with atomic_file(meta_path) as tmp:
            write_json(
                tmp, {"scenario": source.source, "scenario_fingerprint": source.fingerprint, "shapeservo": __version__}
            )


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Holds Ctrl-C until the block (writing one finished run) is over, then raises it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


@contextmanager
def _sigterm_stops() -> Iterator[None]:
    """SIGTERM (``kill``, ``ray job stop``, a batch scheduler) stops the sweep as cleanly as Ctrl-C."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: Any) -> None:
        raise Terminated

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _recorded(out: Path) -> set[str]:
    """The run folders (``runs/<combination>/seed-N``) under ``out`` that hold a result.json: one scan of
    the folders there, so that a fresh sweep of a million runs does not look for a million files."""
    found: set[str] = set()
    runs = out / "runs"
    if not runs.is_dir():
        return found
    with os.scandir(runs) as combos:
        for combo in combos:
            if combo.is_dir():
                with os.scandir(combo.path) as seeds:
                    found.update(
                        f"runs/{combo.name}/{seed.name}"
                        for seed in seeds
                        if seed.is_dir() and os.path.isfile(os.path.join(seed.path, "result.json"))
                    )
    return found


def _finished(out: Path, spec: RunSpec, recorded: set[str]) -> dict[str, Any] | None:
    """The run's result.json data if it is done (its folder in ``recorded``, :func:`_recorded`), else
    ``None``; refuses a run made from another scenario."""
    from shapeservo.sweep.run import read_record

    if spec.folder not in recorded:
        return None
    data = read_record(out, spec.folder)
    if data is not None and data.get("sweep", {}).get("scenario_fingerprint") != spec.fingerprint:
        raise InputError(f"{out / spec.folder} was made from another scenario; give a new --out")
    return data


def _in_process(workers: int | None, ray: bool | str, backend: Backend | None) -> bool:
    """Whether the runs execute in this process (``--workers 1``)."""
    from shapeservo.sweep.procs import default_workers

    if backend is not None:
        from shapeservo.sweep.pool import InProcess

        return isinstance(backend, InProcess)
    return ray is False and (default_workers() if workers is None else workers) == 1


def _make_backend(workers: int | None, ray: bool | str, timeout_s: float | None, run_fn: RunFn | None) -> Backend:
    """``--workers 1``: in this process; more: a process pool; ``ray``: Ray."""
    from shapeservo.sweep.pool import InProcess, ProcessPool
    from shapeservo.sweep.run import simulate_run

    run_fn = run_fn or simulate_run
    if ray is False:
        if _in_process(workers, ray, None):
            return InProcess(timeout_s=timeout_s, run_fn=run_fn)
        return ProcessPool(workers, timeout_s=timeout_s, run_fn=run_fn)
    from shapeservo.sweep.ray_backend import RayBackend, import_ray

    import_ray()  # the extra is named before anything runs
    return RayBackend(None if ray is True else str(ray), num_cpus=workers, timeout_s=timeout_s, run_fn=run_fn)


def _execute(out: Path, todo: list[RunSpec], backend: Backend, *, total: int, failed: int, progress: bool) -> None:
    """Runs ``todo`` and writes each record as it arrives; the bar shows done, failed (``failed`` before) and ETA.

    A process pool's workers are started first, before the bar's thread (so that they can be forked).
    """
    from shapeservo.sweep.pool import ProcessPool
    from shapeservo.sweep.run import write_record

    if todo and isinstance(backend, ProcessPool):
        backend.start()
    from shapeservo._progress import bar as tqdm

    with tqdm(total=total, initial=total - len(todo), unit="run", disable=not progress, file=sys.stderr) as bar:
        bar.set_postfix(failed=failed)
        for record in backend.results(todo):
            with _sigint_deferred():
                write_record(out, record)
            failed += not record.ok
            bar.set_postfix(failed=failed)
            bar.update(1)


def sweep(
    scenario: str | Path,
    *,
    seeds: str | Sequence[int],
    out: str | Path,
    sets: Sequence[str | SetSpec] = (),
    workers: int | None = None,
    ray: bool | str = False,
    timeout_s: float | None = None,
    progress: bool = True,
    run_fn: RunFn | None = None,
    backend: Backend | None = None,
) -> SweepSummary:
    """Runs every combination of ``sets`` (``"control.lam=0.2,0.3"``) for every seed; returns the summary table.

    Resumable: runs whose folder ``out/runs/<combination>/seed-N`` exists are not run again; a
    finished sweep whose files are as its summary left them is answered from summary.json.
    ``ray``: ``False`` a local process pool of ``workers`` (default: the cores; 1: the runs in
    this process); ``True`` Ray (a running cluster, else a local one of ``workers`` CPUs); a string,
    the address of a Ray cluster (``workers`` refused: the cluster has its own). ``timeout_s``
    bounds each run (recorded as failed with reason ``timeout``).
    ``run_fn`` (default :func:`~shapeservo.sweep.run.simulate_run`) computes one run. ``backend``
    (a :class:`~shapeservo.sweep.pool.Backend`) runs them instead of the one the other arguments
    choose, and is refused together with ``workers``, ``ray``, ``timeout_s`` or ``run_fn``.
    More than :data:`~shapeservo.sweep.spec.MAX_RUNS` runs (combinations x seeds) are refused before
    any is listed.
    """
    if timeout_s is not None and (isinstance(timeout_s, bool) or not isinstance(timeout_s, int | float)):
        raise InputError(f"timeout_s must be a number of seconds, got {timeout_s!r} ({type(timeout_s).__name__})")
    if timeout_s is not None and not 0 < timeout_s <= MAX_TIMEOUT_S:  # inf overflowed the run's alarm: "crash"
        raise InputError(
            f"timeout = {timeout_s} s is out of range: > 0 and <= {MAX_TIMEOUT_S:g} s (leave it out for none)"
        )
    if workers is not None and not 1 <= whole("workers", workers) <= MAX_WORKERS:
        raise InputError(f"workers = {workers} is out of range: >= 1 and <= {MAX_WORKERS}")
    if workers is not None and isinstance(ray, str):
        raise InputError(
            f"workers = {workers} with the Ray cluster at {ray}: a cluster has its own CPUs (workers sets the "
            "local pool's processes, or those of a new local Ray cluster)"
        )
    if backend is not None:
        given = [n for n, v in (("workers", workers), ("timeout_s", timeout_s), ("run_fn", run_fn)) if v is not None]
        if given or ray is not False:
            raise InputError(
                f"backend= is given with {', '.join(given + ['ray'] * (ray is not False))}: a backend brings its "
                "own workers, time limit and run function; give one or the other"
            )
    grid, out_dir = _grid(scenario, seeds, sets), as_path(out, "out")
    up_to_date = finished_summary(out_dir, grid.source.fingerprint, grid.folders())
    if up_to_date is not None:  # its `reused` says so (the command line's last line)
        return up_to_date
    from shapeservo.sweep.drawer import Drawer, prefetch
    from shapeservo.sweep.procs import fork_is_safe

    elsewhere = not _in_process(workers, ray, backend)  # the runs: in other processes, this one mostly waits
    # forked before NumPy is imported here: it imports matplotlib on the idle core while this one validates
    drawer = Drawer(grid.layout()) if elsewhere and fork_is_safe() else None
    if elsewhere and drawer is None:
        prefetch()
    try:
        make_runner = (
            (lambda: backend) if backend is not None else lambda: _make_backend(workers, ray, timeout_s, run_fn)
        )
        return _full(grid, out_dir, make_runner, drawer=drawer, progress=progress)
    finally:
        if drawer is not None:
            drawer.close()


def _full(
    grid: _Grid, out: Path, make_runner: Callable[[], Backend], *, drawer: Drawer | None, progress: bool
) -> SweepSummary:
    """The sweep's full path: validate, run what is missing, then the summary (drawn by ``drawer`` if given)."""
    source, specs = grid.source, grid.validated()
    runner = make_runner()
    _open_out(out, source)
    recorded = _recorded(out)
    finished = [_finished(out, s, recorded) for s in specs]
    todo = [s for s, d in zip(specs, finished, strict=True) if d is None]
    failed = sum(d is not None and d["sweep"]["reason"] is not None for d in finished)
    if progress:
        print(f"{len(specs)} runs: {len(specs) - len(todo)} already done, {len(todo)} to run", file=sys.stderr)
    try:
        with _sigterm_stops():
            _execute(out, todo, runner, total=len(specs), failed=failed, progress=progress)
    except KeyboardInterrupt:
        recorded = _recorded(out)
        done = sum(_finished(out, s, recorded) is not None for s in specs)
        print(f"interrupted: {done} of {len(specs)} runs done; run the same command to resume", file=sys.stderr)
        raise
    return write_summary(out, source, specs, drawer=drawer)


def write_summary(
    out: Path, source: ScenarioSource, specs: Sequence[RunSpec], *, drawer: Drawer | None = None
) -> SweepSummary:
    """Reads every run's result.json back and writes summary.json, summary.csv, summary.md, runs.csv and sweep.png
    (unless they hold this summary already; the figure through ``drawer`` if given), then records what
    they were made from (``.summary-inputs.json``)."""
    from shapeservo.sweep.plots import draw, error_curves
    from shapeservo.sweep.run import read_record

    records: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for spec in sorted(specs, key=lambda s: s.seed):
        data = read_record(out, spec.folder)
        if data is None:
            raise InputError(f"{out / spec.folder} is missing")
        records.setdefault(spec.combination.label, []).append((spec.seed, data))
    labels = list(dict.fromkeys(s.combination.label for s in specs))
    ordered = {label: records[label] for label in labels}
    summary = summarise(source.source, sorted({s.seed for s in specs}), ordered)
    if not _unchanged(out, summary):  # a resumed, finished sweep recomputes nothing, the figure included
        summary.write(out)
        write_runs_csv(out, ordered, {(s.combination.label, s.seed): s.folder for s in specs})
        curves = {label: error_curves(ordered, label) for label in labels}
        (drawer.draw if drawer is not None else draw)(summary, curves, out / "sweep.png")
    write_manifest(out, [s.folder for s in specs])
    return summary


def _unchanged(out: Path, summary: SweepSummary) -> bool:
    """Whether every output exists and summary.json already holds this summary."""
    if not all((out / f).is_file() for f in OUTPUTS):
        return False
    return bool(json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(json_clean(summary.to_dict()))))
