"""Recordings, live views and videos of runs.

A loop calls one :class:`Recorder` (``start`` / ``record`` per iteration / ``close``) and knows
nothing of Rerun or OpenCV: :class:`NullRecorder` (the default) records nothing,
:class:`~shapeservo.viz.rerun_recorder.RerunRecorder` writes a .rrd or streams to a viewer
(needs ``pip install "shapeservo[viz]"``), :class:`~shapeservo.viz.video.VideoRecorder`
writes an MP4 and :class:`TeeRecorder` feeds several. Entity paths and colours: docs/viewing.md.
"""

from __future__ import annotations

from pathlib import Path

from shapeservo.errors import InputError
from shapeservo.viz.records import ArmView, Frame, NullRecorder, Recorder, Scene, TeeRecorder

__all__ = ["ArmView", "Frame", "NullRecorder", "Recorder", "Scene", "TeeRecorder", "open_recorder"]


def open_recorder(
    *,
    record: str | Path | None = None,
    view: bool = False,
    connect: str | None = None,
    video: str | Path | None = None,
    fps: float = 10.0,
    overwrite: bool = False,
) -> Recorder:
    """The recorder for the command-line options; every output path is checked now, before the run.

    ``record``: a .rrd file; ``view``: stream to a viewer (spawned, or the one at ``connect``,
    e.g. ``rerun+http://127.0.0.1:9876/proxy``); ``video``: an MP4 at ``fps``.
    """
    if record is not None and video is not None and Path(record).absolute() == Path(video).absolute():
        raise InputError(f"the recording and the video are the same file {record}: give each its own")
    recorders: list[Recorder] = []
    if video is not None:
        from shapeservo.viz.video import VideoRecorder

        recorders.append(VideoRecorder(video, fps=fps, overwrite=overwrite))
    if record is not None or view or connect is not None:
        from shapeservo.viz.rerun_recorder import RerunRecorder

        if record is not None:
            recorders.append(RerunRecorder(record, overwrite=overwrite))
        if view or connect is not None:
            recorders.append(RerunRecorder(spawn=connect is None, connect=connect))
    if not recorders:
        return NullRecorder()
    return recorders[0] if len(recorders) == 1 else TeeRecorder(recorders)
