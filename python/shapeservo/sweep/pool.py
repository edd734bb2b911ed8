"""Where runs execute: the :class:`Backend` protocol, the driver's own process and the local process pool.

A backend takes the runs still to do and yields their records as they finish (any order);
the driver writes each one. Leaving the iteration early (Ctrl-C, an error) stops the
workers: runs in flight are lost, finished ones were already handed over.

The pool's workers are forked from the driver when that is safe (:func:`fork_is_safe`), so
they start in milliseconds with the loop's modules already imported, instead of each
starting an interpreter and importing NumPy, OpenCV, pydantic and Pinocchio again (about a
second of CPU per worker); otherwise they are spawned.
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

from shapeservo.sweep.procs import default_workers, fork_is_safe, forking
from shapeservo.sweep.run import RunFn, RunRecord, RunSpec, crashed, execute, simulate_run

__all__ = ["WORKER_ENV", "Backend", "InProcess", "ProcessPool", "default_workers", "fork_is_safe", "forking"]

#: Set in every worker (pool process or Ray task): one core thread per worker, as Ray does for OpenMP,
#: and one BLAS thread (NumPy's OpenBLAS reads it when NumPy is imported: a Ray task's process; the
#: ``shapeservo sweep`` driver sets it for itself, so that its forked workers inherit it).
WORKER_ENV = {"RAYON_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


class Backend(Protocol):
    """Executes runs; ``results`` yields one record per spec as runs finish and stops its workers when left."""

    def results(self, specs: Iterable[RunSpec]) -> Iterator[RunRecord]: ...


def _ready() -> None:
    """A no-op task: submitting one per worker makes the pool start its workers now."""


def _init_worker() -> None:
    """Pool worker start-up: Ctrl-C and SIGTERM are the driver's to handle (a forked worker would inherit
    the driver's SIGTERM handler), the core runs single-threaded, and the worker exits when the driver
    is gone (killed without its clean-up)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # a closed terminal: the driver stops the sweep and ends this
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})  # blocked by the driver around the fork
    os.environ.update(WORKER_ENV)
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


class InProcess:
    """``--workers 1``: the runs one after another in the driver's own process, no worker to start or feed.

    This is what a serial script would do (the core keeps its own threading, which gives the same
    results bit for bit as a single-threaded worker's). What it gives up against a pool
    is the isolation: a run that kills the process (a crash in native code, the OOM killer)
    ends the sweep there; a run that raises or times out is recorded as usual.
    """

    def __init__(self, *, timeout_s: float | None = None, run_fn: RunFn = simulate_run) -> None:
        self.timeout_s = timeout_s
        self.run_fn = run_fn

    def results(self, specs: Iterable[RunSpec]) -> Iterator[RunRecord]:
        for spec in specs:
            yield execute(spec, self.timeout_s, self.run_fn)


class ProcessPool:
    """``workers`` processes (a ``ProcessPoolExecutor``): forked when :func:`fork_is_safe`, else spawned.

    At most two runs per worker are in flight: the one it computes and its next, already sent, so
    that a worker goes on the moment it finishes a run instead of waiting for the driver to write
    the record and send another (about 10 ms a run, a tenth of an a4-sheet run). A run whose
    worker dies (``BrokenProcessPool``) is one of them: every run that was in flight is re-run
    alone in a fresh pool, and the one that breaks the pool while alone is recorded as ``crash``;
    the others complete normally. A pool that broke since the last wait refuses the next
    submission (``submit`` raises); that run goes back to the queue, never having run.
    """

    def __init__(
        self, workers: int | None = None, *, timeout_s: float | None = None, run_fn: RunFn = simulate_run
    ) -> None:
        self.workers = default_workers() if workers is None else int(workers)
        self.timeout_s = timeout_s
        self.run_fn = run_fn
        self._started: ProcessPoolExecutor | None = None

    def start(self) -> None:
        """Starts the workers now (the driver calls it before it starts any thread of its own), so that
        they can be forked and are ready when the first run is submitted; ``results`` uses them."""
        if self._started is None:
            self._started = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        method = "fork" if fork_is_safe() else "spawn"
        if method == "fork":  # imported once here, inherited by every worker:
            import numpy.ma  # NumPy imports it on the first median (the runs', the summary's)
            import numpy.random  # noqa: F401  (imported on first use: each run's generator)

            import shapeservo.servo  # noqa: F401  (the loop)
        context = multiprocessing.get_context(method)
        pool = ProcessPoolExecutor(self.workers, mp_context=context, initializer=_init_worker)
        # SIGTERM blocked across the forks, until each worker has reset the driver's handler it inherits
        # (``_init_worker``): a SIGTERM in between ran that handler in the worker, whose exception the
        # fork's clean-up swallowed, and the worker lived on, waiting for work
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        try:
            with forking():
                for _ in range(self.workers):
                    pool.submit(_ready)
        except BaseException:  # a worker that could not start (no file descriptor left for its pipe):
            _terminate(pool)  # those already started would wait for work, and the exit for them, forever
            raise
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        return pool

    def results(self, specs: Iterable[RunSpec]) -> Iterator[RunRecord]:
        todo: deque[RunSpec] = deque(specs)
        suspects: deque[RunSpec] = deque()
        while todo or suspects:
            pool, self._started = self._started or self._new_pool(), None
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
                while todo and len(inflight) < 2 * self.workers:
                    spec = todo.popleft()
                    try:
                        inflight[pool.submit(execute, spec, self.timeout_s, self.run_fn)] = spec
                    except BrokenProcessPool:  # a run in flight killed its worker since the last wait
                        if not inflight:  # nothing of ours broke it: the pool itself cannot start
                            raise
                        todo.appendleft(spec)  # never ran
                        suspects.extend(inflight.values())
                        return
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
    """Stops a pool now: pending runs cancelled, running workers terminated (SIGTERM) and joined.

    A worker terminated while it sends a record leaves half a message in the result pipe, and the
    pool's manager thread then waits in ``recv`` for the rest; the interpreter joins that thread at
    exit, so the process hung after Ctrl-C (1 in 6-15 interrupted sweeps here). The driver never
    writes to that pipe, so once the workers are gone its own write end is closed: the manager
    thread reads end-of-file, marks the pool broken and ends."""
    results = getattr(pool, "_result_queue", None)  # shutdown() drops it
    procs = list((getattr(pool, "_processes", None) or {}).values())  # before shutdown() drops them
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
    else:
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5)
        if proc.is_alive():  # SIGTERM did not end it: the interpreter's exit would wait for it forever
            proc.kill()
            proc.join(timeout=5)
    writer = getattr(results, "_writer", None)
    if writer is not None:
        writer.close()
