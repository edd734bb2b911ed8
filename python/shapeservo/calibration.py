"""Camera files (OpenCV YAML / JSON) and camera calibration from chessboard or ChArUco views.

Camera file keys (the OpenCV calibration sample's): ``camera_matrix`` (3x3),
``distortion_coefficients`` (4, 5, 8, 12 or 14), ``image_width``, ``image_height``.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import ArrayLike

from shapeservo._camera_file import read_file_storage
from shapeservo._io import as_path, atomic_file, write_json
from shapeservo._load import read_json, regular_file
from shapeservo._validate import FloatArray, UInt8Array, choice, instance, integer, real
from shapeservo.camera import Camera
from shapeservo.errors import InputError, OutputError

if TYPE_CHECKING:
    from cv2.typing import MatLike

_YAML = (".yaml", ".yml", ".xml")


def save_camera(
    camera: Camera, path: str | PathLike[str], *, rms: float | None = None, overwrite: bool = False
) -> Path:
    """Writes the camera as OpenCV FileStorage YAML (.yaml/.yml/.xml) or JSON (.json), atomically; an existing
    file is an InputError unless ``overwrite``."""
    camera = instance("camera", camera, Camera)
    path = as_path(path, "camera file")
    if rms is not None:
        rms = real("rms", rms, 0.0)
    if path.suffix.lower() not in (*_YAML, ".json"):
        raise InputError(f"camera file {path}: use .yaml, .yml, .xml or .json")
    with atomic_file(path, overwrite=overwrite) as tmp:
        _write_camera(camera, tmp, rms)
        if not _reads_back(tmp, camera):  # FileStorage reports no failed write: a full disk left an empty file
            raise OutputError(
                f"cannot write camera file {path}: it does not read back (is the disk full?); nothing was written there"
            )
    return path


def _reads_back(path: Path, camera: Camera) -> bool:
    """Whether the camera file at ``path`` holds ``camera``'s K."""
    if path.suffix.lower() not in _YAML:
        return True  # JSON is written by Python, whose failed writes raise
    try:  # OpenCV raises SystemError on an empty file
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError):
        return False
    try:
        k = fs.getNode("camera_matrix").mat() if fs.isOpened() else None
    finally:
        fs.release()
    return k is not None and np.array_equal(k, np.asarray(camera.K, np.float64))


def _write_camera(camera: Camera, path: Path, rms: float | None) -> None:
    dist = np.zeros(5) if camera.dist is None else np.asarray(camera.dist, np.float64)
    w, h = camera.size if camera.size is not None else (0, 0)
    if path.suffix.lower() in _YAML:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():
            raise InputError(f"cannot write camera file {path}")
        fs.write("image_width", int(w))
        fs.write("image_height", int(h))
        fs.write("camera_matrix", np.asarray(camera.K, np.float64))
        fs.write("distortion_coefficients", dist.reshape(1, -1))
        if rms is not None:
            fs.write("avg_reprojection_error", float(rms))
        fs.release()
    elif path.suffix.lower() == ".json":
        data: dict[str, object] = {
            "image_width": int(w),
            "image_height": int(h),
            "camera_matrix": np.asarray(camera.K).tolist(),
            "distortion_coefficients": dist.tolist(),
        }
        if rms is not None:
            data["avg_reprojection_error"] = float(rms)
        write_json(path, data)


def load_camera(path: str | PathLike[str]) -> Camera:
    """Reads a camera file written by :func:`save_camera` or by OpenCV's calibration tools."""
    path = regular_file(path, "camera file")
    if path.suffix.lower() == ".json":
        data = read_json(path, "camera file")
        if not isinstance(data, dict):
            raise InputError(f"camera file {path} must hold a JSON object")
        values = {k: data.get(k) for k in ("camera_matrix", "distortion_coefficients", "image_width", "image_height")}
    else:
        values = read_file_storage(path)  # not cv2.FileStorage: its parser corrupts memory on some bad YAML
    missing = [k for k in ("camera_matrix", "image_width", "image_height") if values.get(k) is None]
    if missing:
        raise InputError(f"camera file {path} lacks the key(s) {', '.join(missing)}")
    try:
        K = np.asarray(values["camera_matrix"], dtype=np.float64)
        if K.ndim == 1 and K.size == 9:  # a flat list of nine (row by row); a (1, 9) matrix says it is not 3x3
            K = K.reshape(3, 3)
        dist = values.get("distortion_coefficients")
        dist = None if dist is None else np.asarray(dist, dtype=np.float64).reshape(-1)
        size = (_whole(values["image_width"]), _whole(values["image_height"]))
        return Camera(K, dist, size)  # type: ignore[arg-type]  # Camera checks that both are ints
    except (TypeError, ValueError) as exc:  # InputError is a ValueError
        raise InputError(f"camera file {path} has a malformed key: {exc}") from exc


def _whole(value: object) -> object:
    """An image size read from a file: a float with an integer value becomes that int (FileStorage reads
    numbers as floats); anything else is left for Camera's integer check."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


# ------------------------------------------------------------------ calibration


@dataclass(frozen=True)
class Board:
    """A calibration board: ``cols`` x ``rows`` squares of ``square`` metres.

    kind "chessboard": the inner corners ((cols-1) x (rows-1)) are detected;
    kind "charuco": ArUco markers of ``marker`` metres from ``dictionary`` in the white squares.
    """

    kind: str
    cols: int
    rows: int
    square: float
    marker: float = 0.0
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self) -> None:
        choice("board", self.kind, ("chessboard", "charuco"))
        integer("board cols", self.cols, 3, 1000)
        integer("board rows", self.rows, 3, 1000)
        real("board square", self.square)
        real("board marker", self.marker)
        if not isinstance(self.dictionary, str | None) or (self.kind == "charuco" and self.dictionary is None):
            raise InputError(f"board dictionary must be an ArUco dictionary name, got {self.dictionary!r}")
        if self.kind == "charuco":
            from shapeservo.printable import dictionary_size

            dictionary_size(self.dictionary)  # an unknown name is refused here, not at the first detection
        if self.cols < 3 or self.rows < 3 or not self.square > 0:
            raise InputError("a board needs at least 3 x 3 squares of positive size")
        if self.kind == "charuco" and not 0 < self.marker < self.square:
            raise InputError("a ChArUco board needs 0 < marker size < square size")

    def describe(self) -> str:
        """What :meth:`detect` looks for, in words (for error messages)."""
        if self.kind == "chessboard":
            return (
                f"a chessboard of {self.cols} x {self.rows} squares, i.e. {self.cols - 1} x {self.rows - 1} "
                "inner corners (cols/rows count squares)"
            )
        return f"a ChArUco board of {self.cols} x {self.rows} squares, {self.dictionary} markers"

    def charuco(self) -> cv2.aruco.CharucoBoard:
        from shapeservo.printable import aruco_dictionary

        return cv2.aruco.CharucoBoard(
            (self.cols, self.rows), self.square, self.marker, aruco_dictionary(self.dictionary)
        )

    def image(self, ppm: float) -> UInt8Array:
        """The board as printed, ``ppm`` pixels per metre, with a white margin of one square."""
        sq = round(self.square * ppm)
        if self.kind == "charuco":
            board = self.charuco().generateImage((self.cols * sq, self.rows * sq), marginSize=0, borderBits=1)
        else:
            r, c = np.indices((self.rows * sq, self.cols * sq)) // sq
            board = np.where((r + c) % 2 == 0, 0, 255).astype(np.uint8)
        return np.asarray(cv2.copyMakeBorder(board, sq, sq, sq, sq, cv2.BORDER_CONSTANT, value=255), np.uint8)

    def detect(self, gray: MatLike) -> tuple[FloatArray, FloatArray] | None:
        """(object points (k, 3), image points (k, 2)) of one view, or None when the board is not found."""
        if self.kind == "chessboard":
            pattern = (self.cols - 1, self.rows - 1)
            found, corners = cv2.findChessboardCorners(
                gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
            )
            if not found:
                return None
            corners = cv2.cornerSubPix(
                gray, corners, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
            )
            obj = np.zeros((pattern[0] * pattern[1], 3))
            obj[:, :2] = np.mgrid[0 : pattern[0], 0 : pattern[1]].T.reshape(-1, 2) * self.square
            return obj, corners.reshape(-1, 2).astype(np.float64)
        board = self.charuco()
        det = cv2.aruco.CharucoDetector(board)
        ch_corners, ch_ids, _, _ = det.detectBoard(gray)
        if ch_ids is None or len(ch_ids) < 6:
            return None
        # cv2's stub types detectedCorners as Sequence[MatLike]; for a CharucoBoard it is one Mat of corners
        charuco_corners: Any = ch_corners
        obj_points, img_points = board.matchImagePoints(charuco_corners, ch_ids)
        return np.asarray(obj_points, np.float64).reshape(-1, 3), np.asarray(img_points, np.float64).reshape(-1, 2)


#: Below this largest angle between the board's normals over the views the calibration is refused: parallel
#: views do not separate the focal length from the distance (Zhang 2000). Measured on rendered chessboard
#: views (600 px focal length, 640 x 480): spreads of 2.4-5.7 deg gave focal lengths 6-10 % off, of
#: 11-17 deg 0.5-2 %, of 30-68 deg 0.1-0.2 %; four parallel views gave 21,700,528 px.
MIN_TILT_SPREAD_DEG = 5.0
#: Below this spread the calibration is written with a warning (errors of a few percent).
LOW_TILT_SPREAD_DEG = 15.0


@dataclass(frozen=True)
class Calibration:
    """A camera calibration: the camera, the reprojection RMS (px), the views used and those refused (no
    board found), and ``tilt_spread_deg``, the largest angle between the board's normals over the views
    used (below :data:`LOW_TILT_SPREAD_DEG` the focal length is uncertain by a few percent)."""

    camera: Camera
    rms: float
    used: tuple[str, ...]
    rejected: tuple[str, ...]
    tilt_spread_deg: float = math.nan


def calibrate(
    images: Sequence[str | Path | ArrayLike],
    board: Board,
    *,
    names: Sequence[str] | None = None,
    free_k3: bool = False,
    progress: bool = False,
) -> Calibration:
    """Calibrates from views of the board (arrays or image paths); views without the board are refused.
    ``progress``: a progress bar (tqdm, on stderr) over the views (finding the board in a large image
    where it is not takes seconds).

    The model is OpenCV's with k1, k2, p1, p2; k3 (the r^6 term) stays 0 unless ``free_k3``: a handful of
    views barely constrains it, and a freed k3 fits noise (k3 = 30 on distortion-free synthetic views,
    which raised the tracking error with that camera file from 0.5 to 1.4 mm). Free it only for wide-angle
    lenses and views that fill the image corners.
    """
    from shapeservo.perception import as_gray, read_gray

    board = instance("board", board, Board)
    if isinstance(images, str | bytes | PathLike) or not isinstance(images, Sequence):
        raise InputError(f"images must be a list of image paths or arrays, got {type(images).__name__} {images!r}")
    names = (
        list(names)
        if names is not None
        else [str(item) if isinstance(item, (str, Path)) else f"view {k}" for k, item in enumerate(images)]
    )
    obj_pts, img_pts, used, rejected = [], [], [], []
    seen: dict[str, str] = {}  # image digest -> the view's name
    size: tuple[int, int] | None = None
    if len(names) != len(images):
        raise InputError(f"names has {len(names)} entries for {len(images)} images: give one name per image")
    for item in images:  # every file before the bar starts (and OpenCV, which would log a line of its own)
        if isinstance(item, (str, Path)) and not Path(item).is_file():
            raise InputError(f"cannot read image {item}: it does not exist or is not a file")
    from shapeservo._progress import bar

    pairs = bar(
        zip(names, images, strict=True), total=len(names), desc="finding the board", unit="view", disable=not progress
    )
    for name, item in pairs:
        img: ArrayLike = read_gray(item) if isinstance(item, (str, Path)) else item  # files: checked above
        gray = as_gray(img)
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif size != (gray.shape[1], gray.shape[0]):
            raise InputError(f"image {name} is {gray.shape[1]} x {gray.shape[0]}, the first was {size}")
        found = board.detect(gray)
        if found is None:
            rejected.append(name)
            continue
        digest = hashlib.sha256(gray.tobytes()).hexdigest()
        if digest in seen:
            raise InputError(f"views {seen[digest]} and {name} are the same image: each view must show the board anew")
        seen[digest] = name
        obj_pts.append(found[0].astype(np.float32))
        img_pts.append(found[1].astype(np.float32).reshape(-1, 1, 2))
        used.append(name)
    if len(used) < 3:
        raise InputError(
            f"the board was found in {len(used)} of {len(names)} images; calibration needs at least 3 views "
            f"(looked for {board.describe()})"
        )
    assert size is not None
    flags = 0 if free_k3 else cv2.CALIB_FIX_K3
    rms, K, dist, rvecs, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None, flags=flags)
    normals = np.array([cv2.Rodrigues(r)[0][:, 2] for r in rvecs])
    spread = float(np.degrees(np.arccos(np.clip(normals @ normals.T, -1.0, 1.0))).max())
    if spread < MIN_TILT_SPREAD_DEG:
        raise InputError(
            f"the board has the same orientation in all {len(used)} views (their normals are within {spread:.1f} deg "
            f"of each other, fewer than {MIN_TILT_SPREAD_DEG:g}): the focal length is undetermined "
            f"(fx = {K[0, 0]:.4g} px); tilt the board by 20-45 deg in different directions"
        )
    return Calibration(Camera(K, dist.reshape(-1), size), float(rms), tuple(used), tuple(rejected), spread)


def render_board_view(
    board: Board, K: FloatArray, size: tuple[int, int], rvec: ArrayLike, tvec: ArrayLike, *, ppm: float = 4000.0
) -> UInt8Array:
    """A pinhole image of the board (its top-left inner corner at the pose's origin), gray background."""
    tex = board.image(ppm)
    sq = round(board.square * ppm)
    R, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
    t = np.asarray(tvec, np.float64).reshape(3)
    # board point (X, Y) in metres -> texture pixel: inner corner (0, 0) is at texel 2 sq - 0.5 (its corner)
    off = (2 * sq if board.kind == "chessboard" else sq) - 0.5
    S = np.array([[1 / ppm, 0, -off / ppm], [0, 1 / ppm, -off / ppm], [0, 0, 1]])
    H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ S
    # supersample x2 for antialiasing
    up = np.diag([2.0, 2.0, 1.0])
    up[:2, 2] = 0.5
    big = cv2.warpPerspective(
        tex, up @ H, (size[0] * 2, size[1] * 2), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_CONSTANT, borderValue=90
    )
    return np.asarray(cv2.resize(big, size, interpolation=cv2.INTER_AREA), np.uint8)
