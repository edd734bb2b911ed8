"""Synthetic images: a template's printed sheet drawn on a deformed shape.

The sheet (markers and margins) is covered by a fine grid in the rest plane.
Each grid vertex follows the deformed shape through the template mesh: the
barycentric coordinates of the vertex in its rest triangle (or, outside the
mesh, in the nearest triangle, extrapolated) applied to the deformed 3D
triangle. Every fine triangle is then drawn piecewise-affinely: its
image-to-texture affine map (cv2.getAffineTransform's 2x3 form, solved for all
triangles at once) is written where the triangle's mask (cv2.fillConvexPoly)
covers the image, in painter's order far to near, and the texture is sampled
with one cv2.remap. Grid vertices include the particles of grid templates, so
marker centres project to the particles' pixels.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike

from shapeservo._validate import BoolArray, FloatArray, UInt8Array, instance, integer, points, real
from shapeservo.camera import Camera
from shapeservo.errors import InputError
from shapeservo.printable import MarkerSpec, SheetLayout, render_sheet, sheet_layout
from shapeservo.template import Template


def _barycentric_weights(xy: np.ndarray, rest2: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(N, n) weights: each query point in its containing (or nearest) rest triangle."""
    a, b, c = rest2[tri[:, 0]], rest2[tri[:, 1]], rest2[tri[:, 2]]
    v0, v1 = b - a, c - a
    det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    ok = np.abs(det) > 1e-15
    det = np.where(ok, det, 1.0)
    d = xy[:, None, :] - a[None]
    l1 = (d[..., 0] * v1[None, :, 1] - d[..., 1] * v1[None, :, 0]) / det
    l2 = (v0[None, :, 0] * d[..., 1] - v0[None, :, 1] * d[..., 0]) / det
    l0 = 1.0 - l1 - l2
    worst = np.minimum(np.minimum(l0, l1), l2)
    worst[:, ~ok] = -np.inf
    best = np.argmax(worst, axis=1)
    rows = np.arange(len(xy))
    w = np.zeros((len(xy), len(rest2)))
    for lam, col in ((l0, 0), (l1, 1), (l2, 2)):
        np.add.at(w, (rows, tri[best, col]), lam[rows, best])
    return w


def _tps_weights(xy: np.ndarray, rest2: np.ndarray) -> np.ndarray:
    """(N, n) thin-plate-spline interpolation weights: the smooth surface through the particles.

    Row i gives query point i as a combination of the particles that reproduces every
    particle exactly and every affine map of the rest plane exactly (a flat sheet stays flat).
    """
    c = rest2.mean(0)
    scale = float(np.max(np.ptp(rest2, axis=0))) or 1.0
    p = (rest2 - c) / scale
    q = (xy - c) / scale

    def u(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        r2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = 0.5 * r2 * np.log(r2)
        return np.where(r2 > 0, out, 0.0)

    n = len(p)
    P = np.column_stack([np.ones(n), p])
    L = np.zeros((n + 3, n + 3))
    L[:n, :n] = u(p, p)
    L[:n, n:] = P
    L[n:, :n] = P.T
    A = np.column_stack([u(q, p), np.ones(len(q)), q])  # (N, n + 3)
    weights: np.ndarray = np.linalg.solve(L.T, A.T).T[:, :n]
    return weights


def _axis(lo: float, hi: float, knots: np.ndarray, step: float) -> np.ndarray:
    """Sorted 1D samples from lo to hi including every knot, no gap above ``step``."""
    pts = np.unique(np.concatenate([[lo, hi], knots[(knots > lo) & (knots < hi)]]))
    out = [pts[:1]]
    for a, b in itertools.pairwise(pts):
        k = max(1, int(np.ceil((b - a) / step - 1e-9)))
        out.append(a + (b - a) * np.arange(1, k + 1) / k)
    return np.concatenate(out)


class Renderer:
    """Draws a template's printed sheet on deformed shapes seen by a camera.

    Args:
        template: flat template (rest z constant).
        spec: its markers (dictionary, size, ids).
        camera: the camera; its image size is needed.
        step: largest fine-grid spacing in the rest plane, metres.
        texture_ppm: sheet image resolution, pixels per metre; the renderer
            samples the pyramid level closest to the image's own resolution.
        background: gray level of the background.
        back_gray: gray level of the unprinted back side.
        interpolation: how the sheet between the particles follows the shape: ``"linear"`` (the
            template mesh's flat triangles, exact for the mesh) or ``"smooth"`` (a thin-plate spline
            through the particles: no creases through the markers of a strongly bent coarse mesh).
    """

    def __init__(
        self,
        template: Template,
        spec: MarkerSpec,
        camera: Camera,
        *,
        step: float = 0.006,
        texture_ppm: float = 8000.0,
        background: int = 70,
        back_gray: int = 180,
        interpolation: str = "linear",
    ) -> None:
        template, spec = instance("template", template, Template), instance("spec", spec, MarkerSpec)
        camera = instance("camera", camera, Camera)
        step, texture_ppm = real("step", step, 0.0, lo_open=True), real("texture_ppm", texture_ppm, 0.0, lo_open=True)
        background, back_gray = integer("background", background, 0, 255), integer("back_gray", back_gray, 0, 255)
        if camera.size is None:
            raise InputError("the renderer needs the camera's image size")
        self.template, self.spec, self.camera = template, spec, camera
        self.layout: SheetLayout = sheet_layout(template, spec.marker_size)
        tex, _ = render_sheet(template, spec, texture_ppm, self.layout)
        self.levels: list[tuple[float, np.ndarray]] = [(texture_ppm, tex)]
        while min(self.levels[-1][1].shape) > 64:
            ppm, img = self.levels[-1]
            self.levels.append((ppm / 2.0, cv2.pyrDown(img)))
        self.background, self.back_gray = int(background), int(back_gray)
        rest2 = template.rest[:, :2]
        L = self.layout
        xs = _axis(L.x0, L.x0 + L.width, np.unique(np.round(rest2[:, 0], 12)), step)
        ys = _axis(L.y0, L.y0 + L.height, np.unique(np.round(rest2[:, 1], 12)), step)
        gx, gy = np.meshgrid(xs, ys)
        self.grid_xy = np.column_stack([gx.ravel(), gy.ravel()])
        if interpolation not in ("linear", "smooth"):
            raise InputError(f"interpolation = {interpolation!r} must be 'linear' or 'smooth'")
        self.interpolation = interpolation
        self._dense: np.ndarray | None = None
        if interpolation == "smooth":
            self._dense = _tps_weights(self.grid_xy, rest2)
        weights = _barycentric_weights(self.grid_xy, rest2, template.triangles)
        # at most 3 non-zero weights per row: keep them sparse
        self._idx = np.argsort(-np.abs(weights), axis=1)[:, :3]
        self._w = np.take_along_axis(weights, self._idx, axis=1)
        nx = len(xs)
        r, c = np.meshgrid(np.arange(len(ys) - 1), np.arange(nx - 1), indexing="ij")
        i00 = (r * nx + c).ravel()
        i01, i10, i11 = i00 + 1, i00 + nx, i00 + nx + 1
        self.faces = np.concatenate([np.column_stack([i00, i01, i11]), np.column_stack([i00, i11, i10])])

    def weights(self, xy: ArrayLike) -> FloatArray:
        """(N, n) weights placing rest-plane points (N, 2) on a shape, by the renderer's interpolation."""
        rest2 = self.template.rest[:, :2]
        if self.interpolation == "smooth":
            return _tps_weights(np.asarray(xy, dtype=np.float64), rest2)
        return _barycentric_weights(np.asarray(xy, dtype=np.float64), rest2, self.template.triangles)

    def surface(self, shape: ArrayLike) -> FloatArray:
        """3D positions (N, 3) of the fine grid on a deformed shape (n, 3)."""
        s = points("shape", shape, self.template.n)
        if self._dense is not None:
            dense: FloatArray = self._dense @ s
            return dense
        sparse: FloatArray = np.einsum("nk,nkd->nd", self._w, s[self._idx])
        return sparse

    def render(
        self,
        shape: ArrayLike,
        *,
        occluders: Sequence[ArrayLike] = (),
        occluder_gray: int = 30,
        noise_sigma: float = 0.0,
        blur_sigma: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> UInt8Array:
        """The grayscale uint8 image (h, w) of the sheet on ``shape`` (camera frame, metres).

        Args:
            occluders: polygons (k, 2) in pixels, drawn in front of the sheet.
            noise_sigma: standard deviation of additive Gaussian noise, gray levels.
            blur_sigma: Gaussian blur (defocus) in pixels, applied before the noise.
        """
        w, h = self.camera.size  # type: ignore[misc]
        v3 = self.surface(shape)
        if np.any(v3[:, 2] <= 1e-6):
            raise InputError("part of the sheet is at or behind the camera")
        px = self.camera.project(v3)
        # texture level: about one texel per image pixel (slightly finer)
        img_ppm = float(np.median(self.camera.K[0, 0] / v3[:, 2]))
        ppm, tex = self.levels[0]
        for lv_ppm, lv in self.levels:
            if lv_ppm >= 1.5 * img_ppm:
                ppm, tex = lv_ppm, lv
        # cv2.pyrDown maps level pixel i to pixel 2i of the level above
        uv = self.layout.texture_coords(self.grid_xy, self.levels[0][0]) * (ppm / self.levels[0][0])
        f = self.faces
        P = px[f]  # (m, 3, 2)
        T = uv[f]
        M = np.concatenate([P, np.ones((len(f), 3, 1))], axis=2)  # (m, 3, 3)
        det = np.linalg.det(M)
        good = np.abs(det) > 1e-9
        inv_aff = np.zeros((len(f), 2, 3))
        inv_aff[good] = np.linalg.solve(M[good], T[good]).transpose(0, 2, 1)  # texture = A @ [x, y, 1]
        # facing: the printed side faces the camera when the image triangle keeps the texture's orientation
        tex_area = (T[:, 1, 0] - T[:, 0, 0]) * (T[:, 2, 1] - T[:, 0, 1]) - (T[:, 1, 1] - T[:, 0, 1]) * (
            T[:, 2, 0] - T[:, 0, 0]
        )
        img_area = det  # same orientation formula for the image triangle
        front = np.sign(tex_area) == np.sign(img_area)
        depth = v3[f][:, :, 2].mean(1)
        lo = np.floor(P.min(1))
        hi = np.ceil(P.max(1))
        visible = good & (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < w) & (lo[:, 1] < h)
        order = np.flatnonzero(visible)
        order = order[np.argsort(-depth[order], kind="stable")]
        ids = np.full((h, w), -1, np.int32)
        pts16 = np.rint(P * 16.0).astype(np.int32)
        for t, tri_pts in zip(order.tolist(), pts16[order], strict=True):
            cv2.fillConvexPoly(ids, tri_pts, t, cv2.LINE_8, 4)
        mask = ids >= 0
        yy, xx = np.nonzero(mask)
        tid = ids[yy, xx]
        A = inv_aff[tid]
        mx = np.full((h, w), -1.0, np.float32)
        my = np.full((h, w), -1.0, np.float32)
        mx[yy, xx] = A[:, 0, 0] * xx + A[:, 0, 1] * yy + A[:, 0, 2]
        my[yy, xx] = A[:, 1, 0] * xx + A[:, 1, 1] * yy + A[:, 1, 2]
        out = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=255)
        out = out.astype(np.float64)
        back = np.zeros((h, w), bool)
        back[yy, xx] = ~front[tid]
        out[back] = self.back_gray
        out[~mask] = self.background
        if occluders:
            occ = np.zeros((h, w), np.uint8)
            for poly in occluders:
                q = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
                cv2.fillPoly(occ, [np.rint(q * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
            a = occ.astype(np.float64) / 255.0
            out = out * (1.0 - a) + occluder_gray * a
        if blur_sigma > 0:
            out = cv2.GaussianBlur(out, (0, 0), blur_sigma)
        if noise_sigma > 0:
            rng = rng or np.random.default_rng(0)
            out = out + rng.normal(0.0, noise_sigma, out.shape)
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)

    def marker_visible(self, shape: ArrayLike, occluders: Sequence[ArrayLike] = ()) -> BoolArray:
        """(n,) True where a particle's marker lies inside the image, faces the camera and no occluder covers it."""
        s = points("shape", shape, self.template.n)
        px = self.camera.project(s)
        half = self.spec.marker_size / 2.0
        w, h = self.camera.size  # type: ignore[misc]
        ok = np.ones(len(s), bool)
        rest2 = self.template.rest[:, :2]
        for dx, dy in ((-half, -half), (half, -half), (half, half), (-half, half)):
            corner = self.weights(rest2 + np.array([dx, dy])) @ s
            cp = self.camera.project(corner)
            ok &= (cp[:, 0] >= 2) & (cp[:, 0] < w - 2) & (cp[:, 1] >= 2) & (cp[:, 1] < h - 2)
        for poly in occluders:
            q = np.asarray(poly, dtype=np.float32).reshape(-1, 1, 2)
            for k in range(len(s)):
                if ok[k] and cv2.pointPolygonTest(q, (float(px[k, 0]), float(px[k, 1])), True) > -self._px_radius(s[k]):
                    ok[k] = False
        return ok

    def _px_radius(self, p: np.ndarray) -> float:
        return float(self.camera.K[0, 0] * self.spec.marker_size * 0.75 / p[2])
