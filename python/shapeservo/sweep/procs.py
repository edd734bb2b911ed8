"""The processes of a sweep: how many cores there are, and whether this process may fork.

Kept apart from :mod:`~shapeservo.sweep.pool` (which imports the run and NumPy) so that the
driver can fork its drawing process before it imports anything heavy.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import warnings
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["default_workers", "fork_is_safe", "forking"]


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def fork_is_safe() -> bool:
    """Whether this process may ``fork()`` pool workers: on a POSIX system, with no thread of its own
    but the main one, and before the core's thread pool (rayon's) was ever used here.

    A forked child has only the forking thread. A lock held by another Python thread at that
    moment would stay held in the child, so no other Python thread may exist (the driver forks
    before its progress bar and its import thread start). Rayon's pool keeps its size in
    bookkeeping the child inherits (without the threads: the core then runs its one loop on that
    pool serially), so a worker forked after the pool started would size its solver teams by the
    driver's cores, not by the one thread ``WORKER_ENV`` gives it:
    :func:`shapeservo._core.global_pool_used` tells whether this process ever touched the pool
    (the driver never does: validating scenarios is serial; a ``--workers 1`` sweep earlier in the
    same Python session would have). The other native threads here, the
    OpenBLAS servers of NumPy and OpenCV, stop themselves before a fork (``pthread_atfork``)
    and start again on demand, in the parent and in the child.
    """
    if "fork" not in multiprocessing.get_all_start_methods() or threading.active_count() != 1:
        return False
    from shapeservo import _core

    return not _core.global_pool_used()


@contextmanager
def forking() -> Iterator[None]:
    """Around a fork that :func:`fork_is_safe` allowed: Python >= 3.12 warns on any fork while native
    threads exist (here the OpenBLAS servers, which handle it)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*multi-threaded.*fork", category=DeprecationWarning)
        yield
