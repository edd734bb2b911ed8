"""Where runs execute: the :class:`Backend` protocol and the default local process pool.

A backend takes the runs still to do and yields their records as they finish (any order);
the driver writes each one. Leaving the iteration early (Ctrl-C, an error) stops the
workers: runs in flight are lost, finished ones were already handed over.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Protocol

from shapeservo.sweep.run import RunFn, RunRecord, RunSpec, crashed, execute, simulate_run

__all__ = ["WORKER_ENV", "Backend", "ProcessPool", "default_workers"]

#: Set in every worker (pool process or Ray task): one core thread per worker, as Ray does for OpenMP.
WORKER_ENV = {"RAYON_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


class Backend(Protocol):
    """Executes runs; ``results`` yields one record per spec as runs finish and stops its workers when left."""

    def results(self, specs: Iterable[RunSpec]) -> Iterator[RunRecord]: ...


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _init_worker() -> None:
    """Pool worker start-up: Ctrl-C is the driver's to handle, the core runs single-threaded, and the
    worker exits when the driver is gone (killed without its clean-up)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.update(WORKER_ENV)
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


class ProcessPool:
    """``workers`` spawned processes (``concurrent.futures.ProcessPoolExecutor``, spawn context).

    At most ``workers`` runs are in flight, so a run whose worker dies (``BrokenProcessPool``) is
    one of them: every run that was in flight is re-run alone in a fresh pool, and the one that
    breaks the pool while alone is recorded as ``crash``; the others complete normally.
    """

    def __init__(
        self, workers: int | None = None, *, timeout_s: float | None = None, run_fn: RunFn = simulate_run
    ) -> None:
        self.workers = default_workers() if workers is None else int(workers)
        self.timeout_s = timeout_s
        self.run_fn = run_fn

    def results(self, specs: Iterable[RunSpec]) -> Iterator[RunRecord]:
        todo: deque[RunSpec] = deque(specs)
        suspects: deque[RunSpec] = deque()
        while todo or suspects:
            pool = ProcessPoolExecutor(
                self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker
            )
            try:
                yield from self._drain(pool, todo, suspects)
            except BaseException:
                _terminate(pool)
                raise
            pool.shutdown(wait=True)

    def _drain(self, pool: ProcessPoolExecutor, todo: deque[RunSpec], suspects: deque[RunSpec]) -> Iterator[RunRecord]:
        """Runs specs in ``pool`` until all are done or the pool breaks (then the in-flight runs become suspects)."""
        inflight: dict[Future[RunRecord], RunSpec] = {}
        alone = False  # the one run in flight is a suspect, running by itself
        while todo or suspects or inflight:
            if not inflight and suspects:
                spec = suspects.popleft()
                inflight[pool.submit(execute, spec, self.timeout_s, self.run_fn)] = spec
                alone = True
            elif not suspects:
                alone = False
                while todo and len(inflight) < self.workers:
                    spec = todo.popleft()
                    inflight[pool.submit(execute, spec, self.timeout_s, self.run_fn)] = spec
            done, _ = wait(inflight, return_when=FIRST_COMPLETED)
            broken = False
            for fut in done:
                spec = inflight.pop(fut)
                if isinstance(fut.exception(), BrokenProcessPool):
                    broken = True
                    if alone:
                        yield crashed(spec, "the worker process died (killed, or crashed in native code)")
                    else:
                        suspects.append(spec)
                    continue
                yield fut.result()
            if broken:
                suspects.extend(inflight.values())
                return


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stops a pool now: pending runs cancelled, running workers terminated (SIGTERM) and joined."""
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    procs = list((getattr(pool, "_processes", None) or {}).values())  # before shutdown() drops them
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.terminate()
    for proc in procs:
        proc.join(timeout=5)
