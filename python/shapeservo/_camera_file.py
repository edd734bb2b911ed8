"""Reading OpenCV FileStorage camera files (YAML and XML) without OpenCV's parser.

``cv2.FileStorage`` corrupts its heap on some malformed YAML (found by tests/test_fuzz.py: after a few
thousand damaged files the process dies with "free(): invalid next size", a SIGABRT no ``try`` can
catch), so untrusted camera files are parsed here: YAML with PyYAML's safe loader plus a constructor
for OpenCV's ``!!opencv-matrix`` tag, XML with the standard library's expat-based ElementTree.
Writing still goes through ``cv2.FileStorage`` (see :func:`shapeservo.calibration.save_camera`).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from shapeservo._load import MAX_JSON_BYTES
from shapeservo.errors import InputError

__all__ = ["read_file_storage"]

KEYS = ("camera_matrix", "distortion_coefficients", "image_width", "image_height")


class _OpenCvLoader(yaml.SafeLoader):
    """PyYAML's safe loader that also builds OpenCV's ``!!opencv-matrix`` mappings as arrays."""


def _matrix(rows: Any, cols: Any, data: Any, where: str) -> np.ndarray:
    if not all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 10_000 for v in (rows, cols)):
        raise InputError(f"{where}: matrix rows and cols must be small integers, got {rows!r} x {cols!r}")
    try:
        values = np.asarray(data, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: matrix data must be numbers: {exc}") from exc
    if values.size != rows * cols:
        raise InputError(f"{where}: a {rows} x {cols} matrix needs {rows * cols} values, got {values.size}")
    return values.reshape(rows, cols)


def _construct_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> np.ndarray:
    if not isinstance(node, yaml.MappingNode):
        raise InputError(f"an !!opencv-matrix must be a mapping (line {node.start_mark.line + 1})")
    m = loader.construct_mapping(node, deep=True)
    return _matrix(m.get("rows"), m.get("cols"), m.get("data"), f"matrix at line {node.start_mark.line + 1}")


_OpenCvLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", _construct_matrix)


def read_file_storage(path: Path) -> dict[str, Any]:
    """The camera keys of an OpenCV YAML (.yaml/.yml) or XML (.xml) file (None where absent)."""
    data = path.read_bytes()
    if len(data) > MAX_JSON_BYTES:
        raise InputError(f"camera file {path} is larger than {MAX_JSON_BYTES} bytes")
    try:
        text = data.decode("utf-8-sig")  # a byte-order mark is allowed
    except UnicodeDecodeError as exc:
        raise InputError(f"cannot read camera file {path}: not UTF-8 text ({exc})") from exc
    values = _read_xml(text, path) if path.suffix.lower() == ".xml" else _read_yaml(text, path)
    return {k: values.get(k) for k in KEYS}


def _read_yaml(text: str, path: Path) -> dict[str, Any]:
    if text.startswith("%YAML:"):  # OpenCV's pre-4 header, not a YAML directive
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        doc = yaml.load(text, Loader=_OpenCvLoader)
    except yaml.MarkedYAMLError as exc:  # its text spans several lines (the context, a caret under the column)
        mark = exc.problem_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise InputError(f"cannot parse camera file {path}: {exc.problem or exc.context}{where}") from exc
    except (yaml.YAMLError, RecursionError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"cannot parse camera file {path}: {first}") from exc
    except InputError as exc:  # from _construct_matrix
        raise InputError(f"camera file {path}: {exc}") from exc
    if not isinstance(doc, dict):
        raise InputError(f"camera file {path} must hold a YAML mapping")
    return doc


def _read_xml(text: str, path: Path) -> dict[str, Any]:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise InputError(f"cannot parse camera file {path}: {exc}") from exc
    out: dict[str, Any] = {}
    for key in KEYS:
        node = root.find(key)
        if node is None:
            continue
        if node.get("type_id") == "opencv-matrix":
            rows, cols, data = (node.findtext(k, "") for k in ("rows", "cols", "data"))
            out[key] = _matrix(_xml_int(rows), _xml_int(cols), data.split(), f"camera file {path}, {key}")
        else:
            out[key] = _xml_number((node.text or "").strip())
    return out


def _xml_int(text: str) -> int | str:
    return int(text) if text.strip().isdigit() else text


def _xml_number(text: str) -> float | str:
    try:
        return float(text)
    except ValueError:
        return text
