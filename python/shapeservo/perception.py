"""Image matching: ArUco marker detection and KLT point tracking, and templates from photos.

A matcher turns a frame into the image points of the particles it sees:
``MatchResult(ids, pixels, n_seen, empty, warnings)``. Marker ``marker_ids[k]``
is printed centred on particle ``k`` (see :mod:`shapeservo.printable`); the
image point of a particle is the centre of its marker (intersection of the
diagonals of the four sub-pixel refined corners).
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import ArrayLike

from shapeservo._io import atomic_file
from shapeservo._validate import (
    BoolArray,
    FloatArray,
    IntArray,
    UInt8Array,
    float_array,
    id_array,
    instance,
    integer,
    real,
)
from shapeservo.camera import Camera
from shapeservo.errors import InputError, TrackingDivergedError
from shapeservo.printable import MarkerSpec, aruco_dictionary, dictionary_size
from shapeservo.quality import loss_reason
from shapeservo.template import Template

if TYPE_CHECKING:
    from cv2.typing import MatLike

log = logging.getLogger("shapeservo.perception")


@dataclass(frozen=True)
class MatchResult:
    """The particles seen in one frame.

    Attributes:
        ids: particle ids (k,), sorted.
        pixels: their image points (k, 2).
        n_seen: k.
        empty: no particle was seen (a valid frame, flagged).
        warnings: frame-level problems (unknown or duplicated marker ids, ...).
        detected: (k,) True where the point comes from a marker detection, False where from KLT.
    """

    ids: IntArray
    pixels: FloatArray
    warnings: tuple[str, ...] = ()
    detected: BoolArray = field(default_factory=lambda: np.zeros(0, bool))

    @property
    def n_seen(self) -> int:
        return len(self.ids)

    @property
    def empty(self) -> bool:
        return len(self.ids) == 0


_quiet_lock = threading.Lock()
_quiet_depth = 0
_quiet_previous = 0


@contextlib.contextmanager
def opencv_quiet() -> Iterator[None]:
    """OpenCV's own log lines off while its decoders run: a damaged TIFF or AVI printed OpenCV's
    ``[ERROR:0@0.066] global grfmt_tiff.cpp:117 ...`` lines beside the package's one-line error, which
    says what could not be read. Nested and concurrent uses restore the level the first one found."""
    global _quiet_depth, _quiet_previous
    log_ = cv2.utils.logging
    with _quiet_lock:
        if _quiet_depth == 0:
            _quiet_previous = log_.getLogLevel()
            log_.setLogLevel(log_.LOG_LEVEL_SILENT)
        _quiet_depth += 1
    try:
        yield
    finally:
        with _quiet_lock:
            _quiet_depth -= 1
            if _quiet_depth == 0:
                log_.setLogLevel(_quiet_previous)


def read_gray(path: str | Path) -> UInt8Array:
    """The image file ``path`` as 8-bit grayscale; an :class:`InputError` naming the file where OpenCV
    cannot read it (not an image, truncated, or more pixels than OpenCV decodes: ``CV_IO_MAX_IMAGE_PIXELS``,
    2^30 by default, which it raises as ``cv2.error`` from inside ``imread``).

    TIFF files are read as stored and converted by :func:`as_gray`'s rules (OpenCV's 8-bit decoder refuses
    32-bit samples: a float TIFF in [0, 1], as scientific cameras write them, was "not an image")."""
    suffix = Path(path).suffix.lower()
    if suffix in (".jpg", ".jpeg") and not _jpeg_ends(Path(path)):
        # libjpeg decodes a truncated file, greys the rest and only prints "Premature end of JPEG file"
        raise InputError(f"cannot read image {path}: the JPEG is truncated (no end-of-image marker)")
    stored = suffix in (".tif", ".tiff")
    try:
        with opencv_quiet():
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED if stored else cv2.IMREAD_GRAYSCALE)
    except cv2.error as exc:
        assertion = "CV_IO_MAX_IMAGE_PIXELS" in str(exc)
        reason = "it claims more pixels than OpenCV decodes (CV_IO_MAX_IMAGE_PIXELS)" if assertion else exc.err
        raise InputError(f"cannot read image {path}: {reason}") from None
    if img is None:
        raise InputError(f"cannot read image {path}: not an image OpenCV can decode, or truncated")
    if stored:
        try:
            return as_gray(img)
        except InputError as exc:
            raise InputError(f"cannot read image {path}: {exc}") from None
    return np.asarray(img, dtype=np.uint8)  # IMREAD_GRAYSCALE gives 8 bits: no copy


def _jpeg_ends(path: Path) -> bool:
    """Whether the JPEG file ends with its end-of-image marker (FF D9), padding after it allowed."""
    try:
        with path.open("rb") as fh:
            fh.seek(max(0, path.stat().st_size - 4096))
            tail = fh.read()
    except OSError:
        return True  # imread reports what it cannot read
    return b"\xff\xd9" in tail


def _read_or_none(path: Path) -> UInt8Array | None:
    """:func:`read_gray` for a frame of a folder: an unreadable one is logged and given as None (flagged)."""
    try:
        return read_gray(path)
    except InputError as exc:
        log.warning("%s", exc)
        return None


def as_gray(image: ArrayLike) -> UInt8Array:
    """A 2D uint8 image from a gray (H, W) or (H, W, 1), BGR (H, W, 3) or BGRA (H, W, 4) array.

    Values are converted where their meaning is clear: uint8 as is, uint16 by its high byte, other
    integers when they lie in [0, 255], floats in [0, 1] scaled by 255 and floats in [0, 255] rounded.
    Anything else (NaN, negative or larger values, bool, complex, 2 channels, ...) is an InputError
    naming the dtype and shape.
    """
    if image is None:
        raise InputError("the frame is missing (None): the image or video could not be read")
    try:
        img = np.asarray(image)
    except (TypeError, ValueError) as exc:
        raise InputError(f"a frame must be an image array: {exc}") from exc
    if img.size == 0:
        raise InputError(f"the frame is empty (shape {img.shape})")
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3, 4))):
        raise InputError(f"a frame must be a gray (H, W), BGR (H, W, 3) or BGRA (H, W, 4) image, got shape {img.shape}")
    img = _as_uint8(img)
    if img.ndim == 3:
        codes = {1: None, 3: cv2.COLOR_BGR2GRAY, 4: cv2.COLOR_BGRA2GRAY}
        code = codes[img.shape[2]]
        img = img[:, :, 0] if code is None else cv2.cvtColor(np.ascontiguousarray(img), code)
    if min(img.shape) < 8:
        raise InputError(f"the frame is too small ({img.shape})")
    return np.ascontiguousarray(img)


def _as_uint8(img: np.ndarray) -> np.ndarray:
    """The pixel values as uint8 where the conversion has one clear meaning (see :func:`as_gray`)."""
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.uint16:
        high_byte: np.ndarray = np.right_shift(img, 8)
        return high_byte.astype(np.uint8)
    kind = img.dtype.kind
    if kind in "iuf":
        lo, hi = img.min(), img.max()
        if kind == "f" and not np.isfinite(img).all():
            raise InputError(f"a {img.dtype} frame of shape {img.shape} holds NaN or inf")
        if lo >= 0 and hi <= 255:
            scale = 255.0 if kind == "f" and hi <= 1.0 else 1.0
            return np.rint(img * scale).astype(np.uint8) if kind == "f" else img.astype(np.uint8)
        raise InputError(
            f"a {img.dtype} frame of shape {img.shape} has values in [{lo}, {hi}]: expected [0, 255] (or [0, 1] "
            "for floats)"
        )
    raise InputError(f"a frame must hold integer or float pixels, got dtype {img.dtype}, shape {img.shape}")


def quad_centres(corners: ArrayLike) -> FloatArray:
    """Intersection of the diagonals of quads (k, 4, 2): the projective centre of each marker."""
    c = float_array("corners", corners, (None, 4, 2))  # not reshaped: a (2, 8) array is not two quads
    h = np.concatenate([c, np.ones((len(c), 4, 1))], axis=2)
    d1 = np.cross(h[:, 0], h[:, 2])
    d2 = np.cross(h[:, 1], h[:, 3])
    x = np.cross(d1, d2)
    ok = np.abs(x[:, 2]) > 1e-12
    out: FloatArray = c.mean(1)
    out[ok] = x[ok, :2] / x[ok, 2:]
    return out


def _id_map(spec: MarkerSpec | None, dictionary: str, n: int | None) -> np.ndarray:
    """Lookup marker id -> particle id (-1: not in the template)."""
    size = dictionary_size(dictionary)
    lut = np.full(size, -1, np.int64)
    if spec is not None:
        ids = id_array(f"marker ids of {dictionary}", spec.marker_ids, size)
        lut[ids] = np.arange(len(ids))
    else:
        m = size if n is None else min(integer("n_particles", n, 0), size)  # particles beyond: no marker
        lut[:m] = np.arange(m)
    return lut


class ArucoMatcher:
    """OpenCV ArucoDetector with sub-pixel corner refinement; a marker's centre is its particle's point.

    Args:
        spec: the template's markers (dictionary and id mapping); or give ``dictionary`` (+ ``n_particles``)
            for marker id k = particle k (of a template of ``n_particles``; where it has more particles than
            the dictionary has markers, those beyond carry none and are never matched).
        refine_win: half size of the cornerSubPix window, pixels.
    """

    def __init__(
        self,
        spec: MarkerSpec | None = None,
        *,
        dictionary: str | None = None,
        n_particles: int | None = None,
        refine_win: int = 2,
    ) -> None:
        if spec is None and dictionary is None:
            raise InputError("ArucoMatcher needs a MarkerSpec or a dictionary name")
        if spec is not None:
            spec = instance("spec", spec, MarkerSpec)
        self.dictionary = spec.dictionary if spec is not None else str(dictionary)
        self.lut = _id_map(spec, self.dictionary, n_particles)
        params = cv2.aruco.DetectorParameters()
        # OpenCV's own sub-pixel step barely moves the corners of small markers: refine them
        # afterwards with cv2.cornerSubPix in a (2 refine_win + 1)^2 window instead.
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
        params.adaptiveThreshWinSizeMin = 5
        params.adaptiveThreshWinSizeMax = 15
        params.adaptiveThreshWinSizeStep = 10
        self.refine_win = integer("refine_win", refine_win, 0, 100)
        self.criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        self.detector = cv2.aruco.ArucoDetector(aruco_dictionary(self.dictionary), params)
        self.last_corners = np.zeros((0, 4, 2))

    @classmethod
    def for_template(cls, template: Template, spec: MarkerSpec, *, refine_win: int = 2) -> ArucoMatcher:
        from shapeservo.printable import check_spec

        check_spec(template, spec)
        return cls(spec, refine_win=refine_win)

    def match(self, image: ArrayLike) -> MatchResult:
        """Detects the markers of one frame."""
        gray = as_gray(image)
        corners, marker_ids, _ = self.detector.detectMarkers(gray)
        warnings: list[str] = []
        if marker_ids is None or len(marker_ids) == 0:
            self.last_corners = np.zeros((0, 4, 2))
            return MatchResult(np.zeros(0, np.int64), np.zeros((0, 2)), ("no marker seen",), np.zeros(0, bool))
        mids = np.asarray(marker_ids, np.int64).reshape(-1)
        flat = np.ascontiguousarray(np.asarray(corners, np.float32).reshape(-1, 1, 2))
        if self.refine_win > 0:
            flat = np.asarray(
                cv2.cornerSubPix(gray, flat, (self.refine_win, self.refine_win), (-1, -1), self.criteria), np.float32
            )
        quads = flat.reshape(-1, 4, 2).astype(np.float64)
        pid = self.lut[mids]
        unknown = pid < 0
        if unknown.any():
            warnings.append(f"marker ids not in the template ignored: {sorted(set(mids[unknown].tolist()))}")
        keep = ~unknown
        uniq, counts = np.unique(pid[keep], return_counts=True)
        dup = uniq[counts > 1]
        if dup.size:
            warnings.append(f"particles seen twice in one frame ignored: {dup.tolist()}")
            keep &= ~np.isin(pid, dup)
        pid, quads = pid[keep], quads[keep]
        order = np.argsort(pid)
        pid, quads = pid[order], quads[order]
        self.last_corners = quads
        for w in warnings:
            log.warning(w)
        return MatchResult(pid, quad_centres(quads), tuple(warnings), np.ones(len(pid), bool))

    __call__ = match


class KltMatcher:
    """Pyramidal Lucas-Kanade tracking of the particles' points with a forward-backward check.

    The first frame, and any frame where fewer than ``reseed_fraction`` of the
    most points seen so far survive (or every ``redetect_every`` frames), is
    matched by the ``detector``; detections then replace tracked points.

    Args:
        detector: an ArucoMatcher (or any object with ``match(image) -> MatchResult``).
        win_size: LK window side, pixels.
        max_level: pyramid levels.
        fb_threshold: largest forward-backward distance kept, pixels.
    """

    def __init__(
        self,
        detector: ArucoMatcher,
        *,
        win_size: int = 21,
        max_level: int = 3,
        fb_threshold: float = 0.5,
        reseed_fraction: float = 0.9,
        redetect_every: int = 0,
    ) -> None:
        if not isinstance(detector, ArucoMatcher):
            raise InputError(f"detector must be an ArucoMatcher (it finds the markers), got {type(detector).__name__}")
        self.detector = detector
        win = integer("win_size", win_size, 3, 1001)
        self.win = (win, win)
        self.max_level = integer("max_level", max_level, 0, 16)
        self.fb = real("fb_threshold", fb_threshold, 0.0, lo_open=True)
        self.reseed_fraction = real("reseed_fraction", reseed_fraction, 0.0, 1.0)
        self.redetect_every = integer("redetect_every", redetect_every, 0)
        self.criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        self.reset()

    def reset(self) -> None:
        self._pyr: np.ndarray | None = None
        self._ids = np.zeros(0, np.int64)
        self._pts = np.zeros((0, 2), np.float32)
        self._best = 0
        self._since = 0
        self.detections = 0

    def match(self, image: ArrayLike) -> MatchResult:
        gray = as_gray(image)
        pyr = gray  # (OpenCV 5's Python binding takes images, not prebuilt pyramids)
        warnings: list[str] = []
        ids, pts = np.zeros(0, np.int64), np.zeros((0, 2), np.float32)
        if self._pyr is not None and len(self._ids) and self._pyr.shape == gray.shape:
            p0 = self._pts.reshape(-1, 1, 2)
            p1, st, _ = cv2.calcOpticalFlowPyrLK(
                self._pyr, pyr, p0, None, winSize=self.win, maxLevel=self.max_level, criteria=self.criteria
            )
            pb, st2, _ = cv2.calcOpticalFlowPyrLK(
                pyr, self._pyr, p1, None, winSize=self.win, maxLevel=self.max_level, criteria=self.criteria
            )
            fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
            h, w = gray.shape
            q = p1.reshape(-1, 2)
            ok = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < self.fb)
            ok &= (q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)
            ids, pts = self._ids[ok], q[ok]
        self._since += 1
        need = (
            self._pyr is None
            or len(ids) < self.reseed_fraction * self._best
            or len(ids) == 0
            or (self.redetect_every > 0 and self._since >= self.redetect_every)
        )
        detected = np.zeros(len(ids), bool)
        if need:
            det = self.detector.match(gray)
            self.detections += 1
            self._since = 0
            warnings.extend(w for w in det.warnings if w != "no marker seen")
            keep = ~np.isin(ids, det.ids)
            ids = np.concatenate([det.ids, ids[keep]])
            pts = np.concatenate([det.pixels.astype(np.float32), pts[keep]])
            detected = np.concatenate([np.ones(len(det.ids), bool), np.zeros(int(keep.sum()), bool)])
            order = np.argsort(ids)
            ids, pts, detected = ids[order], pts[order], detected[order]
        self._pyr, self._ids, self._pts = pyr, ids, np.ascontiguousarray(pts, np.float32)
        self._best = max(self._best, len(ids))
        if len(ids) == 0:
            warnings.append("no particle seen")
        return MatchResult(ids, pts.astype(np.float64), tuple(warnings), detected)

    __call__ = match


# ------------------------------------------------------------------ templates from photos


def refine_quads_by_edges(image: ArrayLike, quads: ArrayLike, cells: int) -> FloatArray:
    """Marker corners (k, 4, 2) re-estimated as intersections of lines fitted to the markers' outer edges.

    Along each side (its middle 70 %) the image is sampled across the edge, from inside the
    black border (0.8 cell deep) to the white outside; the edge point is where the profile
    crosses half-way between its darkest and brightest values, which a symmetric blur does not
    move. A total-least-squares line through those points gives each side; neighbouring sides
    intersect in the corners. Unlike corner-based refinement this does not pull the corners of
    small, blurred markers inwards. A marker whose edges cannot be measured keeps its corners.

    Args:
        image: the frame.
        quads: detected corners, clockwise from the marker's top-left.
        cells: cells across a marker including its border (bits + 2).
    """
    gray = as_gray(image).astype(np.float32)
    q_all = np.asarray(quads, dtype=np.float64).reshape(-1, 4, 2)
    out: FloatArray = q_all.copy()
    step = 0.2
    for m, q in enumerate(q_all):
        centre = q.mean(0)
        side = float(np.mean(np.linalg.norm(np.roll(q, -1, axis=0) - q, axis=1)))
        reach = max(1.0, 0.8 * side / cells)
        offs = np.arange(-reach, reach + 1e-9, step)
        lines = []
        for i in range(4):
            a, b = q[i], q[(i + 1) % 4]
            length = float(np.linalg.norm(b - a))
            if length < 3.0:
                break
            d = (b - a) / length
            nrm = np.array([d[1], -d[0]])
            if nrm @ (0.5 * (a + b) - centre) < 0:
                nrm = -nrm  # outward
            ts = np.linspace(0.15, 0.85, max(5, int(length)))
            base = a + ts[:, None] * (b - a)
            sample = base[:, None, :] + offs[None, :, None] * nrm
            vals = cv2.remap(
                gray,
                np.ascontiguousarray(sample[..., 0], np.float32),
                np.ascontiguousarray(sample[..., 1], np.float32),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            ).astype(np.float64)
            pts = []
            for row, p0 in zip(vals, base, strict=True):
                lo, hi = row.min(), row.max()
                if hi - lo < 20.0 or row[0] > row[-1]:
                    continue
                above = np.flatnonzero(row >= 0.5 * (lo + hi))
                j = int(above[0])
                if j == 0:
                    continue
                f = (0.5 * (lo + hi) - row[j - 1]) / (row[j] - row[j - 1])
                pts.append(p0 + (offs[j - 1] + f * step) * nrm)
            if len(pts) < 3:
                break
            e = np.asarray(pts)
            c = e.mean(0)
            direction = np.linalg.svd(e - c)[2][0]
            lines.append(np.cross([*c, 1.0], [*(c + direction), 1.0]))
        if len(lines) != 4:
            continue
        corners = []
        for i in range(4):
            x = np.cross(lines[(i - 1) % 4], lines[i])  # side i-1 (ends at corner i) and side i (starts there)
            if abs(x[2]) < 1e-12:
                break
            corners.append(x[:2] / x[2])
        if len(corners) == 4 and np.max(np.linalg.norm(np.asarray(corners) - q, axis=1)) < 0.25 * side:
            out[m] = corners
    return out


@dataclass(frozen=True)
class PhotoTemplate:
    """A rest shape measured from one photo of the flattened object.

    Attributes:
        template: particles in marker-id order, z = 0, metres, Delaunay mesh.
        marker_ids: marker id of each particle.
        spec: the MarkerSpec to save with the template.
        plane_normal: the sheet's normal in the camera frame.
    """

    template: Template
    marker_ids: IntArray
    spec: MarkerSpec
    plane_normal: FloatArray


def template_from_photo(
    image: ArrayLike,
    camera: Camera,
    *,
    marker_size_m: float,
    dictionary: str,
    bending: float = 1.0,
    min_markers: int = 4,
) -> PhotoTemplate:
    """The rest shape of a flat marker sheet from one photo.

    Markers are detected, their corners undistorted, each marker's pose is
    estimated (solvePnP, IPPE_SQUARE); the sheet's plane is fitted to all
    corners, the marker centres' lines of sight are intersected with it, and
    the scale is fixed so that the markers' mean side equals ``marker_size_m``.
    The corners are those of :func:`refine_quads_by_edges` (lines fitted to the
    markers' outer edges): corner refinement alone puts the corners of small
    markers about 0.2 px inside, 1.5 % of scale.
    The in-plane axes follow the markers' edges (x along the top edge of the
    markers); the origin is the centroid.
    """
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a shapeservo.Camera (e.g. Camera.load(...)), got {type(camera).__name__}")
    marker_size_m = real("marker_size_m", marker_size_m, 0.0, lo_open=True)
    matcher = ArucoMatcher(dictionary=dictionary)
    res = matcher.match(image)
    quads = matcher.last_corners
    if len(res.ids) < max(3, int(min_markers)):
        raise InputError(f"only {len(res.ids)} markers of {dictionary} found in the photo; need {min_markers}")
    quads = refine_quads_by_edges(image, quads, int(aruco_dictionary(dictionary).markerSize) + 2)
    centres_px = quad_centres(quads)
    s = float(marker_size_m)
    obj = np.array([[-s / 2, s / 2, 0], [s / 2, s / 2, 0], [s / 2, -s / 2, 0], [-s / 2, -s / 2, 0]])
    K = camera.K
    dist = camera.dist if camera.dist is not None else np.zeros(5)
    cloud = []
    for q in quads:
        ok, rvec, tvec = cv2.solvePnP(obj, q.reshape(4, 1, 2), K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            continue
        R, _ = cv2.Rodrigues(rvec)
        cloud.append(obj @ R.T + tvec.ravel())
    if len(cloud) < 3:
        raise InputError("marker poses could not be estimated")
    cloud_arr = np.concatenate(cloud)
    centroid = cloud_arr.mean(0)
    _, _, vt = np.linalg.svd(cloud_arr - centroid)
    normal = vt[2] / np.linalg.norm(vt[2])
    if normal @ centroid > 0:
        normal = -normal
    dist_plane = float(-normal @ centroid)  # plane: n . X + d = 0 with d > 0 (camera on the normal's side)

    def on_plane(pix: np.ndarray) -> np.ndarray:
        r = camera.rays(pix)
        t = -dist_plane / (r @ normal)
        on: np.ndarray = r * t[:, None]
        return on

    corners3 = on_plane(quads.reshape(-1, 2)).reshape(-1, 4, 3)
    sides = np.linalg.norm(np.roll(corners3, -1, axis=1) - corners3, axis=2)
    scale = s / float(np.mean(sides))
    corners3 *= scale
    centres3 = on_plane(centres_px) * scale
    # in-plane frame: x along the markers' top edges (corner 0 -> 1)
    ex = (corners3[:, 1] - corners3[:, 0]).sum(0)
    ex -= normal * (ex @ normal)
    ex /= np.linalg.norm(ex)
    ey = np.cross(-normal, ex)  # image-down direction of the markers (corner 0 -> 3) for a sheet facing the camera
    if ey @ (corners3[:, 3] - corners3[:, 0]).sum(0) < 0:
        ey = -ey
    c0 = centres3.mean(0)
    xy = np.column_stack([(centres3 - c0) @ ex, (centres3 - c0) @ ey])
    rest = np.column_stack([xy, np.zeros(len(xy))])
    spec_ids = np.array([int(np.flatnonzero(matcher.lut == p)[0]) for p in res.ids], np.int64)
    template = Template(rest, bending=bending)
    spec = MarkerSpec(dictionary, s, spec_ids)
    return PhotoTemplate(template, spec_ids, spec, normal)


# ------------------------------------------------------------------ video sources and the track pipeline

_IMAGE_EXT = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp"}


def open_source(source: str | int | os.PathLike[str]) -> Iterator[tuple[str, MatLike | None]]:
    """Iterator of (name, frame or None) over a video file, a folder of images, a camera index or a stream URL.

    ShapeServoError when the source cannot be opened; a frame that cannot be read
    inside a folder gives (name, None) so that the run goes on. A URL (``rtsp://``,
    ``http://``, ...: anything with ``://``) is opened by OpenCV's ``VideoCapture``.
    """

    if isinstance(source, bool) or not isinstance(source, int | str | os.PathLike):
        raise InputError(f"source must be a path, a URL or a camera index, got {type(source).__name__}")
    if isinstance(source, os.PathLike):
        source = os.fspath(source)
    if isinstance(source, int) and source < 0:  # cv2.VideoCapture(-1) crashed the interpreter (SIGSEGV)
        raise InputError(f"camera index {source} is negative: cameras are numbered from 0")
    if isinstance(source, int) or (isinstance(source, str) and source.isdigit()):
        cap = cv2.VideoCapture(int(source))
        if not cap.isOpened():
            raise InputError(f"cannot open camera {source}")
        return _video_frames(cap, f"camera{source}")
    if "://" in source:
        cap = cv2.VideoCapture(source)
        if not cap.isOpened():
            raise InputError(f"cannot open stream {source}")
        return _video_frames(cap, "stream")
    path = Path(source)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in _IMAGE_EXT)
        if not files:
            raise InputError(f"folder {path} holds no images ({', '.join(sorted(_IMAGE_EXT))})")
        return ((p.name, _read_or_none(p)) for p in files)
    if not path.exists():
        raise InputError(f"source {path} does not exist")
    if not path.is_file():  # a FIFO or a device: OpenCV would wait on it forever
        raise InputError(f"source {path} is not a regular file, a folder, a camera index or a URL")
    if path.suffix.lower() in _IMAGE_EXT:
        return iter([(path.name, read_gray(path))])
    with opencv_quiet():
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise InputError(f"cannot open video {path} (not a video file, or no codec)")
        ok, first = cap.read()
    if not ok or first is None:
        raise InputError(f"video {path} has no readable frame")
    return _video_frames(cap, path.name, first)


def source_length(source: str | int) -> int | None:
    """The number of frames :func:`open_source` will give: the images of a folder, 1 for an image, the frame
    count a video declares; None for a camera or a video that declares none."""

    if isinstance(source, int) or (isinstance(source, str) and source.isdigit()):
        return None
    path = Path(source)
    if path.is_dir():
        return sum(1 for p in path.iterdir() if p.suffix.lower() in _IMAGE_EXT)
    if path.suffix.lower() in _IMAGE_EXT:
        return 1
    cap = cv2.VideoCapture(str(path))
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
    cap.release()
    return count if count > 0 else None


def _video_frames(
    cap: cv2.VideoCapture, name: str, first: MatLike | None = None
) -> Iterator[tuple[str, MatLike | None]]:
    i = 0
    if first is not None:
        yield f"{name}#{i}", first
        i += 1
    while True:
        with opencv_quiet():
            ok, frame = cap.read()
        if not ok:
            break
        yield f"{name}#{i}", frame
        i += 1
    cap.release()


class _WrongCameraError(InputError):
    """The first frame does not have the camera's image size (raised out of :func:`track_frames`)."""


@dataclass
class TrackRun:
    """Per-frame output of :func:`track_frames` (F frames, n particles).

    ``ok``: the frame was tracked and its shape explains its matches; ``lost``: the frame was tracked
    but the tracker declared it lost (:attr:`shapeservo.TrackResult.lost`; its reason is in ``flags``),
    so it holds the previous shape and the next frame starts from scratch; ``reprojection_rms_px``: the
    fit's reprojection error (NaN where nothing was tracked).
    """

    shapes: FloatArray
    n_seen: IntArray
    ok: BoolArray
    flags: list[str]
    names: list[str]
    residual: FloatArray
    iterations: IntArray
    lost: BoolArray
    reprojection_rms_px: FloatArray

    def save(self, path: str | PathLike[str], *, overwrite: bool = False) -> Path:
        """Writes the run as NPZ to ``path``, atomically; an existing file is an InputError unless
        ``overwrite``. Returns the path."""
        with atomic_file(path, overwrite=overwrite) as tmp:
            self.write_npz(tmp)
        return Path(path)

    def write_npz(self, path: Path) -> None:
        """The NPZ of :meth:`save` written to ``path`` in place (for a writer that publishes it itself)."""
        with path.open("wb") as f:  # a file object: np.savez would add .npz to a name without it
            np.savez(
                f,
                shapes=self.shapes,
                n_seen=self.n_seen,
                ok=self.ok,
                flags=np.asarray(self.flags, dtype=str),
                names=np.asarray(self.names, dtype=str),
                residual=self.residual,
                iterations=self.iterations,
                lost=self.lost,
                reprojection_rms_px=self.reprojection_rms_px,
            )


def _known(ids: ArrayLike | None, pts: ArrayLike | None, n: int) -> tuple[IntArray | None, FloatArray | None]:
    """The gripped particles of :func:`track_frames`: ids (k,) and points (k, 3) or (frames, k, 3), checked once."""
    if ids is None or pts is None:
        if (ids is None) != (pts is None):
            raise InputError("known_ids and known_points must be given together")
        return None, None
    kid = id_array("known_ids", ids, n)
    arr = np.asarray(pts)
    kpt = float_array("known_points", arr, (None, len(kid), 3) if arr.ndim == 3 else (len(kid), 3))
    behind = np.argwhere(kpt[..., 2] <= 0.0)  # refused here, before the run: each frame refused them one by one
    if behind.size:
        where = behind[0]
        frame = f"frame {int(where[0])}, " if kpt.ndim == 3 else ""
        raise InputError(
            f"known_points: particle {int(kid[where[-1]])} ({frame}z = {kpt[tuple(where)][2]:.4g} m) is at or behind "
            "the camera; known points are in the camera frame, in front of it (z > 0)"
        )
    return kid, kpt


def track_frames(
    frames: Iterable[tuple[str, ArrayLike | None]],  # (name, frame or None)
    template: Template,
    camera: Camera,
    matcher: ArucoMatcher | KltMatcher,
    *,
    known_ids: ArrayLike | None = None,
    known_points: ArrayLike | None = None,
    progress: bool = False,
    total: int | None = None,
    tracker_kwargs: dict[str, Any] | None = None,
    recorder: Any = None,
) -> TrackRun:
    """Matches and tracks every frame: from scratch until a frame has >= 3 particles, warm-started after.

    ``recorder`` (a started :class:`shapeservo.viz.Recorder`) is given one frame per source frame: a
    :class:`shapeservo.viz.video.VideoRecorder` writes the frames with the tracked mesh as a video (checked
    and renamed into place when closed), a Rerun recorder a recording.

    A frame that is unreadable, empty or has no usable match is logged,
    flagged and given the previous shape (NaN before the first tracked frame). So is a frame the
    tracker declares lost (its shape does not explain the matches, or is behind the camera: see
    :mod:`shapeservo.quality`); the frame after it starts from scratch, as the servo loop does.
    """
    from shapeservo.tracker import ShapeTracker

    if not callable(getattr(matcher, "match", None)):  # an ArucoMatcher, a KltMatcher or one of the caller's
        raise InputError(
            f"matcher must have a match(gray) method (an ArucoMatcher or a KltMatcher), got {type(matcher).__name__}"
        )
    if isinstance(frames, str | bytes) or not isinstance(frames, Iterable):
        raise InputError(f"frames must be (name, image) pairs, such as open_source(...) gives, got {frames!r}")
    if tracker_kwargs is not None and not isinstance(tracker_kwargs, dict):
        raise InputError(f"tracker_kwargs must be a dict of ShapeTracker options, got {type(tracker_kwargs).__name__}")
    tracker = ShapeTracker(template, camera, **(tracker_kwargs or {}))
    known_ids, known_points = _known(known_ids, known_points, template.n)
    shapes: list[np.ndarray] = []
    n_seen: list[int] = []
    oks: list[bool] = []
    flags: list[str] = []
    names: list[str] = []
    residual: list[float] = []
    iters: list[int] = []
    lost: list[bool] = []
    reprojection: list[float] = []
    current: np.ndarray | None = None  # the last shape that explained its matches
    restart = True  # the next frame starts from scratch (the first, or the one after a lost frame)
    it = frames
    if progress:
        from shapeservo._progress import bar

        it = bar(frames, total=total, unit="frame", desc="tracking")
    for name, frame in it:
        flag, match, res, frame_lost = "", None, None, False
        if known_points is not None and known_points.ndim == 3 and len(shapes) >= len(known_points):
            raise InputError(f"known_points has {len(known_points)} frames; the source has more")
        try:
            if frame is None:
                raise InputError("unreadable frame")
            gray = as_gray(frame)
            if camera.size is not None and (gray.shape[1], gray.shape[0]) != camera.size:
                size = f"frame is {gray.shape[1]} x {gray.shape[0]}, the camera {camera.size[0]} x {camera.size[1]}"
                if not shapes:  # the camera file is not this source's: every frame would be flagged
                    raise _WrongCameraError(f"the source's first {size}: is the camera file for this source?")
                raise InputError(size)
            match = matcher.match(gray)
            if match.warnings:
                flag = "; ".join(match.warnings)
            kid = known_ids
            kpt = (
                None
                if known_points is None
                else (known_points[len(shapes)] if known_points.ndim == 3 else known_points)
            )
            if restart:
                if match.n_seen + (0 if kid is None else len(kid)) < 3:
                    raise InputError(f"{match.n_seen} particles seen; the first shape needs 3")
                r = tracker.initialize_result(match.pixels, match.ids, known_ids=kid, known_points=kpt, refine=False)
            else:
                r = tracker.track(match.pixels, match.ids, known_ids=kid, known_points=kpt)
            res, frame_lost, restart = r, r.lost, r.lost
            if frame_lost:
                reason = loss_reason(r.quality, tracker.loss)
                flag = f"{flag}; tracking lost: {reason}" if flag else f"tracking lost: {reason}"
                log.warning("frame %s: tracking lost: %s", name, reason)
            else:
                current = r.shape.copy()
        except _WrongCameraError:
            raise
        except (InputError, TrackingDivergedError, cv2.error) as exc:
            flag = f"{flag}; {exc}" if flag else str(exc)
            log.warning("frame %s: %s", name, exc)
        shapes.append(current if current is not None else np.full((template.n, 3), np.nan))
        n_seen.append(0 if match is None else match.n_seen)
        oks.append(res is not None and not frame_lost)
        lost.append(frame_lost)
        reprojection.append(np.nan if res is None else res.quality.reprojection_rms_px)
        flags.append(flag)
        names.append(str(name))
        residual.append(np.nan if res is None else res.residual)
        iters.append(0 if res is None else res.iterations)
        if recorder is not None:
            from shapeservo.viz.scene import track_frame

            recorder.record(track_frame(len(shapes) - 1, frame, current, match, res))
    if not shapes:
        raise InputError("the source gave no frame")
    return TrackRun(
        np.stack(shapes),
        np.asarray(n_seen),
        np.asarray(oks),
        flags,
        names,
        np.asarray(residual),
        np.asarray(iters),
        np.asarray(lost),
        np.asarray(reprojection),
    )
