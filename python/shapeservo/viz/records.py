"""What a recorder is given: the static :class:`Scene` once, one :class:`Frame` per iteration or video frame.

Every array is in the camera frame (metres) unless its name says otherwise, so a loop hands
over what it already has; the recorders place the camera in the world with
``Scene.world_from_camera``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from numpy.typing import NDArray

from shapeservo._validate import FloatArray, IntArray

__all__ = ["ArmView", "Frame", "NullRecorder", "Recorder", "Scene", "TeeRecorder", "publishing"]


@dataclass(frozen=True)
class ArmView:
    """One robot arm as the viewers draw it.

    ``urdf`` is the model file (Rerun loads its geometry), ``joint_names`` the URDF joints in the
    order of ``Frame.qs[i]``, ``world_from_base`` the base pose, ``points_ee`` the gripped patch's
    particles in the end-effector frame (metres), ``joint_origins`` a function from joint angles to
    the (j, 3) joint origins in the base frame (the video's stick figure).
    """

    name: str
    urdf: Path
    joint_names: tuple[str, ...]
    world_from_base: FloatArray
    points_ee: FloatArray
    joint_origins: Callable[[FloatArray], FloatArray] | None = None


@dataclass(frozen=True)
class Scene:
    """What does not change during a run: the template's triangles, the camera, the arms, the goal."""

    name: str
    triangles: IntArray
    camera_K: FloatArray  # noqa: N815 (the paper's K)
    image_size: tuple[int, int]
    world_from_camera: FloatArray
    arms: tuple[ArmView, ...] = ()
    desired: FloatArray | None = None
    desired_inferred: FloatArray | None = None
    tolerance_mm: float | None = None
    #: ``"iteration"`` (simulate) or ``"frame"`` (track); the sequence timeline's name.
    timeline: str = "iteration"
    #: Seconds between two frames on the ``sim_time`` (or ``video_time``) timeline.
    period_s: float = 0.1
    time_name: str = "sim_time"


@dataclass
class Frame:
    """One iteration (or video frame). ``None`` marks what this source does not have (no truth in ``track``)."""

    index: int
    tracked: FloatArray | None
    true: FloatArray | None = None
    predicted: FloatArray | None = None
    image: NDArray[Any] | None = None  # the source frame as it came (gray or BGR; any pixel type)
    #: Detected or matched pixels (m, 2) and the particle ids they belong to (m,).
    pixels: FloatArray | None = None
    ids: IntArray | None = None
    #: Joint angles per arm (radians), in ``ArmView.joint_names`` order.
    qs: Sequence[FloatArray] = ()
    #: (arms, 4, 4) end-effector poses in the camera frame.
    camera_from_ee: FloatArray | None = None
    #: Per-iteration numbers, keyed by their entity path (``errors/servo_max_mm``, ``timing/loop_ms``).
    scalars: dict[str, float] = field(default_factory=dict)


class Recorder(Protocol):
    """What a loop calls: ``start`` once before the first frame, ``record`` per frame, ``close`` at the end."""

    def start(self, scene: Scene) -> None: ...

    def record(self, frame: Frame) -> None: ...

    def close(self) -> None: ...


class NullRecorder:
    """Records nothing (the default): the loop calls it without checking for ``None``."""

    def start(self, scene: Scene) -> None:
        pass

    def record(self, frame: Frame) -> None:
        pass

    def close(self) -> None:
        pass

    def discard(self) -> None:
        pass


@contextmanager
def publishing(recorder: Recorder) -> Iterator[Recorder]:
    """Ends ``recorder`` with the block: :meth:`close` (the file renamed into place) when the block ends
    normally, ``discard()`` (nothing written; a recorder without it is closed) when an exception or
    Ctrl-C ends it, so that a command's recording or video is published with its other outputs or
    not at all."""
    try:
        yield recorder
    except BaseException:
        with suppress(Exception):  # the exception that ended the block is the one to report
            discard(recorder)
        raise
    recorder.close()


def discard(recorder: Recorder) -> None:
    """Ends ``recorder`` without publishing: its ``discard()``, or ``close()`` for a recorder without one."""
    end = getattr(recorder, "discard", None)
    end() if end is not None else recorder.close()


class TeeRecorder:
    """Hands every call on to several recorders (a recording and a video of the same run)."""

    def __init__(self, recorders: Sequence[Recorder]) -> None:
        self._recorders = tuple(recorders)

    def start(self, scene: Scene) -> None:
        for r in self._recorders:
            r.start(scene)

    def record(self, frame: Frame) -> None:
        for r in self._recorders:
            r.record(frame)

    def close(self) -> None:
        errors: list[BaseException] = []
        for r in self._recorders:
            try:
                r.close()
            except Exception as exc:  # every recorder gets closed; the first failure is raised after
                errors.append(exc)
        if errors:
            raise errors[0]

    def discard(self) -> None:
        for r in self._recorders:
            discard(r)
