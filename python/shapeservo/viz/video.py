"""A :class:`~shapeservo.viz.records.Recorder` that writes an MP4 with OpenCV: camera view | 3D view.

Left: the camera image (the rendered or real frame; a grey canvas in synthetic mode) with the
tracked mesh reprojected (orange), the true mesh's projection (blue, simulation) and the
detected or matched pixels (green). Right: an orthographic 3D view of the world with the true,
tracked, predicted and desired meshes and the arms as stick figures. Both carry the frame
counter, the time, the current errors and a legend. No dependency beyond OpenCV.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike

from shapeservo._io import check_output
from shapeservo._validate import FloatArray, IntArray
from shapeservo.errors import InputError, OutputError, RunError
from shapeservo.viz.records import Frame, Scene
from shapeservo.viz.style import bgr

__all__ = ["VideoRecorder", "mesh_edges"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def mesh_edges(triangles: ArrayLike) -> IntArray:
    """The unique edges (e, 2) of a triangle mesh."""
    tri = np.asarray(triangles, dtype=np.int64)
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


class _OrthoView:
    """An orthographic view of world points from azimuth/elevation, scaled to fit ``points`` in (w, h)."""

    def __init__(self, points: FloatArray, size: tuple[int, int], *, azim_deg: float = -65.0, elev_deg: float = 25.0):
        a, e = np.radians(azim_deg), np.radians(elev_deg)
        d = -np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])  # viewing direction
        right = np.cross(d, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, d)
        self._axes = np.stack([right, -up])  # screen x right, y down
        uv = points @ self._axes.T
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        w, h = size
        self._scale = 0.85 * min(w / max(hi[0] - lo[0], 1e-6), h / max(hi[1] - lo[1], 1e-6))
        self._offset = np.array([w / 2, h / 2 + 15]) - self._scale * (lo + hi) / 2

    def __call__(self, points: FloatArray) -> np.ndarray:
        px: np.ndarray = np.rint(points @ self._axes.T * self._scale + self._offset).astype(np.int32)
        return px


def _frame_count(path: Path) -> int:
    """The frames of the video at ``path`` as its container states them (0 if it does not open)."""
    from shapeservo.perception import opencv_quiet

    with opencv_quiet():
        capture = cv2.VideoCapture(str(path))
    try:
        return max(int(capture.get(cv2.CAP_PROP_FRAME_COUNT)), 0) if capture.isOpened() else 0
    finally:
        capture.release()


class VideoRecorder:
    """Writes ``path`` (.mp4, mp4v codec) at ``fps`` frames per second, one video frame per recorded frame.

    ``path`` is checked here, before the run starts; the video goes to a hidden sibling and is
    renamed into place by :meth:`close` once it reads back with every frame (OpenCV's writer reports
    no failed write: a full disk left a truncated file that no player opens).
    """

    def __init__(self, path: str | Path, *, fps: float, overwrite: bool = False) -> None:
        if not np.isfinite(fps) or fps <= 0:
            raise InputError(f"fps = {fps} is out of range: > 0")
        self._path = check_output(path, overwrite=overwrite, kind="file")
        if self._path.suffix.lower() not in (".mp4", ".m4v", ".mov"):
            raise InputError(f"video {self._path}: the name must end in .mp4 (mp4v codec)")
        self._fps = float(fps)
        self._tmp = self._path.absolute().parent / f".{self._path.stem}.tmp-{os.getpid()}{self._path.suffix}"
        self._writer: cv2.VideoWriter | None = None
        self._scene: Scene | None = None
        self._edges = np.empty((0, 2), np.int64)
        self._view: _OrthoView | None = None
        self._frames = 0

    def start(self, scene: Scene) -> None:
        self._scene = scene
        self._edges = mesh_edges(scene.triangles)
        w, h = scene.image_size
        self._path.absolute().parent.mkdir(parents=True, exist_ok=True)
        self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter.fourcc(*"mp4v"), self._fps, (2 * w, h))
        if not self._writer.isOpened():
            raise RunError(f"cannot write video {self._path} (OpenCV has no mp4v writer here)")

    def record(self, frame: Frame) -> None:
        assert self._writer is not None and self._scene is not None, "start() first"
        left = self._camera_panel(frame)
        right = self._world_panel(frame)
        self._writer.write(np.hstack([left, right]))
        self._frames += 1

    def close(self) -> None:
        if self._writer is None:
            return
        self._writer.release()
        self._writer = None
        if self._frames:
            readable = _frame_count(self._tmp)
            if readable != self._frames:
                self._tmp.unlink(missing_ok=True)
                raise OutputError(
                    f"cannot write video {self._path}: {readable} of its {self._frames} frames read back "
                    "(is the disk full?); nothing was written there"
                )
        os.replace(self._tmp, self._path)

    def discard(self) -> None:
        """Ends the video without writing it (the run it records failed or was interrupted)."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        self._tmp.unlink(missing_ok=True)

    # ------------------------------------------------------------------ panels

    def _camera_panel(self, frame: Frame) -> np.ndarray:
        scene = self._scene
        assert scene is not None
        w, h = scene.image_size
        img: np.ndarray
        if frame.image is None or frame.image.shape[:2] != (h, w):  # unreadable, or not the camera's size
            img = np.full((h, w, 3), 48, np.uint8)
        elif frame.image.ndim == 2:
            img = cv2.cvtColor(frame.image, cv2.COLOR_GRAY2BGR)
        else:
            img = np.ascontiguousarray(frame.image[..., :3])
        for name, width in (("true", 1), ("tracked", 2)):
            x = getattr(frame, name)
            if x is not None and np.all(np.isfinite(x)) and np.all(x[:, 2] > 1e-6):
                px = x @ scene.camera_K.T
                self._draw_edges(img, np.rint(px[:, :2] / px[:, 2:3]).astype(np.int32), bgr(name), width)
        if frame.pixels is not None:
            for p in np.asarray(frame.pixels):
                if np.all(np.isfinite(p)):
                    cv2.circle(img, (round(p[0]), round(p[1])), 4, bgr("detected"), 1, cv2.LINE_AA)
        self._header(img, frame, "camera", light=True)
        self._legend(img, ["detected", "tracked"] + (["true"] if frame.true is not None else []), light=True)
        return img

    def _world_panel(self, frame: Frame) -> np.ndarray:
        scene = self._scene
        assert scene is not None
        w, h = scene.image_size
        img = np.full((h, w, 3), 250, np.uint8)
        wc = scene.world_from_camera
        camera_frame = {"desired": scene.desired, **{n: getattr(frame, n) for n in ("true", "predicted", "tracked")}}
        shapes = {
            n: x @ wc[:3, :3].T + wc[:3, 3] for n, x in camera_frame.items() if x is not None and np.isfinite(x).all()
        }
        arms = [
            a.joint_origins(q) @ a.world_from_base[:3, :3].T + a.world_from_base[:3, 3]
            for a, q in zip(scene.arms, frame.qs, strict=False)
            if a.joint_origins is not None
        ]
        if self._view is None:
            pts = [*shapes.values(), *arms, wc[None, :3, 3]]
            self._view = _OrthoView(np.concatenate(pts), (w, h))
        view = self._view
        for chain in arms:
            uv = view(chain)
            cv2.polylines(img, [uv.reshape(-1, 1, 2)], False, bgr("arm"), 5, cv2.LINE_AA)
            for p in uv[:-1]:
                cv2.circle(img, tuple(int(c) for c in p), 4, (60, 60, 60), -1, cv2.LINE_AA)
        cam = view(wc[None, :3, 3])[0]
        cv2.drawMarker(img, tuple(int(c) for c in cam), (0, 0, 0), cv2.MARKER_TRIANGLE_DOWN, 14, 2)
        cv2.putText(img, "camera", (int(cam[0]) + 9, int(cam[1]) + 4), _FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        for name, x in shapes.items():
            self._draw_edges(img, view(x), bgr(name), 2 if name in ("true", "tracked") else 1)
        self._header(img, frame, "3D (world)", light=False)
        self._legend(img, list(shapes) + (["arm"] if arms else []), light=False)
        return img

    def _draw_edges(self, img: np.ndarray, px: np.ndarray, colour: tuple[int, int, int], width: int) -> None:
        lines = px[self._edges].reshape(-1, 2, 2)
        ok = np.all(np.abs(lines) < 30000, axis=(1, 2))
        cv2.polylines(img, list(lines[ok]), False, colour, width, cv2.LINE_AA)

    def _header(self, img: np.ndarray, frame: Frame, title: str, *, light: bool) -> None:
        scene = self._scene
        assert scene is not None
        text = f"{title}   {scene.timeline} {frame.index}   t = {frame.index * scene.period_s:.2f} s"
        _text(img, text, (8, 20), 0.5, light=light)
        shown = [_LABELS[k].format(v) for k, v in frame.scalars.items() if k in _LABELS]
        if shown:
            _text(img, "   ".join(shown), (8, 40), 0.45, light=light)

    @staticmethod
    def _legend(img: np.ndarray, names: list[str], *, light: bool) -> None:
        h = img.shape[0]
        for i, name in enumerate(names):
            y = h - 12 - 18 * (len(names) - 1 - i)
            cv2.line(img, (10, y - 4), (34, y - 4), bgr(name), 3, cv2.LINE_AA)
            _text(img, _NAMES.get(name, name), (40, y), 0.45, light=light)


_LABELS = {
    "errors/servo_max_mm": "servo error {:.2f} mm",
    "errors/tracking_max_mm": "tracking error {:.2f} mm",
    "tracking/matches": "{:.0f} matches",
    "tracking/residual_mm": "residual {:.4f} mm",
}
_NAMES = {
    "true": "true shape",
    "tracked": "tracked shape",
    "predicted": "predicted shape",
    "desired": "desired shape",
    "detected": "matched points",
    "arm": "robot arms (joints)",
}


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float, *, light: bool) -> None:
    """Text on a plain box: white on black over camera images, black on white over the 3D panel."""
    fg, bg = ((255, 255, 255), (0, 0, 0)) if light else ((20, 20, 20), (255, 255, 255))
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    x, y = org
    cv2.rectangle(img, (x - 3, y - h - 3), (x + w + 3, y + base + 1), bg, -1)
    cv2.putText(img, text, org, _FONT, scale, fg, 1, cv2.LINE_AA)
