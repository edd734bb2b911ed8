"""Printable marker sheets: an ArUco marker centred on every particle of a flat template.

Marker ``marker_ids[k]`` (by default ``k``) is printed centred on particle ``k``.
A marker template is stored as the template NPZ plus a JSON side file with the
same stem (``NAME.npz`` + ``NAME.json``) holding the dictionary name, the marker
size and the id mapping.

Texture coordinates: the sheet image has ``ppm`` pixels per metre; pixel
``(u, v)`` (OpenCV convention, integer coordinates at pixel centres) lies at
rest-plane point ``x = x0 + (u + 0.5) / ppm``, ``y = y0 + (v + 0.5) / ppm``:
image columns follow the template's x axis and rows its y axis.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike

from shapeservo._io import atomic_file, check_output, write_errors_name, write_json
from shapeservo._load import read_json
from shapeservo._validate import FloatArray, IntArray, UInt8Array, id_array, instance, integer, real
from shapeservo.errors import InputError
from shapeservo.template import Template

#: Below this many pixels per marker cell ``make_template`` detects the markers in its own image first.
CHECKED_BELOW_PX_PER_CELL = 5.0
#: Above this many pixels (the template's area at the dpi) ``make_template(progress=True)`` says what it does.
BIG_SHEET_PX = 2e7
#: The most markers (particles) a printable sheet may have: the size of the largest 4x4 dictionary.
MAX_MARKERS = 1000
#: The highest resolution of the printable PNG, dots per inch.
MAX_DPI = 4800.0

SIDE_FORMAT = "shapeservo-markers-1"
INCH = 0.0254


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The predefined OpenCV ArUco dictionary called ``name`` (e.g. ``"DICT_4X4_100"``)."""
    key = str(name).upper()
    if not key.startswith("DICT_") or not hasattr(cv2.aruco, key):
        raise InputError(f"unknown ArUco dictionary {name!r} (expected e.g. DICT_4X4_50, DICT_5X5_100)")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, key))


def dictionary_size(name: str) -> int:
    """Number of markers in the dictionary."""
    return int(aruco_dictionary(name).bytesList.shape[0])


def smallest_dictionary(n: int, bits: int = 4) -> str:
    """The smallest ``DICT_{bits}X{bits}_*`` dictionary with at least n markers."""
    for size in (50, 100, 250, 1000):
        if size >= n:
            return f"DICT_{bits}X{bits}_{size}"
    raise InputError(f"no {bits}x{bits} ArUco dictionary has {n} markers (at most 1000)")


def marker_bits(dictionary: str, marker_id: int) -> UInt8Array:
    """The marker's cells including its one-cell black border, (b+2, b+2) uint8 0/255."""
    d = aruco_dictionary(dictionary)
    b = int(d.markerSize)
    if not 0 <= int(marker_id) < dictionary_size(dictionary):
        raise InputError(f"marker id {marker_id} is not in {dictionary} (0..{dictionary_size(dictionary) - 1})")
    return np.asarray(cv2.aruco.generateImageMarker(d, int(marker_id), b + 2, borderBits=1), np.uint8)


@dataclass(frozen=True)
class MarkerSpec:
    """How a template is printed: dictionary, marker side (m) and the marker id of each particle."""

    dictionary: str
    marker_size: float
    marker_ids: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def id_to_particle(self) -> dict[int, int]:
        return {int(m): k for k, m in enumerate(self.marker_ids)}

    def to_dict(self, n: int) -> dict[str, object]:
        return {
            "format": SIDE_FORMAT,
            "dictionary": self.dictionary,
            "marker_size_m": float(self.marker_size),
            "n_particles": int(n),
            "marker_ids": [int(v) for v in self.marker_ids],
        }


def check_spec(template: Template, spec: MarkerSpec) -> None:
    """ShapeServoError unless ``spec`` fits ``template`` (ids unique, in the dictionary, one per particle)."""
    template, spec = instance("template", template, Template), instance("markers", spec, MarkerSpec)
    size = dictionary_size(spec.dictionary)
    ids = np.asarray(spec.marker_ids)
    if ids.ndim != 1 or (ids.size and ids.dtype.kind not in "iu"):  # 0.5 was truncated to marker 0 when drawn
        raise InputError(f"marker ids must be a 1-D array of integers, got dtype {ids.dtype} and shape {ids.shape}")
    if len(ids) != template.n:
        raise InputError(f"the marker file maps {len(ids)} markers but the template has {template.n} particles")
    if len(ids) and (ids.min() < 0 or ids.max() >= size):
        raise InputError(f"marker ids up to {int(ids.max())} do not fit {spec.dictionary}, which has {size} markers")
    if len(np.unique(ids)) != len(ids):
        raise InputError("the marker file maps the same marker id to two particles")
    real("marker size (m)", spec.marker_size, 0.0, lo_open=True)


def default_marker_size(template: Template, fraction: float = 0.65) -> float:
    """``fraction`` of the smallest distance between two particles, metres."""
    p = template.rest
    d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
    d[np.diag_indices(len(p))] = np.inf
    return float(fraction * d.min())


def _marker_gap(template: Template) -> float:
    """The side (m) from which two of the template's axis-aligned square markers overlap: the smallest
    Chebyshev distance max(|dx|, |dy|) between two particles in the sheet's plane."""
    xy = _plane_xy(template)
    d = np.abs(xy[:, None, :] - xy[None, :, :]).max(-1)
    d[np.diag_indices(len(xy))] = np.inf
    return float(d.min())


def _plane_xy(template: Template) -> np.ndarray:
    rest = template.rest
    if np.ptp(rest[:, 2]) > 1e-9:
        raise InputError("a printable template must be flat in z = const (its rest z values differ)")
    return rest[:, :2]


@dataclass(frozen=True)
class SheetLayout:
    """Where the printed sheet lies in the rest plane: origin (x0, y0) of its top-left corner, size (m)."""

    x0: float
    y0: float
    width: float
    height: float

    def texture_coords(self, xy: ArrayLike, ppm: float) -> FloatArray:
        """Pixel coordinates (N, 2) in a sheet image of ``ppm`` pixels per metre of rest points (N, 2)."""
        return (np.asarray(xy, dtype=np.float64) - [self.x0, self.y0]) * ppm - 0.5


def sheet_layout(template: Template, marker_size: float, margin: float | None = None) -> SheetLayout:
    """Bounding box of the particles, grown by half a marker plus a white margin (default marker/4, >= 3 mm)."""
    xy = _plane_xy(template)
    m = max(marker_size / 4.0, 0.003) if margin is None else float(margin)
    pad = marker_size / 2.0 + m
    lo, hi = xy.min(0) - pad, xy.max(0) + pad
    return SheetLayout(float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]))


def _coverage(lo: float, n_cells: int, cell: float, start: int, count: int) -> np.ndarray:
    """(count, n_cells) area of pixel [start+i-0.5, start+i+0.5] inside cell j = [lo+j*cell, lo+(j+1)*cell]."""
    px = start + np.arange(count)[:, None]
    a = lo + np.arange(n_cells)[None, :] * cell
    area: np.ndarray = np.clip(np.minimum(px + 0.5, a + cell) - np.maximum(px - 0.5, a), 0.0, None)
    return area


def render_sheet(
    template: Template,
    spec: MarkerSpec,
    ppm: float,
    layout: SheetLayout | None = None,
) -> tuple[UInt8Array, SheetLayout]:
    """The printed sheet as a grayscale uint8 image at ``ppm`` pixels per metre, and its layout.

    Each marker is drawn with exact box-filter antialiasing at its sub-pixel
    position, so its centre in the image is exactly its particle's texture coordinate.
    """
    check_spec(template, spec)
    layout = layout or sheet_layout(template, spec.marker_size)
    w = round(layout.width * ppm)
    h = round(layout.height * ppm)
    if w * h > 400e6:
        raise InputError(f"sheet image of {w} x {h} pixels is too large; lower the resolution")
    if w < 1 or h < 1:
        raise InputError(f"sheet image of {w} x {h} pixels is empty; raise the resolution")
    img = np.full((h, w), 255.0)
    centres = layout.texture_coords(_plane_xy(template), ppm)
    side = spec.marker_size * ppm
    for k, (cu, cv) in enumerate(centres):
        bits = marker_bits(spec.dictionary, int(spec.marker_ids[k])).astype(np.float64) / 255.0
        nc = bits.shape[0]
        cell = side / nc
        u_lo, v_lo = cu - side / 2.0, cv - side / 2.0
        u0, v0 = int(np.floor(u_lo)), int(np.floor(v_lo))
        u1, v1 = int(np.ceil(u_lo + side)) + 1, int(np.ceil(v_lo + side)) + 1
        u0c, v0c, u1c, v1c = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
        if u1c <= u0c or v1c <= v0c:
            continue
        ox = _coverage(u_lo, nc, cell, u0c, u1c - u0c)
        oy = _coverage(v_lo, nc, cell, v0c, v1c - v0c)
        cover = oy.sum(1)[:, None] * ox.sum(1)[None, :]
        value = oy @ bits @ ox.T  # white-weighted coverage
        patch = img[v0c:v1c, u0c:u1c]
        img[v0c:v1c, u0c:u1c] = patch * (1.0 - cover) + 255.0 * value
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), layout


# ------------------------------------------------------------------ files


def side_path(template_path: str | PathLike[str]) -> Path:
    """The JSON side file of a template NPZ: same stem, ``.json``."""
    return Path(template_path).with_suffix(".json")


def save_marker_template(
    path: str | PathLike[str], template: Template, spec: MarkerSpec, *, overwrite: bool = False
) -> tuple[Path, Path]:
    """Writes ``path`` (template NPZ) and its JSON side file, each atomically, the NPZ last (a template
    that loads always has its side file); returns both paths. Existing files are refused unless ``overwrite``."""
    check_spec(template, spec)
    npz = Path(path)
    if npz.suffix != ".npz":
        npz = npz.with_suffix(".npz")
    side = side_path(npz)
    for p in (npz, side):
        check_output(p, overwrite=overwrite, kind="file")
    with atomic_file(side, overwrite=overwrite) as tmp:
        write_json(tmp, spec.to_dict(template.n))
    template.save(npz, overwrite=overwrite)
    return npz, side


def load_marker_spec(side: str | PathLike[str], template: Template) -> MarkerSpec:
    """Reads a JSON side file and checks it against the template."""
    side = Path(side)
    data = read_json(side, "marker file")
    if not isinstance(data, dict) or data.get("format") != SIDE_FORMAT:
        raise InputError(f"{side} is not a shapeservo marker file (format {SIDE_FORMAT!r} missing)")
    try:
        spec = MarkerSpec(
            str(data["dictionary"]),
            real("marker_size_m", data["marker_size_m"]),
            id_array("marker_ids", data.get("marker_ids", list(range(template.n))), 2**31, unique=False),
        )
        n = None if data.get("n_particles") is None else integer("n_particles", data["n_particles"])
    except (KeyError, TypeError, ValueError) as exc:  # InputError is a ValueError
        raise InputError(f"marker file {side} has a missing or malformed key: {exc}") from exc
    if n is not None and n != template.n:
        raise InputError(f"marker file {side} is for {n} particles, the template has {template.n}")
    check_spec(template, spec)
    return spec


def load_marker_template(path: str | PathLike[str]) -> tuple[Template, MarkerSpec]:
    """Reads a template NPZ and its JSON side file."""
    template = Template.load(path)
    side = side_path(path)
    if not side.exists():
        raise InputError(f"{path} has no marker file {side} (write it with `shapeservo make-template`)")
    return template, load_marker_spec(side, template)


def make_template(
    out: str | PathLike[str],
    rows: int,
    cols: int,
    width: float,
    height: float,
    *,
    dictionary: str | None = None,
    marker_size: float | None = None,
    dpi: float = 300.0,
    bending: float = 1.0,
    overwrite: bool = False,
    progress: bool = False,
) -> dict[str, Path]:
    """Writes NAME.npz, NAME.json, NAME.png (at ``dpi``) and NAME.pdf (true scale) for a grid template.
    ``progress``: says on stderr what it is doing while it renders and writes a sheet of more than
    :data:`BIG_SHEET_PX` pixels (100 Mpx take a minute).

    At most :data:`MAX_MARKERS` particles (rows x cols; checked before anything is allocated) and
    ``dpi`` in (0, :data:`MAX_DPI`]. Every file is written atomically, the NPZ last; existing files are
    refused (before any work) unless ``overwrite``.
    """
    r, c = integer("rows", rows, 2), integer("cols", cols, 2)
    if r * c > MAX_MARKERS:
        raise InputError(f"rows x cols = {r} x {c} = {r * c} markers: at most {MAX_MARKERS} (the largest dictionary)")
    ppm = real("dpi", dpi, 0.0, MAX_DPI, lo_open=True) / INCH
    if isinstance(out, bool) or not isinstance(out, str | os.PathLike):
        raise InputError(f"out must be a path (str or os.PathLike), got {type(out).__name__} {out!r}")
    text = os.fspath(out)  # as given: a Path would drop the trailing "/." that names a folder
    last = text.replace(os.sep, "/").rsplit("/", 1)[-1]
    if last in ("", ".", ".."):
        raise InputError(
            f"out = {text!r} names a folder, not a file: give NAME or a path ending in NAME "
            "(NAME.npz, NAME.json, NAME.png and NAME.pdf are written)"
        )
    base = Path(text)
    if base.suffix in (".npz", ".json", ".png", ".pdf"):
        base = base.with_suffix("")
    # NAME plus each suffix: with_suffix would replace a dot of the name (v1.2.3 -> v1.2.npz)
    suffixes = {"template": "npz", "markers": "json", "png": "png", "pdf": "pdf"}
    paths = {key: base.with_name(f"{base.name}.{ext}") for key, ext in suffixes.items()}
    for p in paths.values():
        check_output(p, overwrite=overwrite, kind="file")
    template = Template.grid(r, c, width, height, bending=bending)
    dictionary = smallest_dictionary(template.n) if dictionary is None else dictionary
    size = default_marker_size(template) if marker_size is None else real("marker_size", marker_size, 0.0, lo_open=True)
    gap = _marker_gap(template)
    if size >= gap:
        raise InputError(
            f"marker_size = {size} m: markers that large overlap (particles {gap:.4g} m apart along x or y; "
            f"the default is {default_marker_size(template):.4g} m)"
        )
    spec = MarkerSpec(dictionary, size, np.arange(template.n, dtype=np.int64))
    check_spec(template, spec)
    cells = marker_bits(dictionary, 0).shape[0]  # the bits and their black border
    if size * ppm < cells:
        raise InputError(
            f"marker_size = {size:.3g} m is {size * ppm:.2g} px at {dpi:g} dpi, fewer than the marker's {cells} "
            "cells: its bits cannot be drawn; give a larger sheet or marker, or more dpi"
        )
    big = width * height * ppm**2 > BIG_SHEET_PX  # seconds of work: say what it is doing
    say = (lambda what: print(f"make-template: {what} ...", file=sys.stderr, flush=True)) if progress and big else None
    if say is not None:
        say(f"rendering {r * c} markers at {dpi:g} dpi")
    img, layout = render_sheet(template, spec, ppm)
    if size * ppm / cells < CHECKED_BELOW_PX_PER_CELL:  # a sheet whose own image hides markers is refused
        _check_detectable(img, spec, dpi, size * ppm / cells)
    if say is not None:
        say(f"writing the {img.shape[1]} x {img.shape[0]} px sheet as PNG and PDF")
    # All four or none: each goes to a temporary beside it and they are renamed into place together
    # when every one is written (the NPZ last: a template that loads always has its side file), so a
    # failed write (a full disk) leaves no sheet without its template.
    writers: dict[str, Callable[[Path], None]] = {  # entered in this order, published in reverse: the NPZ last
        "template": template.write_npz,
        "markers": lambda p: write_json(p, spec.to_dict(template.n)),
        "png": lambda p: _write_png(p, img, ppm * INCH),
        "pdf": lambda p: _write_pdf(p, img, layout),
    }
    with ExitStack() as stack:
        for key, write in writers.items():
            tmp = stack.enter_context(atomic_file(paths[key], overwrite=overwrite))
            with write_errors_name(paths[key]):
                write(tmp)
    return paths


def _check_detectable(img: np.ndarray, spec: MarkerSpec, dpi: float, px_per_cell: float) -> None:
    """Refuses a sheet on which ArUco does not find every marker in its own rendered image: a camera can
    only do worse (a 2 x 2 sheet of 0.65 mm markers at 300 dpi: 1 of 4 found, 1.3 px per cell)."""
    from shapeservo.perception import ArucoMatcher

    found = ArucoMatcher(spec).match(img).n_seen
    if found < len(spec.marker_ids):
        raise InputError(
            f"only {found} of the {len(spec.marker_ids)} markers are found in the sheet's own image at {dpi:g} dpi "
            f"({px_per_cell:.2g} px per marker cell): give larger markers (--marker-size, or a larger sheet) or "
            "more --dpi"
        )


def _write_png(path: Path, img: np.ndarray, dpi: float) -> None:
    from PIL import Image  # a dependency of matplotlib; unlike cv2.imwrite it records the DPI for true-scale printing

    Image.fromarray(img).save(path, dpi=(dpi, dpi))


def _write_pdf(path: Path, img: np.ndarray, layout: SheetLayout) -> None:
    from shapeservo.plots import load_matplotlib

    load_matplotlib()
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(layout.width / INCH, layout.height / INCH))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest", extent=(0, 1, 0, 1), aspect="auto")
    ax.set_axis_off()
    fig.savefig(path, format="pdf", dpi=max(72, img.shape[1] / (layout.width / INCH)))
