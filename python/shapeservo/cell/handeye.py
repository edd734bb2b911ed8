"""Hand-eye calibration from views of a calibration board and the robot's poses (forward kinematics).

Two set-ups, one equation ``A_i X = Z B_i`` solved by OpenCV's ``calibrateRobotWorldHandEye``
(Shah's or Li's method), with ``A_i = camera_from_board_i`` measured by PnP on the board's
detected corners:

* ``eye-to-hand``: the camera is fixed, the board is held by the gripper.
  ``camera_from_board_i = camera_from_base @ base_from_ee_i @ ee_from_board``, so
  ``B_i = base_from_ee_i``, ``Z = camera_from_base`` and ``X = board_from_ee``. Written:
  ``world_from_camera = world_from_base @ inv(camera_from_base)``.
* ``eye-in-hand``: the camera is on the gripper, the board is fixed in the world.
  ``camera_from_board_i = camera_from_ee @ ee_from_base_i @ base_from_board``, so
  ``B_i = ee_from_base_i``, ``Z = camera_from_ee`` and ``X = board_from_base``. Written:
  ``ee_from_camera``.

Each view's residual compares the measured board pose with the one the solution predicts
(position mm, rotation deg) and reprojects the board's corners through it (RMS px).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import cv2
import numpy as np

from shapeservo._io import atomic_file, write_json
from shapeservo._load import read_json
from shapeservo._validate import FloatArray
from shapeservo.calibration import Board
from shapeservo.camera import Camera
from shapeservo.errors import InputError

if TYPE_CHECKING:
    from cv2.typing import MatLike

__all__ = ["BoardView", "HandEye", "board_view", "calibrate_handeye", "load_handeye", "solve_handeye"]

KIND = "shapeservo-handeye"
Mode = Literal["eye-to-hand", "eye-in-hand"]
_METHODS = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}


def _pose(r: np.ndarray, t: np.ndarray) -> FloatArray:
    out = np.eye(4)
    out[:3, :3] = cv2.Rodrigues(r)[0] if np.size(r) == 3 else np.asarray(r).reshape(3, 3)
    out[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return out


def _inv(t: FloatArray) -> FloatArray:
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def _split(poses: Sequence[FloatArray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Rotations (3, 3) and translations (3, 1), contiguous, as OpenCV's hand-eye functions want them."""
    return [np.ascontiguousarray(t[:3, :3]) for t in poses], [np.ascontiguousarray(t[:3, 3:4]) for t in poses]


def _angle_deg(r: FloatArray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


@dataclass(frozen=True)
class BoardView:
    """One view: the board's corners (object (k, 3) m, image (k, 2) px) and its PnP pose ``camera_from_board``."""

    name: str
    object_points: FloatArray
    image_points: FloatArray
    camera_from_board: FloatArray


def board_view(image: MatLike, board: Board, camera: Camera, *, name: str) -> BoardView | None:
    """Detects the board in a gray image and solves its pose (None when it is not found)."""
    found = board.detect(image)
    if found is None:
        return None
    obj, img = found
    dist = np.zeros(5) if camera.dist is None else np.asarray(camera.dist)
    ok, rvec, tvec = cv2.solvePnP(obj, img, np.asarray(camera.K), dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, np.asarray(camera.K), dist, rvec, tvec)
    return BoardView(name, obj, img, _pose(rvec, tvec))


@dataclass(frozen=True)
class ViewResidual:
    name: str
    position_mm: float
    rotation_deg: float
    reprojection_px: float


@dataclass(frozen=True)
class HandEye:
    """A hand-eye solution: ``camera_pose`` is ``world_from_camera`` (eye-to-hand) or ``ee_from_camera``."""

    mode: Mode
    camera_pose: FloatArray
    board_pose: FloatArray
    method: str
    residuals: list[ViewResidual] = field(default_factory=list)
    world_from_base: FloatArray = field(default_factory=lambda: np.eye(4))

    @property
    def key(self) -> str:
        return "world_from_camera" if self.mode == "eye-to-hand" else "ee_from_camera"

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": KIND,
            "version": 1,
            "mode": self.mode,
            "method": self.method,
            self.key: self.camera_pose,
            "board_from_ee" if self.mode == "eye-to-hand" else "board_from_base": self.board_pose,
            "world_from_base": self.world_from_base,
            "residuals": [vars(r) for r in self.residuals],
        }

    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        with atomic_file(path, overwrite=overwrite) as tmp:
            write_json(tmp, self.to_dict())
        return Path(path)


def solve_handeye(
    views: Sequence[BoardView],
    base_from_ee: Sequence[FloatArray],
    camera: Camera,
    *,
    mode: Mode,
    method: str = "shah",
    world_from_base: FloatArray | None = None,
) -> HandEye:
    """Solves ``A_i X = Z B_i`` over the views (see the module docs); at least 3 views with distinct rotations."""
    if mode not in ("eye-to-hand", "eye-in-hand"):
        raise InputError(f"mode = {mode!r} must be 'eye-to-hand' or 'eye-in-hand'")
    if method not in _METHODS:
        raise InputError(f"method = {method!r} must be one of {', '.join(_METHODS)}")
    if len(views) != len(base_from_ee) or len(views) < 3:
        raise InputError(
            f"hand-eye calibration needs >= 3 views with a pose each, got {len(views)} and {len(base_from_ee)}"
        )
    a = [v.camera_from_board for v in views]
    b = [np.asarray(t, dtype=np.float64) if mode == "eye-to-hand" else _inv(np.asarray(t)) for t in base_from_ee]
    try:
        rx, tx, rz, tz = cv2.calibrateRobotWorldHandEye(*_split(a), *_split(b), method=_METHODS[method])
    except cv2.error as exc:  # e.g. "Iterations do not converge ... determinant(R) is null"
        raise InputError(
            f"hand-eye calibration of these {len(views)} views has no unique solution (OpenCV: {exc.err}): "
            "the robot poses need rotations about at least two non-parallel axes, and the views must differ"
        ) from None
    if not all(np.isfinite(m).all() for m in (rx, tx, rz, tz)):
        raise InputError(f"hand-eye calibration of these {len(views)} views gave a non-finite solution")
    x, z = _pose(rx, tx), _pose(rz, tz)
    residuals = [_residual(v, z @ bi @ _inv(x), camera) for v, bi in zip(views, b, strict=True)]
    wfb = np.eye(4) if world_from_base is None else np.asarray(world_from_base, dtype=np.float64)
    camera_pose = wfb @ _inv(z) if mode == "eye-to-hand" else _inv(z)
    return HandEye(mode, camera_pose, x, method, residuals, wfb)


def calibrate_handeye(
    images: Sequence[tuple[str, MatLike]],
    base_from_ee: Sequence[FloatArray],
    board: Board,
    camera: Camera,
    *,
    mode: Mode,
    method: str = "shah",
    world_from_base: FloatArray | None = None,
) -> tuple[HandEye, list[str]]:
    """Detects the board in every (name, gray image), drops views without it, solves; returns (solution, dropped)."""
    if len(images) != len(base_from_ee):
        raise InputError(f"{len(images)} images but {len(base_from_ee)} robot poses: one pose per image is needed")
    views, poses, dropped = [], [], []
    for (name, image), pose in zip(images, base_from_ee, strict=True):
        view = board_view(image, board, camera, name=name)
        if view is None:
            dropped.append(name)
            continue
        views.append(view)
        poses.append(pose)
    he = solve_handeye(views, poses, camera, mode=mode, method=method, world_from_base=world_from_base)
    return he, dropped


def _residual(view: BoardView, predicted: FloatArray, camera: Camera) -> ViewResidual:
    meas = view.camera_from_board
    pos = float(np.linalg.norm(predicted[:3, 3] - meas[:3, 3]) * 1e3)
    rot = _angle_deg(predicted[:3, :3].T @ meas[:3, :3])
    pts = view.object_points @ predicted[:3, :3].T + predicted[:3, 3]
    px = camera.project(pts)
    rms = float(np.sqrt(np.mean(np.sum((px - view.image_points) ** 2, axis=1))))
    return ViewResidual(view.name, pos, rot, rms)


def load_handeye(path: str | Path, *, mode: Mode, key: str = "calibration") -> FloatArray:
    """The camera pose of a hand-eye file made by ``shapeservo calibrate-handeye`` in ``mode``.

    Raises:
        InputError: not a readable JSON file, not a hand-eye file, or one of the other mode (naming ``key``).
    """
    p = Path(path)
    try:
        data = read_json(p, "hand-eye file")
    except InputError as exc:
        raise InputError(f"{key} = {str(p)!r}: {exc}") from None
    if not isinstance(data, dict) or data.get("kind") != KIND:
        raise InputError(f"{key} = {str(p)!r}: not a hand-eye calibration file (kind must be {KIND!r})")
    if data.get("mode") != mode:
        raise InputError(f"{key} = {str(p)!r}: a {data.get('mode')!r} calibration, this cell needs {mode!r}")
    name = "world_from_camera" if mode == "eye-to-hand" else "ee_from_camera"
    pose = np.asarray(data.get(name), dtype=np.float64)
    if (
        pose.shape != (4, 4)
        or not np.isfinite(pose).all()
        or not np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6)
    ):
        raise InputError(f"{key} = {str(p)!r}: {name} must be a finite 4x4 rigid transform")
    return pose
