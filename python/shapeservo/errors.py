"""Exceptions raised by shapeservo.

The Rust core's errors are mapped onto these classes by the binding
(``pyo3::import_exception!``), so Python and Rust raise the same types.
"""

from __future__ import annotations


class ShapeServoError(ValueError):
    """Bad input: wrong shapes, non-finite numbers, out-of-range ids, degenerate geometry."""


class IkError(RuntimeError):
    """Inverse kinematics failed: unreachable target, singular configuration or joint limits."""


class TrackingDivergedError(RuntimeError):
    """The shape tracker did not converge to a finite shape."""
