"""Input checks shared by the public classes: every failure is a ShapeServoError naming the argument."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from shapeservo.errors import InputError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
UInt8Array = NDArray[np.uint8]  # gray images, 0-255

#: The largest count (iterations, passes) the Python API passes on to the core: what an int64 holds,
#: so that no OverflowError escapes the binding (the Rust core caps budgets lower where it needs to).
MAX_COUNT = 2**63 - 1

_T = TypeVar("_T")


def float_array(name: str, value: Any, shape: tuple[int | None, ...]) -> FloatArray:
    """`value` as a C-contiguous float64 array of `shape` (None: any size), finite."""
    arr = _asarray(name, value)
    if arr.dtype.kind not in "fiu":  # float, signed, unsigned; not bool, complex, object, str
        raise InputError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=True)
    ):
        wanted = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"{name} must have shape {wanted}, got {arr.shape}")
    out = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.isfinite(out).all():
        bad = int(np.flatnonzero(~np.isfinite(out.ravel()))[0])
        raise InputError(f"{name} contains a non-finite value (NaN or inf) at flat index {bad}")
    return out


def _asarray(name: str, value: Any) -> np.ndarray:
    """np.asarray, with numpy's errors on ragged or unconvertible input raised as ShapeServoError."""
    try:
        return np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a real numeric array: {exc}") from exc


def points(name: str, value: Any, n: int | None = None) -> FloatArray:
    """An (N, 3) float64 array of finite points (N == n when given)."""
    return float_array(name, value, (n, 3))


def id_array(name: str, value: Any, n_particles: int, *, unique: bool = True) -> IntArray:
    """A 1-D int64 array of particle ids in [0, n_particles), checked to be unique unless
    ``unique=False`` (for arguments whose uniqueness the Rust core checks itself)."""
    arr = _asarray(name, value)
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.ndim != 1:
        raise InputError(f"{name} must be a 1-D array of particle ids, got shape {arr.shape}")
    if arr.dtype.kind not in "iu":
        raise InputError(f"{name} must be integer particle ids, got dtype {arr.dtype}")
    if arr.dtype.kind == "u" and arr.max() >= n_particles:
        # before the cast to int64, which would wrap ids >= 2**63 to negative numbers
        raise InputError(
            f"{name}: particle id {int(arr[arr >= n_particles][0])} is out of range for a template of "
            f"{n_particles} particles"
        )
    ids = arr.astype(np.int64, copy=False)
    if ids.min() < 0 or ids.max() >= n_particles:
        bad = ids[(ids < 0) | (ids >= n_particles)]
        raise InputError(f"{name}: particle id {int(bad[0])} is out of range for a template of {n_particles} particles")
    if not unique or len(ids) < 2:
        return ids
    uniq, counts = np.unique(ids, return_counts=True)
    if np.any(counts > 1):
        raise InputError(f"{name}: particle id {int(uniq[counts > 1][0])} appears more than once")
    return ids


def transforms(name: str, value: Any) -> FloatArray:
    """An (M, 4, 4) stack of homogeneous transforms (a single (4, 4) is promoted)."""
    arr = _asarray(name, value)
    if arr.ndim == 2:
        arr = arr[None]
    return float_array(name, arr, (None, 4, 4))


def integer(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as a Python int in [lo, hi]: a real integer (int or numpy integer), never a bool or a float
    (no silent truncation of 2.9 to 2), never a string."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise InputError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    out = int(value)
    _check_range(name, out, lo, hi)
    return out


def real(name: str, value: Any, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False) -> float:
    """``value`` as a finite Python float in [lo, hi] (``(lo, hi]`` with ``lo_open``); ints are welcome,
    bools, strings and non-finite numbers are not."""
    out = number(name, value)
    low = lo is not None and (out <= lo if lo_open else out < lo)
    if not math.isfinite(out) or low or (hi is not None and out > hi):  # one wording for every bound
        bounds = ["finite", *_bounds(lo, hi, lo_open=lo_open)]
        raise InputError(f"{name} = {out} is out of range: {' and '.join(bounds)}")
    return out


def number(name: str, value: Any) -> float:
    """``value`` as a Python float, checked for its type only (an int, float or numpy scalar; not a bool or
    a string): for values whose range the Rust core checks itself. NaN and inf pass."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    try:
        return float(value)
    except OverflowError as exc:  # an int beyond float64
        raise InputError(f"{name} = {value} is too large for a float64") from exc


def instance(name: str, value: Any, cls: type[_T]) -> _T:
    """``value`` when it is a ``cls``; an :class:`InputError` naming ``name`` otherwise (a wrong object,
    or two arguments given in each other's places, failed as an AttributeError deep inside)."""
    if not isinstance(value, cls):
        text = repr(value)
        shown = text if len(text) <= 60 else text[:57] + "..."
        raise InputError(f"{name} must be a {cls.__name__}, got {type(value).__name__} {shown}")
    return value


def choice(name: str, value: Any, options: Sequence[str]) -> str:
    """``value`` when it is one of ``options`` (exactly: no case folding, no prefix matching)."""
    if not isinstance(value, str) or value not in options:
        raise InputError(f"{name} must be one of {', '.join(map(repr, options))}; got {value!r}")
    return value


def noise_within_image(label: str, sigma_px: float, image_size: tuple[int, int] | None) -> None:
    """Refuses pixel noise σ above the image's diagonal (the matches would be noise alone; 1e308 draws
    infinite pixels), naming ``label`` (e.g. ``"noise.sigma_px = 5"``). No bound without an image size."""
    diagonal = math.hypot(*image_size) if image_size is not None else math.inf
    if sigma_px > diagonal:
        raise InputError(f"{label} exceeds the image's diagonal ({diagonal:.0f} px): the matches would be noise alone")


def _check_range(name: str, value: float, lo: float | None, hi: float | None) -> None:
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise InputError(f"{name} = {value} is out of range: {' and '.join(_bounds(lo, hi))}")


def _bounds(lo: float | None, hi: float | None, *, lo_open: bool = False) -> list[str]:
    return [f"{op} {b}" for op, b in ((">" if lo_open else ">=", lo), ("<=", hi)) if b is not None]
