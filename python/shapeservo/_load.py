"""Loaders of the package's input files: whatever their library raises comes out as an InputError naming
the file and the problem, and nothing is allocated before the sizes a file declares have been checked.

* :func:`read_npz` reads every array of an NPZ eagerly (a bit flip surfaces here, as a CRC error, and not
  later), after checking each ``.npy`` header: no object (pickle) arrays, at most
  :data:`MAX_NPZ_ELEMENTS` elements, and no more bytes than the member really holds (a header declaring
  10^12 x 3 is refused before numpy allocates 24 TB).
* :func:`read_json` refuses files over :data:`MAX_JSON_BYTES`, invalid UTF-8, and nesting deeper than
  Python's recursion limit.

Both refuse a path that is not a regular file before opening it (a FIFO would block forever).
"""

from __future__ import annotations

import json
import zipfile
import zlib
from os import PathLike
from pathlib import Path
from typing import IO, Any

import numpy as np

from shapeservo._io import as_path
from shapeservo.errors import InputError

__all__ = ["MAX_JSON_BYTES", "MAX_NPZ_ELEMENTS", "read_json", "read_npz", "regular_file"]

#: The most elements one array of an input NPZ may declare (400 MB of float64).
MAX_NPZ_ELEMENTS = 50_000_000
#: The most arrays one input NPZ may hold.
MAX_NPZ_MEMBERS = 64
#: The largest JSON input file read, bytes.
MAX_JSON_BYTES = 64 * 2**20

# what zipfile, zlib and numpy's .npy reader raise on a damaged file
_NPZ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError)


def regular_file(path: str | PathLike[str], what: str) -> Path:
    """``path`` when it is a regular file (or a link to one); InputError otherwise, before anything opens it."""
    p = as_path(path, what)
    if not p.exists():
        raise InputError(f"cannot read {what} {p}: it does not exist")
    if not p.is_file():
        raise InputError(f"cannot read {what} {p}: it is not a regular file")
    return p


def read_npz(path: str | PathLike[str], what: str) -> dict[str, np.ndarray]:
    """Every array of the NPZ at ``path`` (a ``what``: "template file", ...), read eagerly and checked."""
    p = regular_file(path, what)
    try:
        with zipfile.ZipFile(p) as zf:
            members = [i for i in zf.infolist() if not i.is_dir()]
            if len(members) > MAX_NPZ_MEMBERS:
                raise InputError(f"{what} {p} holds {len(members)} arrays (at most {MAX_NPZ_MEMBERS})")
            out: dict[str, np.ndarray] = {}
            for info in members:
                with zf.open(info) as f:
                    _check_header(f, info.file_size, f"{what} {p}, array {info.filename}")
                with zf.open(info) as f:
                    out[info.filename.removesuffix(".npy")] = np.lib.format.read_array(f, allow_pickle=False)
            return out
    except InputError:
        raise
    except _NPZ_ERRORS as exc:
        raise InputError(f"cannot read {what} {p}: {type(exc).__name__}: {exc}") from exc


def _check_header(f: IO[bytes], member_bytes: int, where: str) -> None:
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
    else:
        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
    if dtype.hasobject:
        raise InputError(f"{where} holds Python objects (a pickle), which are never loaded")
    count = int(np.prod(shape, dtype=object))
    if count > MAX_NPZ_ELEMENTS:
        raise InputError(f"{where} declares shape {shape}: more than {MAX_NPZ_ELEMENTS} elements")
    if count * dtype.itemsize > member_bytes:
        raise InputError(f"{where} declares shape {shape} of {dtype} but holds only {member_bytes} bytes (truncated)")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object's members; a key given twice is refused (``json`` keeps the last: one value lost unsaid)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"the key {key!r} appears twice in one object")
        out[key] = value
    return out


def read_json(path: str | PathLike[str], what: str) -> Any:
    """The parsed JSON at ``path`` (a ``what``), refusing huge, non-UTF-8, malformed or absurdly nested files
    and objects that give a key twice."""
    p = regular_file(path, what)
    try:
        if p.stat().st_size > MAX_JSON_BYTES:
            raise InputError(f"{what} {p} is larger than {MAX_JSON_BYTES} bytes")
        return json.loads(p.read_bytes().decode("utf-8"), object_pairs_hook=_unique_keys)
    except InputError:
        raise
    except RecursionError as exc:
        raise InputError(f"cannot read {what} {p}: nested too deeply") from exc
    except (OSError, ValueError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise InputError(f"cannot read {what} {p}: {exc}") from exc


def scalar(data: dict[str, np.ndarray], key: str, where: str) -> Any:
    """The one value of ``data[key]`` (a 0-d or 1-element array) as a Python scalar."""
    if key not in data:
        raise InputError(f"{where} lacks the key {key!r}")
    arr = data[key]
    if arr.size != 1:
        raise InputError(f"{where}: {key} must be one value, got shape {arr.shape}")
    return arr.reshape(()).item()
