"""Exceptions raised by shapeservo: one hierarchy with :class:`ShapeServoError` at its root.

* :class:`InputError` (also a ``ValueError``): bad input, refused before any work is done — wrong
  shapes or dtypes, non-finite numbers, out-of-range ids, degenerate geometry, a malformed file.
* :class:`RunError` (also a ``RuntimeError``): a run-time failure of valid input — the tracker
  diverged or lost the object, an arm cannot reach its target, a world blew up, a tracker is in use
  by another thread, a robot link that failed or sent a malformed message, a command refused by a
  safety check, a camera that stopped delivering frames, an output that could not be written (the disk
  full, the file system read-only: :class:`OutputError`), a call the machine has too little memory for
  (:class:`OutOfMemoryError`, also a ``MemoryError``), or an internal error (a bug) in the Rust core.

The Rust core's errors are mapped onto these classes by the binding
(``pyo3::import_exception!``), so Python and Rust raise the same types. Catch
``ShapeServoError`` to catch everything the package raises on purpose.
"""

from __future__ import annotations

__all__ = [
    "CameraError",
    "IkError",
    "InputError",
    "InternalError",
    "OutOfMemoryError",
    "OutputError",
    "RobotLinkError",
    "RunError",
    "SafetyStopError",
    "ShapeServoError",
    "Terminated",
    "TrackerBusyError",
    "TrackingDivergedError",
    "TrackingLostError",
    "UnreachableError",
    "WorldError",
]


class ShapeServoError(Exception):
    """The root of every exception shapeservo raises on purpose."""


class InputError(ShapeServoError, ValueError):
    """Bad input: wrong shapes, non-finite numbers, out-of-range ids, degenerate geometry, malformed files."""


class UnreachableError(InputError):
    """A scenario pose that an arm cannot reach (inverse kinematics finds no solution from its seed)."""


class RunError(ShapeServoError, RuntimeError):
    """A run-time failure of valid input."""


class IkError(RunError):
    """Inverse kinematics failed: unreachable target, singular configuration or joint limits."""


class TrackingDivergedError(RunError):
    """The shape tracker did not converge to a finite shape."""


class TrackingLostError(RunError):
    """The tracked shape no longer explains the matches (see ``TrackResult.lost``)."""


class TrackerBusyError(RunError):
    """A tracker was called from a second thread while a call on it was still running."""


class WorldError(RunError):
    """A simulated world blew up (non-finite or exploding velocities) or did not settle."""


class InternalError(RunError):
    """An internal error (a bug) in the Rust core: please report it."""


class RobotLinkError(RunError):
    """A robot link failed: no reply before the deadline, a refused command, a malformed or oversized message."""


class SafetyStopError(RunError):
    """A command was refused by a safety check (joint or velocity limit, workspace box) and never sent."""


class OutputError(RunError):
    """An output could not be written: the disk or quota is full, the file system is read-only or failed.
    The output is left absent (atomic outputs); ``__cause__`` holds the ``OSError``."""


class OutOfMemoryError(RunError, MemoryError):
    """The Rust core could not allocate what a call needs (the refinement of a very large template: its
    sparse factor grows like n^1.5); nothing was changed. Also a ``MemoryError``."""


class CameraError(RunError):
    """A camera stopped delivering frames, or a frame came later than its deadline."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, a batch scheduler's time limit, ``timeout``) in the ``shapeservo`` program or a
    sweep, or SIGHUP in the program (its terminal closed; not under ``nohup``, which ignores it): raised
    where the program is, so that every output being written is removed as on Ctrl-C (the default
    action ended the process at once and left the temporaries of atomic outputs behind). Not a
    ShapeServoError: a ``KeyboardInterrupt``, which the command line reports with exit status 128 plus
    the signal's number (143 for SIGTERM, 129 for SIGHUP). ``signum``: the signal."""

    def __init__(self, signum: int = 15) -> None:
        super().__init__(signum)
        self.signum = signum
