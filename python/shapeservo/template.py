"""The template: rest shape, mesh and deformation law of the object."""

from __future__ import annotations

from collections.abc import Callable
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from shapeservo import _core
from shapeservo._io import as_path, atomic_file
from shapeservo._load import read_npz, scalar
from shapeservo._validate import MAX_COUNT, FloatArray, IntArray, float_array, integer, number, points
from shapeservo.errors import InputError

if TYPE_CHECKING:
    from shapeservo.camera import Camera

_FORMAT = "shapeservo-template-1"


class Template:
    """Rest shape (n x 3, metres), triangle mesh and distance constraints.

    A-constraints are the mesh edges (strength 1), B-constraints join
    second-order neighbours (strength ``bending`` = β in (0, 1]).

    Args:
        points: rest positions (n, 3) in metres.
        triangles: (m, 3) vertex indices; None builds a Delaunay triangulation
            (the Rust ``delaunator`` crate) of the points projected on their
            best-fit plane.
        bending: β, the resistance to bending.
    """

    def __init__(self, points: ArrayLike, triangles: ArrayLike | None = None, *, bending: float = 1.0) -> None:
        rest = _points_or_raise(points)
        tri = None if triangles is None else _triangles(triangles)
        self._core = _core.TemplateCore(rest, tri, number("bending (beta)", bending))

    def __reduce__(self) -> tuple[Callable[..., Template], tuple[FloatArray, IntArray, float]]:
        """Pickled as its rest shape, mesh and β, rebuilt as :meth:`load` rebuilds a saved template (for
        ``multiprocessing``, ``copy.deepcopy``)."""
        return (_rebuilt, (self.rest, self.triangles, self.bending))

    @classmethod
    def grid(cls, rows: int, cols: int, width: float, height: float, *, bending: float = 1.0) -> Template:
        """A flat rows x cols grid of width x height metres in z = 0, centred on the origin.

        Particle ``r * cols + c`` is at row r (y) and column c (x).
        """
        r, c = integer("rows", rows, hi=MAX_COUNT), integer("cols", cols, hi=MAX_COUNT)  # the core caps the size
        if r < 2 or c < 2:
            raise InputError(f"a grid needs at least 2 rows and 2 columns, got {r} x {c}")
        w, h = number("width", width), number("height", height)
        if w * w + h * h == np.inf:  # finite but huge: the rest lengths would overflow to inf
            raise InputError(f"width = {w:g} x height = {h:g} m is too large: the rest lengths overflow float64")
        self = cls.__new__(cls)
        self._core = _core.TemplateCore.grid(r, c, w, h, number("bending (beta)", bending))
        return self

    @classmethod
    def from_photo(
        cls, image: ArrayLike, camera: Camera, *, marker_size_m: float, dictionary: str, bending: float = 1.0
    ) -> Template:
        """The rest shape of a flattened object from one photo of its ArUco markers.

        Markers are detected, the sheet's plane is fitted, and the scale is set
        by the printed marker size; particle k is the k-th detected marker in id
        order. See :func:`shapeservo.perception.template_from_photo`, which also
        returns the marker ids and the plane.
        """
        from shapeservo.perception import template_from_photo

        photo = template_from_photo(image, camera, marker_size_m=marker_size_m, dictionary=dictionary, bending=bending)
        return photo.template

    @classmethod
    def _from_core(cls, core: _core.TemplateCore) -> Template:
        self = cls.__new__(cls)
        self._core = core
        return self

    @property
    def rest(self) -> FloatArray:
        """Rest positions (n, 3), metres."""
        return self._core.rest

    @property
    def triangles(self) -> IntArray:
        """Mesh triangles (m, 3)."""
        return self._core.triangles

    @property
    def edges_a(self) -> IntArray:
        """A-constraints: unique mesh edges (k, 2), i < j."""
        return self._core.edges_a

    @property
    def edges_b(self) -> IntArray:
        """B-constraints: second-order neighbours that are not mesh edges (k, 2), i < j."""
        return self._core.edges_b

    @property
    def bending(self) -> float:
        """β, the strength of the B-constraints."""
        return self._core.bending

    @property
    def n(self) -> int:
        """Number of particles."""
        return len(self._core)

    def __len__(self) -> int:
        return self.n

    def __repr__(self) -> str:
        return (
            f"Template(n={self.n}, triangles={len(self.triangles)}, A={len(self.edges_a)}, "
            f"B={len(self.edges_b)}, bending={self.bending})"
        )

    def with_bending(self, bending: float) -> Template:
        """The same mesh with another β."""
        return Template(self.rest, self.triangles, bending=bending)

    def save(self, path: str | PathLike[str], *, overwrite: bool = False) -> Path:
        """Writes the template as NPZ (rest, triangles, bending), atomically; returns the path.

        An existing file is an InputError unless ``overwrite``.
        """
        with atomic_file(path, overwrite=overwrite) as tmp:
            self.write_npz(tmp)
        return Path(path)

    def write_npz(self, path: str | PathLike[str]) -> None:
        """Writes the NPZ of :meth:`save` to ``path`` in place (not atomically: for a writer that publishes
        it with other files, as ``make_template`` does)."""
        with as_path(path, "template file").open("wb") as f:
            np.savez(f, format=_FORMAT, rest=self.rest, triangles=self.triangles, bending=self.bending)

    @classmethod
    def load(cls, path: str | PathLike[str]) -> Template:
        """Reads a template written by :meth:`save`; InputError naming the file for anything else
        (a damaged, truncated or foreign file, a FIFO, a header declaring absurd sizes: see ``_load``)."""
        data = read_npz(path, "template file")
        where = f"template file {path}"
        if "format" not in data or data["format"].dtype.kind != "U" or scalar(data, "format", where) != _FORMAT:
            raise InputError(f"{path} is not a shapeservo template file (format key missing or wrong)")
        for key in ("rest", "triangles"):
            if key not in data:
                raise InputError(f"{where} lacks the key {key!r}")
        bending = scalar(data, "bending", where)  # its message names the file already
        try:
            return cls(data["rest"], data["triangles"], bending=bending)
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from exc


def _rebuilt(rest: FloatArray, triangles: IntArray, bending: float) -> Template:
    """A pickled :class:`Template` back."""
    return Template(rest, triangles, bending=bending)


def _points_or_raise(value: ArrayLike) -> FloatArray:
    arr = points("points", value)
    if len(arr) < 3:
        raise InputError(f"a template needs at least 3 particles, got {len(arr)}")
    with np.errstate(over="ignore", invalid="ignore"):
        span = np.ptp(arr, axis=0)
        extent = float(np.dot(span, span))
    if not np.isfinite(extent):
        # the rest lengths |p_i - p_j| would overflow to inf and the tracker would return NaN
        raise InputError(f"points are too far apart: their extent {span.tolist()} overflows float64 distances")
    return arr


def _triangles(value: ArrayLike) -> IntArray:
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"triangles must be an (M, 3) array of vertex indices: {exc}") from exc
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"triangles must have shape (M, 3), got {arr.shape}")
    if np.issubdtype(arr.dtype, np.unsignedinteger) and arr.size and int(arr.max()) > np.iinfo(np.int64).max:
        # before the cast to int64, which would wrap such indices to negative numbers
        raise InputError(f"triangles: vertex {int(arr.max())} is out of range")
    if not np.issubdtype(arr.dtype, np.integer):
        as_float = float_array("triangles", arr, (None, 3))
        if np.any(as_float != np.round(as_float)):
            raise InputError("triangles must hold integer vertex indices")
        if np.any(np.abs(as_float) > 2.0**62):
            huge = as_float[np.abs(as_float) > 2.0**62][0]
            raise InputError(f"triangles: vertex {huge:g} is out of range")
        arr = as_float
    return np.ascontiguousarray(arr, dtype=np.int64)
