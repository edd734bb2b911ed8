"""Opening recordings: check that a file is a complete Rerun recording, serve Rerun's web viewer on 127.0.0.1."""

from __future__ import annotations

import errno
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from shapeservo.errors import InputError, RunError
from shapeservo.viz.rerun_recorder import import_rerun

__all__ = [
    "Viewer",
    "check_display",
    "check_port",
    "check_recording",
    "free_port",
    "serve_web",
    "spawn_viewer",
    "stop",
    "web_url",
]

HOST = "127.0.0.1"


def check_recording(path: str | Path) -> Path:
    """``path`` if it is a complete Rerun recording; an :class:`InputError` in one line otherwise."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"recording {p} does not exist or is not a file")
    fault = recording_fault(p)
    if fault is not None:
        raise InputError(f"{p} {fault}")
    return p


def recording_fault(path: Path) -> str | None:
    """What is wrong with the Rerun recording file ``path`` (a predicate: "is truncated ..."), or None
    when it reads back whole."""
    import_rerun()
    from rerun.chunk import RrdReader

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            stores = RrdReader(path).recordings()
        except (RuntimeError, OSError, ValueError) as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            return f"is not a Rerun recording (.rrd): {first}"
    if any("no footer" in str(w.message) for w in caught):
        return "is truncated (no footer: the writer stopped before closing it)"
    if not stores:
        return "holds no recording"
    return None


def check_port(port: int, what: str) -> None:
    """Refuses a port outside 1-65535 or already in use on 127.0.0.1, suggesting a free one."""
    if not 1 <= port <= 65535:
        raise InputError(f"{what} = {port} is out of range: 1-65535")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((HOST, port))
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE:
                raise InputError(f"{what} = {port}: cannot listen on {HOST}:{port} ({exc.strerror})") from exc
            raise InputError(f"{what} = {port} is in use on {HOST}; try {what} {free_port(port + 1)}") from exc


def free_port(start: int) -> int:
    """The first port from ``start`` on that nothing listens on at 127.0.0.1."""
    for port in range(start, min(start + 200, 65536)):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((HOST, port))
            except OSError:
                continue
            return port
    raise RunError(f"no free port on {HOST} from {start} on")


def web_url(port: int, grpc_port: int) -> str:
    """The address that opens the web viewer on the recording served at ``grpc_port``."""
    source = quote(f"rerun+http://{HOST}:{grpc_port}/proxy", safe="")
    return f"http://{HOST}:{port}/?url={source}"


def serve_web(path: Path, *, port: int, grpc_port: int, timeout_s: float = 30.0) -> subprocess.Popen[bytes]:
    """Starts ``python -m rerun --serve-web`` on 127.0.0.1 and returns it once both ports answer."""
    cmd = [sys.executable, "-m", "rerun", "--serve-web", "--bind", HOST]
    cmd += ["--web-viewer-port", str(port), "--port", str(grpc_port), str(path)]
    # a file, not a pipe: a chatty server never blocks on a full pipe; closed with the process
    log = tempfile.TemporaryFile()  # noqa: SIM115
    # its own session: stop() ends the launcher and the viewer binary it starts, together
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log.seek(0)
            err = log.read().decode(errors="replace").strip().splitlines()
            raise RunError(f"the Rerun web viewer stopped at start: {err[-1] if err else proc.returncode}")
        if _listening(port) and _listening(grpc_port):
            return proc
        time.sleep(0.2)
    proc.terminate()
    raise RunError(f"the Rerun web viewer did not start within {timeout_s:g} s")


@dataclass(frozen=True)
class Viewer:
    """A native Rerun viewer started by :func:`spawn_viewer`, listening for recordings at ``url``."""

    url: str
    process: subprocess.Popen[bytes]


def check_display() -> None:
    """Refuses to start a native viewer on a Linux machine without a display (X11 or Wayland)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RunError("the Rerun viewer needs a display: DISPLAY and WAYLAND_DISPLAY are unset")


def spawn_viewer(*, timeout_s: float = 20.0) -> Viewer:
    """Starts the native viewer (``python -m rerun``, the binary that comes with rerun-sdk, so no ``rerun``
    on PATH is needed) on a free port; a RunError in one line when it cannot open a window."""
    check_display()
    port = free_port(9876)
    log = tempfile.TemporaryFile()  # noqa: SIM115 (lives as long as the viewer)
    cmd = [sys.executable, "-m", "rerun", "--bind", HOST, "--port", str(port)]
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log.seek(0)
            text = log.read().decode(errors="replace")
            lines = [ln.strip() for ln in text.splitlines() if "rror" in ln]
            why = "no display: DISPLAY and WAYLAND_DISPLAY are unset" if "DISPLAY" in text else ""
            why = why or (lines[-1][-160:] if lines else f"exit code {proc.returncode}")
            raise RunError(f"the Rerun viewer exited at start: {why}")
        if _listening(port) and _still_running(proc, grace_s=1.0):  # it listens before it opens its window
            return Viewer(f"rerun+http://{HOST}:{port}/proxy", proc)
        time.sleep(0.2)
    stop(proc)
    raise RunError(f"the Rerun viewer did not start within {timeout_s:g} s")


def _still_running(proc: subprocess.Popen[bytes], *, grace_s: float) -> bool:
    time.sleep(grace_s)
    return proc.poll() is None


def stop(proc: subprocess.Popen[bytes]) -> None:
    """Ends a server started by :func:`serve_web` (its whole process group)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _listening(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        return s.connect_ex((HOST, port)) == 0
