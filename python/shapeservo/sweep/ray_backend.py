"""The Ray backend: one Ray task per run on a local or remote cluster, gathered as they finish (``ray.wait``).

Workers return their records to the driver, which writes them: the study folder then needs
no storage shared by the nodes (a laptop driving a cloud cluster works), and every file is
written by one process, atomically, in one place. A record is a few MB at most (the
trajectories), small next to what Ray's object store moves. ``shapeservo`` must be
installed on every node (the task function is imported there, not shipped).
"""

from __future__ import annotations

import logging
import socket
import threading
from collections.abc import Iterable, Iterator
from typing import Any

from shapeservo.errors import InputError, RunError
from shapeservo.sweep.pool import WORKER_ENV
from shapeservo.sweep.run import RunFn, RunRecord, RunSpec, crashed, execute, simulate_run

__all__ = ["CONNECT_TIMEOUT_S", "RayBackend", "import_ray"]

#: The longest ``--ray ADDRESS`` waits for a cluster before it fails naming the address.
CONNECT_TIMEOUT_S = 30.0
_PROBE_TIMEOUT_S = 5.0
_BATCH = 16


def import_ray() -> Any:
    """The ``ray`` module, or an InputError naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise InputError('--ray needs Ray: pip install "shapeservo[ray]"') from None
    return ray


def _probe(address: str, timeout_s: float) -> None:
    """Fails fast on a host:port nothing listens on (refused, unknown host, no route)."""
    hostport = address.split("://", 1)[-1].rstrip("/")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise InputError(f"--ray {address!r}: give the cluster's address as HOST:PORT (or ray://HOST:PORT, auto)")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise RunError(f"cannot reach a Ray cluster at {address}: {exc}") from None


# Ray's own messages from WARNING up: its INFO line ("Started a local Ray instance.") came between
# the command's progress bar and its results.
_LOG_LEVEL = logging.WARNING


def connect(ray: Any, address: str | None, *, num_cpus: int | None, timeout_s: float = CONNECT_TIMEOUT_S) -> bool:
    """Connects the driver; returns whether this call did (so it also disconnects).

    ``None``: an existing cluster (``auto``: ``RAY_ADDRESS``, then one running on this machine),
    else a new local one with ``num_cpus`` (refused with an existing one, which has its own). An
    explicit address is first probed over TCP (5 s), then joined in a helper thread bounded by
    ``timeout_s``, because ``ray.init`` retries an unresponsive address for minutes.
    """
    if ray.is_initialized():
        _no_cpus_for(num_cpus, "the Ray instance this process already runs")
        return False
    if address is None:
        try:
            ray.init(address="auto", include_dashboard=False, logging_level=_LOG_LEVEL)
        except ConnectionError:
            ray.init(num_cpus=num_cpus, include_dashboard=False, logging_level=_LOG_LEVEL)
            return True
        if num_cpus is not None:
            ray.shutdown()
            _no_cpus_for(num_cpus, "the running Ray cluster that --ray found (RAY_ADDRESS, or one on this machine)")
        return True
    if address != "auto":
        _probe(address, min(_PROBE_TIMEOUT_S, timeout_s))
    error: list[BaseException] = []

    def join() -> None:
        try:
            ray.init(address=address, logging_level=_LOG_LEVEL)
        except BaseException as exc:  # handed to the caller's thread
            error.append(exc)

    worker = threading.Thread(target=join, name="ray-connect", daemon=True)
    worker.start()
    worker.join(timeout_s)
    if worker.is_alive():
        raise RunError(f"no Ray cluster answered at {address} within {timeout_s:g} s")
    if error:
        raise RunError(f"cannot connect to the Ray cluster at {address}: {error[0]}") from error[0]
    return True


def _no_cpus_for(num_cpus: int | None, cluster: str) -> None:
    """Refuses a CPU count for a cluster that has its own (it would be ignored)."""
    if num_cpus is not None:
        raise InputError(
            f"workers = {num_cpus} with {cluster}: a cluster has its own CPUs (workers sizes a new local one)"
        )


class RayBackend:
    """Runs each spec as a Ray task (1 CPU, retried once if its worker dies, then recorded as ``crash``)."""

    def __init__(
        self,
        address: str | None = None,
        *,
        num_cpus: int | None = None,
        timeout_s: float | None = None,
        run_fn: RunFn = simulate_run,
        connect_timeout_s: float = CONNECT_TIMEOUT_S,
    ) -> None:
        if address is not None and address != "auto":  # now, before the sweep folder is made (it kept a sweep.json)
            _probe(address, min(_PROBE_TIMEOUT_S, connect_timeout_s))
        self.address = address
        self.num_cpus = num_cpus
        self.timeout_s = timeout_s
        self.run_fn = run_fn
        self.connect_timeout_s = connect_timeout_s

    def results(self, specs: Iterable[RunSpec]) -> Iterator[RunRecord]:
        ray = import_ray()
        owned = connect(ray, self.address, num_cpus=self.num_cpus, timeout_s=self.connect_timeout_s)
        task = ray.remote(execute).options(num_cpus=1, max_retries=1, runtime_env={"env_vars": dict(WORKER_ENV)})
        pending = {task.remote(spec, self.timeout_s, self.run_fn): spec for spec in specs}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=min(_BATCH, len(pending)), timeout=1.0)
                for ref in ready:
                    spec = pending.pop(ref)
                    try:
                        record = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        record = crashed(spec, f"{type(exc).__name__}: {str(exc).splitlines()[0]}")
                    yield record
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if owned:
                ray.shutdown()
