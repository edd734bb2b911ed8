"""shapeservo: monocular visual shape tracking and servoing of isometrically deforming objects.

The heavy work (constraint projection, Algorithm 1, Algorithm 2 maths,
Procrustes) runs in the Rust extension ``shapeservo._core``; this package
holds the camera, the matching, the robots and the loops around it.

The names below are imported on first use (PEP 562), so that a command that
needs little (``shapeservo sweep`` resuming a finished study, ``--help``)
does not pay for OpenCV, the core and NumPy; ``from shapeservo import Camera``
works as before.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from shapeservo.errors import (
    IkError,
    InputError,
    InternalError,
    OutOfMemoryError,
    OutputError,
    RunError,
    ShapeServoError,
    TrackerBusyError,
    TrackingDivergedError,
    TrackingLostError,
    WorldError,
)

if TYPE_CHECKING:
    from shapeservo._core import __version__
    from shapeservo.camera import Camera
    from shapeservo.control import ControlStep, Patch, ShapeController
    from shapeservo.quality import FitQuality, LossThresholds
    from shapeservo.template import Template
    from shapeservo.tracker import Refinement, RefineParams, ShapeTracker, TrackResult

#: name -> the module that defines it, imported by :func:`__getattr__` on first use
_LAZY = {
    "__version__": "shapeservo._core",
    "Camera": "shapeservo.camera",
    "ControlStep": "shapeservo.control",
    "Patch": "shapeservo.control",
    "ShapeController": "shapeservo.control",
    "FitQuality": "shapeservo.quality",
    "LossThresholds": "shapeservo.quality",
    "Template": "shapeservo.template",
    "Refinement": "shapeservo.tracker",
    "RefineParams": "shapeservo.tracker",
    "ShapeTracker": "shapeservo.tracker",
    "TrackResult": "shapeservo.tracker",
}

__all__ = [
    "Camera",
    "ControlStep",
    "FitQuality",
    "IkError",
    "InputError",
    "InternalError",
    "LossThresholds",
    "OutOfMemoryError",
    "OutputError",
    "Patch",
    "RefineParams",
    "Refinement",
    "RunError",
    "ShapeController",
    "ShapeServoError",
    "ShapeTracker",
    "Template",
    "TrackResult",
    "TrackerBusyError",
    "TrackingDivergedError",
    "TrackingLostError",
    "WorldError",
    "__version__",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:  # a submodule (``from shapeservo import synthetic``) is then imported by Python itself
        raise AttributeError(f"module 'shapeservo' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
