"""``shapeservo calibrate-handeye``: the camera's pose from board views and the robot's poses (FK).

The poses file (JSON) holds, for the images in sorted name order, either ``"q"`` (one joint
vector per image; the pose is the forward kinematics of ``--robot``) or ``"base_from_ee"`` (one
4x4 per image).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from shapeservo.cli._common import add_charuco_options, charuco_options

if TYPE_CHECKING:
    import numpy as np

NAME = "calibrate-handeye"
#: ChArUco marker side (m) of the default board (7 x 5 squares of 40 mm).
HANDEYE_MARKER = 0.03
#: A median position residual above this is reported as a likely wrong setting (a good calibration of
#: rendered views: under 1 mm; of a real cell, a few mm).
SUSPECT_RESIDUAL_MM = 10.0
HELP = "hand-eye calibration from ChArUco/chessboard views and robot poses (writes world_from_camera or ee_from_camera)"
EXAMPLE = "shapeservo calibrate-handeye views/ --poses poses.json --robot panda --camera camera.yaml --out handeye.json"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", help="folder of board images (sorted by name, one per robot pose)")
    p.add_argument("--poses", required=True, help="JSON with 'q' (joint vectors) or 'base_from_ee' (4x4s)")
    p.add_argument("--camera", required=True, help="camera file (shapeservo calibrate)")
    p.add_argument(
        "--mode",
        choices=["eye-to-hand", "eye-in-hand"],
        default="eye-to-hand",
        help="eye-to-hand: fixed camera, board in the gripper; eye-in-hand: camera on the arm",
    )
    p.add_argument("--robot", choices=["kuka_lwr", "panda"], default=None, help="arm model for 'q' poses")
    p.add_argument("--board", choices=["chessboard", "charuco"], default="charuco", help="board type")
    p.add_argument("--cols", type=int, default=7, help="squares across (not inner corners)")
    p.add_argument("--rows", type=int, default=5, help="squares down")
    p.add_argument("--square", type=float, default=0.04, help="square side in metres")
    add_charuco_options(p, marker=HANDEYE_MARKER)
    p.add_argument("--method", choices=["shah", "li"], default="shah", help="OpenCV's robot-world/hand-eye method")
    p.add_argument("--out", required=True, help="hand-eye file to write (.json)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")


def _poses(path: str, robot: str | None, n: int) -> list[np.ndarray]:

    from shapeservo._load import read_json
    from shapeservo._validate import float_array
    from shapeservo.errors import InputError
    from shapeservo.robots import Arm, _check_se3

    data = read_json(path, "poses file")
    if not isinstance(data, dict) or ("q" in data) == ("base_from_ee" in data):
        raise InputError(f"poses file {path}: give exactly one of the keys 'q' and 'base_from_ee'")
    if "base_from_ee" in data:
        raw = data["base_from_ee"]
        if not isinstance(raw, list) or len(raw) != n:
            got = f"{len(raw)} entries" if isinstance(raw, list) else type(raw).__name__
            raise InputError(f"poses file {path}: base_from_ee must be {n} 4x4 matrices (one per image), got {got}")
        # each a rigid transform: a scaled, sheared or reflected rotation was solved with and written
        return [_check_se3(m, f"poses file {path}: base_from_ee[{i}]") for i, m in enumerate(raw)]
    if robot is None:
        raise InputError("poses given as joint vectors 'q' need --robot (kuka_lwr or panda)")
    arm = Arm.kuka_lwr(name="arm") if robot == "kuka_lwr" else Arm.panda(name="arm")
    q = float_array(f"poses file {path}: q", data["q"], (None, None))
    if q.shape != (n, arm.nq):
        raise InputError(f"poses file {path}: q must be {n} finite vectors of {arm.nq} joints, got {q.shape}")
    return [arm.fk(qi) for qi in q]


def run(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from shapeservo._io import check_output
    from shapeservo.calibration import Board, load_camera
    from shapeservo.cell.handeye import calibrate_handeye
    from shapeservo.errors import InputError
    from shapeservo.perception import open_source

    marker, dictionary = charuco_options(args, marker=HANDEYE_MARKER)
    if Path(args.out).suffix.lower() != ".json":  # the file is JSON whatever its name says
        raise InputError(f"--out {args.out} must be a .json file")
    check_output(args.out, overwrite=args.overwrite, kind="file")
    if not Path(args.images).is_dir():
        raise InputError(f"images = {args.images!r} must be a folder of board images")
    camera = load_camera(args.camera)
    board = Board(args.board, args.cols, args.rows, args.square, marker, dictionary)
    images = list(open_source(args.images))
    unreadable = [name for name, img in images if img is None]
    if unreadable:  # each image has its pose: one dropped would pair every later image with the wrong one
        shown = ", ".join(unreadable[:5]) + (f" and {len(unreadable) - 5} more" if len(unreadable) > 5 else "")
        raise InputError(f"cannot read {len(unreadable)} of the {len(images)} images in {args.images}: {shown}")
    gray = [
        (n, img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)) for n, img in images if img is not None
    ]
    poses = _poses(args.poses, args.robot, len(gray))
    he, dropped = calibrate_handeye(gray, poses, board, camera, mode=args.mode, method=args.method)
    for name in dropped:
        print(f"shapeservo: warning: board not found in {name}; view dropped")
    for r in he.residuals:
        print(f"{r.name}: {r.position_mm:.3f} mm, {r.rotation_deg:.4f} deg, reprojection {r.reprojection_px:.3f} px")
    pos = [r.position_mm for r in he.residuals]
    print(f"{len(he.residuals)} views; residual median {np.median(pos):.3f} mm, max {max(pos):.3f} mm")
    if np.median(pos) > SUSPECT_RESIDUAL_MM:
        print(
            f"shapeservo: warning: a median residual of {np.median(pos):.1f} mm says the views and poses disagree: "
            "check --mode, the board's --square (and --marker), the poses' units (metres) and their order"
        )
    he.save(args.out, overwrite=args.overwrite)
    print(f"wrote {args.out} ({he.key})")
    return 0
