"""The recording options shared by ``simulate`` and ``track`` (--record, --view, --connect, --video)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from shapeservo.viz import Recorder

__all__ = ["FPS", "add_recording_arguments", "recorded", "recorder_from_args", "recording_fps"]

#: Frames per second of a simulation's video and recording: iterations per simulated second.
FPS = 10.0


def add_recording_arguments(p: argparse.ArgumentParser, *, video: bool, overwrite: bool = True) -> None:
    """Adds --record, --view, --connect (and --video, --fps; --overwrite unless the command has one)."""
    g = p.add_argument_group('recording (Rerun: pip install "shapeservo[viz]")')
    g.add_argument("--record", metavar="FILE.rrd", help="write a Rerun recording of the run")
    g.add_argument("--view", action="store_true", help="stream the run to a Rerun viewer as it goes (spawned)")
    g.add_argument(
        "--connect",
        metavar="URL",
        help="stream to a Rerun viewer already running at URL (e.g. rerun+http://127.0.0.1:9876/proxy)",
    )
    if video:
        g.add_argument("--video", metavar="FILE.mp4", help="write an MP4: camera view | 3D view, errors, legend")
        g.add_argument(
            "--fps",
            type=float,
            default=None,
            help=f"frame rate of the video and the recording: iterations per simulated second (default: {FPS})",
        )
    if overwrite:
        g.add_argument("--overwrite", action="store_true", help="replace existing output files")


def recorded(args: argparse.Namespace, *extra: str) -> bool:
    """Whether any recording option (or one of the ``extra`` options, e.g. ``overlay``) is given."""
    names = ("record", "view", "connect", "video", *extra)
    return any(getattr(args, name, None) for name in names)


def recording_fps(args: argparse.Namespace, default: float = FPS) -> float:
    """--fps (> 0), refused without a video or recording to set it for; else ``default``."""
    from shapeservo.errors import InputError

    if args.fps is None:
        return default
    if not recorded(args, "overlay"):
        raise InputError(f"--fps {args.fps} sets the frame rate of a video or recording; none is asked for")
    if not args.fps > 0:
        raise InputError(f"--fps = {args.fps} is out of range: > 0")
    return float(args.fps)


def recorder_from_args(args: argparse.Namespace, *, fps: float, video: str | None = None) -> Recorder:
    """The recorder for the parsed options; refuses an unwritable or existing output path now."""
    from shapeservo.viz import open_recorder

    return open_recorder(
        record=args.record,
        view=args.view,
        connect=args.connect,
        video=video if video is not None else getattr(args, "video", None),
        fps=fps,
        overwrite=args.overwrite,
    )
