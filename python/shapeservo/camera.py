"""A calibrated pinhole camera with optional OpenCV lens distortion."""

from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import cast

import numpy as np
from numpy.typing import ArrayLike

from shapeservo._validate import BoolArray, FloatArray, float_array, integer, points, real
from shapeservo.errors import InputError

_DIST_LENGTHS = (4, 5, 8, 12, 14)

#: Focal lengths outside this range (pixels) are refused: lines of sight and projections would lose every
#: digit or overflow (a K with 1e300 or 1e-300 puts a tracked shape at z ~ 1e-299 m).
FOCAL_RANGE_PX = (1e-3, 1e8)
#: The largest |cx|, |cy| and |skew| accepted, pixels.
MAX_OFFSET_PX = 1e8
#: With lens distortion, pixels farther than this from the principal point are refused.
MAX_DISTORTED_OFFSET_PX = 1e5
#: With lens distortion, a pixel whose line of sight, distorted again, lands farther than this from it is
#: refused (the model has no inverse there).
ROUND_TRIP_PX = 0.01
#: The most a camera's distortion may change the angle of a line of sight at an image corner, either way
#: (a strong wide-angle barrel distortion: about 1.5-2).
MAX_CORNER_ANGLE_RATIO = 4.0


def _below(corner: FloatArray, size: tuple[int, int]) -> bool:
    """Whether the pixel ``corner`` (the largest u and v of some pixels) lies left of and above ``size``."""
    return bool(corner[0] < size[0] and corner[1] < size[1])


class Camera:
    """Intrinsics K (3x3, pixels), OpenCV distortion coefficients and image size.

    Args:
        K: camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]].
        dist: None or 4, 5, 8, 12 or 14 OpenCV distortion coefficients.
        size: (width, height) in pixels, or None when unknown.
    """

    def __init__(self, K: ArrayLike, dist: ArrayLike | None = None, size: tuple[int, int] | None = None) -> None:
        k = float_array("K", K, (3, 3))
        with np.errstate(over="ignore", invalid="ignore"):  # f = 1e300 printed numpy's overflow warning first
            det = np.linalg.det(k)
        if not abs(det) >= 1e-12 or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise InputError(f"K is singular or has non-positive focal lengths: {k.tolist()}")
        if k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1 or k[1, 0] != 0:
            raise InputError(f"K must be upper triangular with last row [0, 0, 1], got {k.tolist()}")
        lo, hi = FOCAL_RANGE_PX
        if not (lo <= k[0, 0] <= hi and lo <= k[1, 1] <= hi) or np.abs(k[:2, 1:]).max() > MAX_OFFSET_PX:
            raise InputError(
                f"K is out of range: focal lengths must lie in [{lo:g}, {hi:g}] px and |cx|, |cy|, |skew| "
                f"<= {MAX_OFFSET_PX:g} px, got fx = {k[0, 0]:g}, fy = {k[1, 1]:g}, cx = {k[0, 2]:g}, "
                f"cy = {k[1, 2]:g}, skew = {k[0, 1]:g}"
            )
        self.K: FloatArray = k
        self.K_inv: FloatArray = cast(FloatArray, np.linalg.inv(k))
        for m in (self.K, self.K_inv):  # read-only: an edited K would leave K_inv stale
            m.setflags(write=False)
        self.dist: FloatArray | None = None
        if dist is not None:
            try:
                raw = np.asarray(dist)
            except (TypeError, ValueError) as exc:
                raise InputError(f"dist must be a real numeric array: {exc}") from None
            if sum(n > 1 for n in raw.shape) > 1:  # (1, 5) and (5, 1), as OpenCV returns them, are one row
                raise InputError(f"dist must be one row of coefficients, got shape {raw.shape}")
            d = float_array("dist", np.ravel(raw), (None,))
            if len(d) not in _DIST_LENGTHS:
                raise InputError(f"dist must have {_DIST_LENGTHS} coefficients, got {len(d)}")
            self.dist = d if np.any(d != 0) else None
        self.size: tuple[int, int] | None = None
        if size is not None:
            if not isinstance(size, tuple | list) or len(size) != 2:
                raise InputError(f"size must be (width, height) in pixels, got {size!r}")
            w = integer("size: image width", size[0], 1, 2**31 - 1)
            self.size = (w, integer("size: image height", size[1], 1, 2**31 - 1))
            if self.dist is not None:
                self._check_distortion_over_the_image()

    def _check_distortion_over_the_image(self) -> None:
        """Refuses distortion coefficients that do not describe this image: the model must map a line of sight
        onto every corner (k1 = -0.9 turns back inside a 640 x 480 image at f = 600 px), and not change the
        angle at a corner by more than :data:`MAX_CORNER_ANGLE_RATIO` (k1 = 1e9 squeezed the whole image into
        0.1 deg: shapes thousands of kilometres away)."""
        assert self.size is not None and self.dist is not None
        (w, h), coefficients = self.size, self.dist.tolist()
        corners = np.array([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]])
        try:
            und = self.normalized(corners)
        except InputError:
            raise InputError(
                f"distortion {coefficients} does not describe a {w} x {h} image: no line of sight reaches its "
                "corners (the model turns back inside the image)"
            ) from None
        seen = np.linalg.norm(corners @ self.K_inv[:2, :2].T + self.K_inv[:2, 2], axis=1)
        away = seen > 1e-9  # a corner at the principal point has no angle to compare
        r = np.linalg.norm(und[away], axis=1) / seen[away]
        if r.size and (r.max() > MAX_CORNER_ANGLE_RATIO or r.min() < 1 / MAX_CORNER_ANGLE_RATIO):
            raise InputError(
                f"distortion {coefficients} makes the lines of sight through the corners of the {w} x {h} image "
                f"{r.min():.3g} to {r.max():.3g} times as wide as without it, beyond "
                f"[1/{MAX_CORNER_ANGLE_RATIO:g}, {MAX_CORNER_ANGLE_RATIO:g}]: not a lens calibration"
            )

    @classmethod
    def pinhole(cls, f_px: float, width: int, height: int) -> Camera:
        """An ideal camera with focal length f_px and the principal point at the image centre."""
        f_px = real("f_px", f_px, 0.0, lo_open=True)
        width, height = integer("width", width, 1), integer("height", height, 1)
        K = [[f_px, 0.0, width / 2.0], [0.0, f_px, height / 2.0], [0.0, 0.0, 1.0]]
        return cls(K, size=(width, height))

    def save(self, path: str | PathLike[str], *, overwrite: bool = False) -> Path:
        """Writes an OpenCV-compatible camera file (.yaml/.yml/.xml via cv2.FileStorage, or .json),
        atomically; an existing file is an InputError unless ``overwrite``.

        Keys: camera_matrix, distortion_coefficients, image_width, image_height.
        """
        from shapeservo.calibration import save_camera

        return save_camera(self, path, overwrite=overwrite)

    @classmethod
    def load(cls, path: str | PathLike[str]) -> Camera:
        """Reads a camera file written by :meth:`save` or by OpenCV's calibration tools."""
        from shapeservo.calibration import load_camera

        return load_camera(path)

    def __repr__(self) -> str:
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        distorted = self.dist is not None
        return f"Camera(fx={fx:.1f}, fy={fy:.1f}, cx={cx:.1f}, cy={cy:.1f}, dist={distorted}, size={self.size})"

    def normalized(self, pixels: ArrayLike) -> FloatArray:
        """Undistorted normalized image coordinates (N, 2) of pixels (N, 2)."""
        px = float_array("pixels", pixels, (None, 2))
        if self.dist is None:
            xy: FloatArray = px @ self.K_inv[:2, :2].T + self.K_inv[:2, 2]
            return xy
        far = np.flatnonzero(np.abs(px - self.K[:2, 2]).max(axis=1, initial=0.0) > MAX_DISTORTED_OFFSET_PX)
        if far.size:  # the distortion polynomial has no meaningful inverse there (undistortPoints returns 0 or NaN)
            raise InputError(
                f"pixel {int(far[0])} {px[far[0]].tolist()} is more than {MAX_DISTORTED_OFFSET_PX:g} px from the "
                "principal point: too far outside the image to undistort"
            )
        import cv2  # imported here: a camera without distortion (every simulation) does not need OpenCV

        und = cv2.undistortPoints(px.reshape(-1, 1, 2), self.K, self.dist).reshape(-1, 2).astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(und).all(axis=1))
        if bad.size:  # far outside the image, the distortion model has no inverse
            raise InputError(f"pixel {int(bad[0])} {px[bad[0]].tolist()} cannot be undistorted (too far outside)")
        # Outside the image OpenCV's 5 fixed-point steps stop anywhere, and the model may fold over there (pixel
        # 5000 of a 640-px image with k1 = 0.1 came back as 322): such pixels are distorted again and compared.
        # Inside it they are not checked (a detection always is; the check costs 20 us a call of 80 pixels).
        if self.size is None:
            outside = np.arange(len(px))
        elif len(px) == 0 or (px.min() >= 0 and _below(px.max(axis=0), self.size)):
            outside = np.arange(0)  # the usual case, in two reductions (3 us for 80 pixels)
        else:
            outside = np.flatnonzero(((px < 0) | (px >= self.size)).any(axis=1))
        if outside.size:
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
            redo = cv2.undistortImagePoints(px[outside].reshape(-1, 1, 2), self.K, self.dist, criteria=criteria)
            und[outside] = redo.reshape(-1, 2) @ self.K_inv[:2, :2].T + self.K_inv[:2, 2]
            off = self._round_trip_px(und[outside], px[outside])
            worst = int(np.argmax(off))
            if not off[worst] <= ROUND_TRIP_PX:
                i = int(outside[worst])
                raise InputError(
                    f"pixel {i} {px[i].tolist()} cannot be undistorted: the distortion model maps no line of sight "
                    f"onto it (off by {off[worst]:.3g} px; it lies outside the region the calibration describes)"
                )
        return und

    def _round_trip_px(self, normalized: FloatArray, pixels: FloatArray) -> FloatArray:
        """How far (px) the distorted projections of ``normalized`` lie from ``pixels``."""
        import cv2

        pts = np.column_stack([normalized, np.ones(len(normalized))]).reshape(-1, 1, 3)
        with np.errstate(over="ignore", invalid="ignore"):
            back, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
            off: FloatArray = np.linalg.norm(back.reshape(-1, 2) - pixels, axis=1)
        return np.where(np.isfinite(off), off, np.inf)

    def homogeneous(self, pixels: FloatArray) -> FloatArray:
        """Lines of sight (N, 3) through already validated float64 pixels (N, 2), not normalised:
        K⁻¹ [u, v, 1]ᵀ (undistorted first when the camera has distortion). The tracker's fast path."""
        if self.dist is None:
            lines: FloatArray = pixels @ self.K_inv[:, :2].T + self.K_inv[:, 2]
            return lines
        xy = self.normalized(pixels)
        return np.column_stack([xy, np.ones(len(xy))])

    def rays(self, pixels: ArrayLike) -> FloatArray:
        """Unit lines of sight (N, 3) in the camera frame through pixels (N, 2)."""
        xy = self.normalized(pixels)
        rays = np.column_stack([xy, np.ones(len(xy))])
        rays /= np.max(np.abs(rays), axis=1, keepdims=True)  # no overflow in the norm for huge pixels
        unit: FloatArray = rays / np.linalg.norm(rays, axis=1, keepdims=True)
        return unit

    def project(self, points_camera: ArrayLike) -> FloatArray:
        """Pixels (N, 2) of points (N, 3) given in the camera frame (metres).

        Raises ShapeServoError for points at or behind the camera (z <= 0).
        """
        p = points("points", points_camera)
        behind = np.flatnonzero(p[:, 2] <= 0)
        if behind.size:
            raise InputError(f"point {int(behind[0])} is at or behind the camera (z = {p[behind[0], 2]:.4g} m)")
        with np.errstate(over="ignore", invalid="ignore"):
            if self.dist is None:
                uvw = p @ self.K.T
                px: FloatArray = uvw[:, :2] / uvw[:, 2:]
            else:
                import cv2

                projected, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.dist)
                px = projected.reshape(-1, 2).astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(px).all(axis=1))
        if bad.size:
            raise InputError(f"point {int(bad[0])} {p[bad[0]].tolist()} projects beyond the float64 range")
        return px

    def in_image(self, pixels: ArrayLike) -> BoolArray:
        """Boolean mask of the pixels inside the image (all True when the size is unknown)."""
        px = float_array("pixels", pixels, (None, 2))
        if self.size is None:
            return np.ones(len(px), dtype=bool)
        w, h = self.size
        return (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
