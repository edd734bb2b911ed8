"""Where sweep.png is drawn: in a process forked at the start of a sweep, else in the driver.

Importing matplotlib costs about 0.3 s of CPU, as much as a couple of a4-sheet runs. While
the driver imports and validates (one core busy, the others idle), a :class:`Drawer` process
forked from it before it imports NumPy (this module imports nothing heavy) imports matplotlib
on the idle core, builds the figure without its data (panels, labels, titles: the combinations
and the seed count are known before any run), lays it out once and waits; at the end the
driver sends it the summary and the error curves, and it adds the data and writes the figure.
Where forking is not safe (:func:`~shapeservo.sweep.procs.fork_is_safe`) the driver imports
matplotlib in a background thread while the runs compute elsewhere, and draws itself.
``--workers 1`` (the runs in the driver's process, one core) uses neither: it draws at the end.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import threading
from collections.abc import Mapping
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING

from shapeservo.errors import RunError, ShapeServoError
from shapeservo.sweep.procs import forking

if TYPE_CHECKING:
    from shapeservo._validate import FloatArray
    from shapeservo.sweep.summary import Layout, SweepSummary

__all__ = ["Drawer", "prefetch"]


def _import_matplotlib() -> None:
    with contextlib.suppress(ImportError):  # reported when drawing
        import matplotlib.backends.backend_agg
        import matplotlib.figure  # noqa: F401


def prefetch() -> None:
    """Imports matplotlib in a background thread of this process (the runs compute elsewhere meanwhile)."""
    threading.Thread(target=_import_matplotlib, name="shapeservo-plot-imports", daemon=True).start()


def _serve(conn: Connection, layout: Layout | None) -> None:
    """The drawing process: imports matplotlib and builds the figure of ``layout``, then draws the one
    figure it is sent (or exits on EOF)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's; it ends this process
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # so is a closed terminal
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # the driver's terminate() ends it (no inherited handler)
    _import_matplotlib()
    frame = None
    with contextlib.suppress(ImportError):  # reported when drawing
        from shapeservo.sweep.plots import Frame

        frame = Frame(layout, warm=True) if layout is not None else None
    try:
        summary, curves, path = conn.recv()
    except EOFError:  # the driver finished without a figure to draw, or is gone
        return
    try:
        from shapeservo.sweep.plots import draw
        from shapeservo.sweep.summary import Layout

        if frame is not None and frame.layout == Layout.of(summary):
            frame.finish(summary, curves, path)
        else:
            draw(summary, curves, path)
        conn.send(None)
    except ShapeServoError as exc:  # one that names its output (a full disk: OutputError), raised as it is
        conn.send(exc)
    except Exception as exc:  # handed to the driver, which raises it
        conn.send(f"{type(exc).__name__}: {exc}")


class Drawer:
    """A forked process that imports matplotlib now, builds the figure of ``layout`` (if given) and draws
    sweep.png when asked (:meth:`draw`); create it only where :func:`~shapeservo.sweep.procs.fork_is_safe`."""

    def __init__(self, layout: Layout | None = None) -> None:
        context = multiprocessing.get_context("fork")
        self._conn, child = context.Pipe()
        self._proc = context.Process(target=_serve, args=(child, layout), name="shapeservo-sweep-drawer", daemon=True)
        with forking():
            self._proc.start()
        child.close()

    def draw(self, summary: SweepSummary, error_curves_mm: Mapping[str, FloatArray], path: Path) -> None:
        """Has the process write the figure to ``path``; raises what it raised."""
        self._conn.send((summary, dict(error_curves_mm), path))
        try:
            error = self._conn.recv()
        except EOFError:
            error = "the drawing process died"
        self.close()
        if isinstance(error, ShapeServoError):
            raise error
        if error is not None:
            raise RunError(f"drawing {path}: {error}")

    def close(self) -> None:
        """Ends the process: after :meth:`draw` it is exiting; without one (bad input, nothing to draw,
        Ctrl-C) it may still be importing, and nothing of it is needed."""
        self._conn.close()
        self._proc.terminate()
        self._proc.join()
