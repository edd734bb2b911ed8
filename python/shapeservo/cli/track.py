"""``shapeservo track``: track a marker sheet in a video, an image folder or a camera."""

from __future__ import annotations

import argparse
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING

from shapeservo._io import atomic_file, check_output
from shapeservo.cli._recording import add_recording_arguments, recorder_from_args, recording_fps
from shapeservo.errors import InputError, RunError

if TYPE_CHECKING:
    import numpy as np

    from shapeservo.perception import TrackRun
    from shapeservo.template import Template

NAME = "track"
#: KLT: frames between two marker detections, unless --redetect-every says otherwise.
REDETECT = 10
HELP = "track a marker sheet in a video, an image folder or a camera"
EXAMPLE = "shapeservo track video.mp4 --template sheet.npz --camera camera.yaml --out shapes.npz --overlay out.mp4"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="video file, folder of images or camera index")
    p.add_argument("--template", required=True, help="template NPZ written by make-template (with NAME.json)")
    p.add_argument("--camera", required=True, help="camera file (.yaml or .json)")
    p.add_argument("--patches", help="NPZ with ids (k,) and points (k, 3) or (frames, k, 3) of gripped particles")
    p.add_argument(
        "--matcher",
        choices=["aruco", "klt"],
        default="aruco",
        help="aruco: detect markers in every frame; klt: follow them by optical flow",
    )
    p.add_argument(
        "--redetect-every", type=int, default=None, help=f"KLT: detect markers every N frames (default: {REDETECT})"
    )
    p.add_argument("--out", required=True, help="the tracked shapes, an .npz file (written when the run ends)")
    p.add_argument(
        "--overlay", metavar="FILE.mp4", help="write a video: the frame with the tracked mesh | a 3D view, legend"
    )
    p.add_argument("--fps", type=float, help="--overlay/--record frame rate (default: the video's own, else 30)")
    add_recording_arguments(p, video=False)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import logging

    from shapeservo.camera import Camera
    from shapeservo.perception import ArucoMatcher, KltMatcher, open_source, source_length, track_frames
    from shapeservo.printable import load_marker_template

    logging.basicConfig(level=logging.WARNING, format="shapeservo: warning: %(message)s")
    if args.redetect_every is not None and args.matcher != "klt":
        raise InputError("--redetect-every is for --matcher klt (aruco detects the markers in every frame)")
    if Path(args.out).suffix != ".npz":
        raise InputError(f"--out {args.out} must be an .npz file")
    outputs = [args.out] + ([args.overlay] if args.overlay else [])
    for option in ("overlay", "record"):
        other = getattr(args, option)
        if other and Path(other).absolute() == Path(args.out).absolute():
            raise InputError(f"--out and --{option} are the same file {args.out}: give each its own")
    check_output(args.out, overwrite=args.overwrite, kind="file")
    fps = _fps(args)
    recorder = recorder_from_args(args, fps=fps, video=args.overlay)  # checks --overlay / --record now
    template, spec = load_marker_template(args.template)
    camera = Camera.load(args.camera)
    known_ids, known_points = _patches(args.patches, template, args.source) if args.patches else (None, None)
    aruco = ArucoMatcher(spec)
    matcher: ArucoMatcher | KltMatcher = aruco
    if args.matcher == "klt":
        matcher = KltMatcher(aruco, redetect_every=REDETECT if args.redetect_every is None else args.redetect_every)
    outputs += [args.record] if args.record else []
    with ExitStack() as stack:
        tmp = stack.enter_context(atomic_file(args.out, overwrite=args.overwrite))
        frames = open_source(args.source)
        if camera.size is None and (args.overlay or args.record):
            raise InputError(f"camera file {args.camera} has no image size; --overlay and --record need it")
        print(f"tracking {args.source}; writes {' and '.join(outputs)} when the run ends")  # once it opened
        from shapeservo.viz.records import publishing
        from shapeservo.viz.scene import scene_for_tracking

        recorder.start(scene_for_tracking(template, camera, fps=fps, image_size=camera.size or (0, 0)))
        stack.enter_context(publishing(recorder))  # written with --out, or not at all
        total = source_length(args.source)
        result = track_frames(
            frames,
            template,
            camera,
            matcher,
            known_ids=known_ids,
            known_points=known_points,
            progress=not args.quiet,
            total=total,
            recorder=recorder,
        )
        if total is not None and len(result.ok) < total:
            print(
                f"shapeservo: warning: {args.source} declares {total} frames; {len(result.ok)} could be read "
                "(a truncated or damaged file?)",
                file=sys.stderr,
            )
        _summary(result)
        result.write_npz(tmp)
    print(f"wrote {' and '.join(outputs)}")
    return 0


def _fps(args: argparse.Namespace) -> float:
    """--fps, else the frame rate the video declares, else 30."""
    import cv2

    if args.fps is not None:
        return recording_fps(args)
    source = str(args.source)
    if not source.isdigit() and Path(source).is_file():
        from shapeservo.perception import opencv_quiet

        with opencv_quiet():  # a damaged file is refused by the run itself, in one line
            cap = cv2.VideoCapture(source)
        fps = cap.get(cv2.CAP_PROP_FPS) if cap.isOpened() else 0.0
        cap.release()
        if fps > 0:
            return float(fps)
    return 30.0


def _summary(result: TrackRun) -> None:
    """Prints the frame counts; a run where no frame was tracked is a RunError (nothing is written)."""
    import numpy as np

    bad, lost = int((~result.ok).sum()), int(result.lost.sum())
    print(
        f"{len(result.ok)} frames, {bad} flagged without a tracked shape ({lost} of them lost by the tracker: "
        f"the shape did not explain the matches); particles seen per frame: "
        f"median {int(np.median(result.n_seen))}, min {int(result.n_seen.min())}"
    )
    if not result.ok.any():
        first = next((f for f in result.flags if f), "no usable match")
        raise RunError(f"no frame of the {len(result.ok)} was tracked (first frame: {first}); nothing written")


def _patches(path: str, template: Template, source: str) -> tuple[np.ndarray, np.ndarray]:
    """The gripped particles of ``--patches``, checked against the template and the source's length."""
    import numpy as np

    from shapeservo._load import read_npz
    from shapeservo._validate import float_array, id_array
    from shapeservo.perception import source_length

    data = read_npz(path, "patches file")
    if "ids" not in data or "points" not in data:
        raise InputError(f"patches file {path} must hold ids (k,) and points (k, 3) or (frames, k, 3)")
    ids = id_array(f"patches file {path}: ids", data["ids"], template.n)
    pts = np.asarray(data["points"])
    shape = (len(ids), 3) if pts.ndim != 3 else (None, len(ids), 3)
    pts = float_array(f"patches file {path}: points", pts, shape)
    if pts.ndim == 3:
        frames = source_length(source)
        if frames is None:
            raise InputError(f"patches file {path} has per-frame points but {source} has no known frame count")
        if len(pts) < frames:
            raise InputError(f"patches file {path} has points for {len(pts)} frames; {source} has {frames}")
    return ids, pts
