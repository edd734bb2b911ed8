"""Shape control (Algorithm 2): Feasible Shape Interpolation and the gripper poses."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from shapeservo import _core
from shapeservo._uncopyable import Uncopyable
from shapeservo._validate import MAX_COUNT, FloatArray, IntArray, id_array, integer, number, points, transforms
from shapeservo.errors import InputError
from shapeservo.template import Template


@dataclass(frozen=True)
class Patch:
    """A gripped patch: particle ids and their coordinates in the gripper frame (metres)."""

    ids: IntArray
    points_ee: FloatArray

    @classmethod
    def from_shape(cls, ids: ArrayLike, shape: ArrayLike, camera_from_ee: ArrayLike) -> Patch:
        """Records a grasp: the particles' coordinates in the end-effector frame."""
        poses = transforms("camera_from_ee", camera_from_ee)
        if len(poses) != 1:
            raise InputError(f"camera_from_ee must be one (4, 4) pose, got {len(poses)}")
        pose = poses[0]
        _core.pose_error(pose)  # raises ShapeServoError unless pose is a proper rigid transform
        all_points = points("shape", shape)
        idx = id_array("ids", ids, len(all_points))
        pts = all_points[idx]
        ee_from_camera = np.linalg.inv(pose)
        return cls(idx, pts @ ee_from_camera[:3, :3].T + ee_from_camera[:3, 3])


@dataclass(frozen=True)
class ControlStep:
    """One step of Algorithm 2.

    Attributes:
        predicted: the feasible interpolated shape x^pred (n, 3).
        camera_from_target: per gripper, the Procrustes target pose (m, 4, 4).
        camera_from_next: per gripper, the next pose after saturation (m, 4, 4).
        error: per gripper, the pose error (t [m], θu [rad]) of the target (m, 6).
        snapped: x^pred was set to the desired shape (RMS error below eps_c).
    """

    predicted: FloatArray
    camera_from_target: FloatArray
    camera_from_next: FloatArray
    error: FloatArray
    snapped: bool


class ShapeController(Uncopyable):
    """Algorithm 2 lines 1-13: FSI, Procrustes target poses, (t, θu) error, saturation.

    Args:
        template: the object's template (its ``bending`` is used by FSI).
        patches: one per gripper: a :class:`Patch` or a pair (ids, points_ee).
        lam: λ in (0, 1), the FSI step toward the desired shape.
        solver_iters: passes of deformation constraints in FSI.
        eps_c: RMS distance (m) below which x^pred snaps to the goal.
        max_step_m: linear saturation of each gripper's translation per step (m).
        max_step_rad: linear saturation of each gripper's rotation per step (rad).
    """

    def __init__(
        self,
        template: Template,
        patches: Sequence[Patch | tuple[ArrayLike, ArrayLike]],
        *,
        lam: float = 0.2,
        solver_iters: int = 1,
        eps_c: float = 0.02,
        max_step_m: float = 0.01,
        max_step_rad: float = 0.05,
    ) -> None:
        self.template = template
        self.patches = checked_patches(template, patches)
        self._core = _core.ControllerCore(
            template._core,
            [p.ids for p in self.patches],
            [p.points_ee for p in self.patches],
            lam=number("lam", lam),
            solver_iters=integer("solver_iters", solver_iters, 0, MAX_COUNT),
            eps_c=number("eps_c", eps_c),
            max_step_m=number("max_step_m", max_step_m),
            max_step_rad=number("max_step_rad", max_step_rad),
        )

    def step(self, tracked: ArrayLike, desired: ArrayLike, camera_from_ee: ArrayLike) -> ControlStep:
        """One control step from the tracked and desired shapes and the grippers' poses (m, 4, 4)."""
        n = self.template.n
        poses = transforms("camera_from_ee", camera_from_ee)
        if len(poses) != len(self.patches):
            raise InputError(f"camera_from_ee has {len(poses)} poses for {len(self.patches)} patches")
        raw = self._core.step(points("tracked", tracked, n), points("desired", desired, n), poses)
        out = ControlStep(*raw)
        if not all(np.all(np.isfinite(a)) for a in (out.predicted, out.camera_from_next, out.error)):
            # finite inputs whose magnitudes overflow float64 in the interpolation or the fit
            raise InputError("tracked, desired or camera_from_ee are too large: the control step overflows float64")
        return out


def checked_patches(template: Template, patches: Sequence[Patch | tuple[ArrayLike, ArrayLike]]) -> list[Patch]:
    """The patches of a controller of ``template``, checked (at least one; each valid)."""
    if not isinstance(template, Template):
        raise InputError(f"template must be a shapeservo.Template, got {type(template).__name__}")
    if isinstance(patches, str | bytes) or not isinstance(patches, Iterable):
        raise InputError(f"patches must be a list of Patch or (ids, points_ee) pairs, got {type(patches).__name__}")
    try:
        items = list(patches)
    except TypeError:  # a 0-d array is Iterable by its type but has no items
        raise InputError(f"patches must be a list of Patch or (ids, points_ee) pairs, got {patches!r}") from None
    checked = [_as_patch(k, p, template.n) for k, p in enumerate(items)]
    if not checked:
        raise InputError("shape control needs at least one patch")
    owner: dict[int, int] = {}
    for k, patch in enumerate(checked):  # two grippers cannot hold one particle at two places
        for i in patch.ids.tolist():
            if owner.setdefault(i, k) != k:
                raise InputError(f"particle {i} is in patch {owner[i]} and in patch {k}: each particle has one gripper")
    return checked


def _as_patch(index: int, patch: Patch | tuple[ArrayLike, ArrayLike], n: int) -> Patch:
    ids: ArrayLike
    pts: ArrayLike
    if isinstance(patch, Patch):
        ids, pts = patch.ids, patch.points_ee
    else:
        try:
            ids, pts = patch
        except (TypeError, ValueError) as exc:
            raise InputError(f"patch {index} must be a Patch or a pair (ids, points_ee)") from exc
    idx = id_array(f"patch {index} ids", ids, n)
    pts_arr = points(f"patch {index} points_ee", pts)
    if len(idx) != len(pts_arr):
        raise InputError(f"patch {index} has {len(idx)} ids but {len(pts_arr)} points")
    if len(idx) < 3:
        raise InputError(f"patch {index} is degenerate: fewer than 3 particles ({len(idx)})")
    return Patch(idx, pts_arr)
