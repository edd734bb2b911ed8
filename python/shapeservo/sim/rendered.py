"""Rendered perception (``--perception images``): ArUco detections in rendered camera images of the true shape."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from shapeservo import _core
from shapeservo._validate import FloatArray, IntArray, UInt8Array, noise_within_image
from shapeservo.errors import InputError
from shapeservo.sim.perception import Observation, average_frames
from shapeservo.template import Template

if TYPE_CHECKING:
    from shapeservo.camera import Camera

__all__ = ["RenderedView"]


class RenderedView:
    """The camera's image of the true object and the ArUco detections on it (``--perception images``).

    The template's printed sheet (an ArUco marker centred on every particle,
    :func:`~shapeservo.printable.default_marker_size`, marker id = particle id)
    is drawn on the true shape by a :class:`~shapeservo.render.Renderer`; every
    sheet is printed on the side the camera sees in ``reference_shape`` (for a sheet seen from its
    other side the layout is mirrored in y: marker k stays centred on particle k). Every
    gripped (or clamped) patch is hidden by an occluder: the rectangle around
    the patch's rest particles grown by ``margin`` metres, moved rigidly with
    the patch and projected. The particles seen are the markers an
    :class:`~shapeservo.perception.ArucoMatcher` detects in that image.

    Args:
        template: the TRUE (flat) template.
        camera: the simulated camera.
        patches: particle ids of each gripped or clamped patch.
        reference_shape: a shape (n, 3) whose camera-facing side gets the print (default: the side
            facing -z in the rest frame's orientation, the Renderer's own convention).
        margin: how far each occluder reaches beyond its patch's particles, metres.
        noise_sigma: image noise, gray levels.
        blur_sigma: defocus blur, pixels.
        jitter_px: standard deviation of Gaussian noise added to each detected marker centre, pixels
            (0: the detections as they are).
    """

    name = "images"

    def __init__(
        self,
        template: Template,
        camera: Camera,
        patches: Sequence[Sequence[int] | IntArray] = (),
        *,
        reference_shape: FloatArray | None = None,
        margin: float = 0.02,
        noise_sigma: float = 2.0,
        blur_sigma: float = 0.0,
        jitter_px: float = 0.0,
    ) -> None:
        from shapeservo.perception import ArucoMatcher
        from shapeservo.printable import MarkerSpec, default_marker_size, smallest_dictionary
        from shapeservo.render import Renderer

        self.spec = MarkerSpec(smallest_dictionary(template.n), default_marker_size(template), np.arange(template.n))
        printed = template
        if reference_shape is not None and _back_faces_camera(template, camera, reference_shape):
            printed = Template(template.rest * [1.0, -1.0, 1.0], template.triangles, bending=template.bending)
        self.mirrored = printed is not template
        self.renderer = Renderer(printed, self.spec, camera, interpolation="smooth")
        self.matcher = ArucoMatcher(self.spec)
        self.camera = camera
        self.noise_sigma, self.blur_sigma = float(noise_sigma), float(blur_sigma)
        if not (np.isfinite(jitter_px) and jitter_px >= 0):
            raise InputError(f"jitter_px = {jitter_px} must be >= 0")
        noise_within_image(f"jitter_px = {jitter_px:g}", jitter_px, camera.size)
        self.jitter_px = float(jitter_px)
        rest = template.rest
        self._patches: list[tuple[np.ndarray, np.ndarray]] = []
        for ids in patches:
            idx = np.asarray(ids, dtype=np.int64)
            if idx.size == 0:
                continue
            lo, hi = rest[idx, :2].min(0) - margin, rest[idx, :2].max(0) + margin
            z = float(rest[idx, 2].mean())
            box = np.array([[lo[0], lo[1], z], [hi[0], lo[1], z], [hi[0], hi[1], z], [lo[0], hi[1], z]])
            self._patches.append((idx, box))
        self._rest = rest

    def occluders(self, shape: FloatArray) -> list[FloatArray]:
        """The pixel polygons hiding the patches on ``shape``."""
        out = []
        for idx, box in self._patches:
            if len(idx) >= 3:
                t = _core.rigid_fit(self._rest[idx], np.ascontiguousarray(shape[idx]))
            else:
                t = np.eye(4)
                t[:3, 3] = shape[idx].mean(0) - self._rest[idx].mean(0)
            corners = box @ t[:3, :3].T + t[:3, 3]
            if np.any(corners[:, 2] <= 1e-6):
                continue
            px = self.camera.project(corners).astype(np.float32)
            out.append(_convex_hull(px))
        return out

    def image(self, shape: FloatArray, rng: np.random.Generator) -> UInt8Array:
        """The rendered grayscale frame of ``shape`` with the occluders, blur and noise."""
        return self.renderer.render(
            shape,
            occluders=self.occluders(shape),
            noise_sigma=self.noise_sigma,
            blur_sigma=self.blur_sigma,
            rng=rng,
        )

    def detect(self, shape: FloatArray, rng: np.random.Generator) -> Observation:
        """Every marker detected in one rendered frame of ``shape`` (centres jittered by ``jitter_px``)."""
        res = self.matcher.match(self.image(shape, rng))
        px = np.asarray(res.pixels, dtype=np.float64)
        if self.jitter_px > 0 and len(px):
            px = px + rng.normal(0.0, self.jitter_px, px.shape)
        return Observation(np.ascontiguousarray(px), res.ids.astype(np.int64))

    def observe(self, rng: np.random.Generator, shape: FloatArray, count: int) -> tuple[Observation, int]:
        """``count`` matches drawn among the detected markers (all if fewer), and how many were detected."""
        det = self.detect(shape, rng)
        n = len(det.ids)
        k = min(int(count), n)
        pick = np.sort(rng.choice(n, size=k, replace=False)) if k else np.zeros(0, dtype=np.int64)
        return Observation(np.ascontiguousarray(det.pixels[pick]), det.ids[pick]), n

    def frame(self, rng: np.random.Generator, shape: FloatArray, count: int) -> Observation:
        """As :meth:`observe`, the detected count in :attr:`Observation.detected` (the Perception protocol)."""
        obs, n = self.observe(rng, shape, count)
        return Observation(obs.pixels, obs.ids, n)

    def static(self, rng: np.random.Generator, shape: FloatArray, frames: int) -> Observation:
        """A static scene seen in ``frames`` noisy frames: detections averaged, only markers found in all kept."""
        return average_frames([self.detect(shape, rng) for _ in range(max(1, int(frames)))])


def _back_faces_camera(template: Template, camera: Camera, shape: FloatArray) -> bool:
    """True when most of the mesh's triangles show the rest plane's mirrored orientation in the image."""
    tri = template.triangles
    r = template.rest[:, :2][tri]
    p = camera.project(np.asarray(shape, dtype=np.float64))[tri]

    def area(q: np.ndarray) -> np.ndarray:
        d1, d2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
        signed: np.ndarray = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        return signed

    return bool(np.sum(np.sign(area(r)) != np.sign(area(p))) > len(tri) / 2)


def _convex_hull(px: np.ndarray) -> np.ndarray:
    """Convex hull (k, 2) of pixel points."""
    import cv2

    return np.asarray(cv2.convexHull(np.asarray(px, np.float32).reshape(-1, 1, 2))).reshape(-1, 2).astype(np.float64)
