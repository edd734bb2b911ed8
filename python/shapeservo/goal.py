"""A desired shape given in 3D (``[desired] shape = "goal.npz"``): a CAD model or a demonstration.

The file holds one array ``shape`` (n, 3): the goal's particle positions in the world frame, metres,
particle k of the template at row k. It is refused (naming ``desired.shape``) unless it has the
template's particle count, is finite, and its mesh edges are as long as the template's rest edges
(median ratio within [0.8, 1.25]: a file in millimetres is 1000 times too long). The patch poses of
the goal are the rigid fits of the patches' rest coordinates onto the goal's patch particles.
"""

from __future__ import annotations

import zipfile
from collections.abc import Sequence
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from shapeservo import _core
from shapeservo._io import as_path
from shapeservo._validate import FloatArray, instance
from shapeservo.errors import InputError
from shapeservo.template import Template

if TYPE_CHECKING:
    from shapeservo.scenario import ConfigSpec, TemplateSpec

__all__ = ["goal_config", "load_goal", "template_of"]

_KEY = "desired.shape"


def template_of(spec: TemplateSpec, bending: float) -> Template:
    """The template a :class:`~shapeservo.scenario.TemplateSpec` describes, with β = ``bending``."""
    if spec.kind == "grid":
        return Template.grid(spec.rows, spec.cols, spec.width, spec.height, bending=bending)
    tri = None if spec.triangles is None else np.array(spec.triangles)
    return Template(np.array(spec.points), tri, bending=bending)


def load_goal(path: str | PathLike[str], template: Template) -> FloatArray:
    """The checked goal shape (n, 3), world frame (see the module docstring)."""
    path, template = as_path(path, _KEY), instance("template", template, Template)
    if not path.is_file():
        raise InputError(f"{_KEY} = {str(path)!r}: no such file")
    try:
        with np.load(path, allow_pickle=False) as data:
            if "shape" not in data.files:
                raise InputError(
                    f"{_KEY} = {str(path)!r} has no array 'shape' (found: {', '.join(data.files) or 'none'})"
                )
            shape = np.asarray(data["shape"])
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"{_KEY} = {str(path)!r} is not a readable .npz file: {exc}") from None
    if shape.shape != (template.n, 3):
        raise InputError(
            f"{_KEY} = {str(path)!r}: 'shape' is {shape.shape}, expected ({template.n}, 3) for the template's "
            f"{template.n} particles"
        )
    if not np.issubdtype(shape.dtype, np.floating) or not np.isfinite(shape).all():
        raise InputError(f"{_KEY} = {str(path)!r}: 'shape' must hold finite floating-point metres")
    shape = shape.astype(np.float64)
    e = template.edges_a
    ratio = float(
        np.median(
            np.linalg.norm(shape[e[:, 0]] - shape[e[:, 1]], axis=1)
            / np.linalg.norm(template.rest[e[:, 0]] - template.rest[e[:, 1]], axis=1)
        )
    )
    if not 0.8 <= ratio <= 1.25:
        raise InputError(
            f"{_KEY} = {str(path)!r}: its edges are {ratio:.3g} times the template's rest edges; the goal must be "
            "an isometric shape of the template in metres"
        )
    return shape


def goal_config(path: Path, spec: TemplateSpec, patches: Sequence[tuple[str, Sequence[int]]]) -> ConfigSpec:
    """The desired configuration of a goal file: patch poses fitted to it, the shape kept."""
    from shapeservo.scenario import ConfigSpec

    template = template_of(spec, 1.0)
    shape = load_goal(path, template)
    rest = template.rest
    poses = {}
    for name, ids in patches:
        idx = np.asarray(ids, dtype=np.int64)
        local = np.ascontiguousarray(rest[idx] - rest[idx].mean(axis=0))
        poses[name] = _core.rigid_fit(local, np.ascontiguousarray(shape[idx]))
    return ConfigSpec(poses, 0.0, shape)
