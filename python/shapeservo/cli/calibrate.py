"""``shapeservo calibrate``: camera calibration from chessboard or ChArUco views."""

from __future__ import annotations

import argparse
import sys

from shapeservo._io import check_output
from shapeservo.cli._common import add_charuco_options, add_output, charuco_options

NAME = "calibrate"
HELP = "camera calibration from chessboard or ChArUco views"
EXAMPLE = "shapeservo calibrate views/*.png --board chessboard --cols 10 --rows 7 --square 0.025 --out camera.yaml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="+", help="image files, each a view of the whole board")
    p.add_argument("--board", choices=["chessboard", "charuco"], default="chessboard", help="board type")
    p.add_argument("--cols", type=int, default=10, help="squares across (not inner corners: a 10 x 7 board has 9 x 6)")
    p.add_argument("--rows", type=int, default=7, help="squares down (see --cols)")
    p.add_argument("--square", type=float, default=0.025, help="square side in metres")
    add_charuco_options(p, marker=None)
    p.add_argument(
        "--free-k3", action="store_true", help="fit the r^6 distortion term k3 too (default: k3 = 0; see calibrate())"
    )
    add_output(p, "camera file (.yaml, .yml, .xml or .json)", required=True)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from shapeservo.calibration import LOW_TILT_SPREAD_DEG, Board, calibrate, save_camera

    marker, dictionary = charuco_options(args, marker=None)
    check_output(args.out, overwrite=args.overwrite, kind="file")
    board = Board(args.board, args.cols, args.rows, args.square, marker, dictionary)
    result = calibrate(args.images, board, names=args.images, free_k3=args.free_k3, progress=not args.quiet)
    for name in result.rejected:
        print(f"shapeservo: warning: board not found in {name}; view refused", file=sys.stderr)
    save_camera(result.camera, args.out, rms=result.rms, overwrite=args.overwrite)
    print(
        f"used {len(result.used)} of {len(args.images)} views; reprojection RMS {result.rms:.4f} px; "
        f"the board's normals {result.tilt_spread_deg:.1f} deg apart at most"
    )
    if result.tilt_spread_deg < LOW_TILT_SPREAD_DEG:
        print(
            f"shapeservo: warning: views tilted less than {LOW_TILT_SPREAD_DEG:g} deg from each other leave the "
            "focal length uncertain by a few percent; add views with the board tilted 20-45 deg",
            file=sys.stderr,
        )
    print(result.camera)
    print(f"wrote {args.out}")
    return 0
