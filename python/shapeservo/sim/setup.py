"""Set-up of a simulated run: templates, camera, arms, the true initial and desired shapes, the grasps."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from shapeservo import _core
from shapeservo._validate import FloatArray, IntArray
from shapeservo.camera import Camera
from shapeservo.control import Patch
from shapeservo.errors import InputError, ShapeServoError, UnreachableError
from shapeservo.goal import template_of
from shapeservo.robots import Arm
from shapeservo.scenario import ConfigSpec, Scenario
from shapeservo.sim.world import World, equilibrium, make_world
from shapeservo.synthetic import cylinder_bend
from shapeservo.template import Template

__all__ = ["IK_TOL_M", "IK_TOL_RAD", "ServoSetup", "build_setup", "patch_targets"]

IK_TOL_M = 1e-6
IK_TOL_RAD = 1e-5


@dataclass
class ServoSetup:
    """Everything a run needs, built and checked from a :class:`Scenario` before the loop starts."""

    scenario: Scenario
    true_template: Template
    model_template: Template
    camera: Camera
    arms: list[Arm]
    arm_patch_ids: list[IntArray]
    fixed_patch_ids: list[IntArray]
    fixed_points: FloatArray
    q_initial: list[FloatArray]
    q_desired: list[FloatArray]
    initial_shape: FloatArray
    desired_shape: FloatArray
    patches: list[Patch]
    desired_goal: FloatArray | None = None  # [desired] shape given in 3D, camera frame

    @property
    def fixed_ids(self) -> IntArray:
        return np.concatenate([np.zeros(0, dtype=np.int64), *self.fixed_patch_ids]).astype(np.int64)

    @property
    def patch_groups(self) -> list[IntArray]:
        """The particle ids of every held patch: arm patches in arm order, then the fixed patches."""
        return [*self.arm_patch_ids, *self.fixed_patch_ids]

    @property
    def pinned_ids(self) -> IntArray:
        return np.concatenate([*self.arm_patch_ids, self.fixed_ids]).astype(np.int64)

    def make_world(self) -> World:
        """The scenario's world engine holding the true object at the initial shape."""
        s = self.scenario
        return make_world(
            s.world.engine,
            template=self.true_template,
            camera=self.camera,
            camera_from_world=s.camera_from_world,
            start_shape=self.initial_shape,
            pinned_ids=self.pinned_ids,
            patch_groups=self.patch_groups,
            config=s.world,
        )

    def camera_from_ee(self, qs: list[FloatArray]) -> FloatArray:
        """Every gripper's pose (m, 4, 4) from the forward kinematics of ``qs``."""
        return np.stack([arm.fk(q) for arm, q in zip(self.arms, qs, strict=True)])

    def known_points(self, qs: list[FloatArray]) -> FloatArray:
        """Pinned particle positions (camera frame) from FK of ``qs`` and the grasp coordinates, fixed patches last."""
        out = []
        for arm, patch, q in zip(self.arms, self.patches, qs, strict=True):
            t = arm.fk(q)
            out.append(patch.points_ee @ t[:3, :3].T + t[:3, 3])
        out.append(self.fixed_points)
        return np.concatenate(out)


def patch_targets(s: Scenario, cfg: ConfigSpec, rest: FloatArray) -> tuple[list[IntArray], FloatArray]:
    """Every patch's particle ids and their positions (camera frame) in configuration ``cfg``."""
    ids_list, pts_list = [], []
    for name, patch in [(a.name, a.patch) for a in s.arms] + [(f.name, f.patch) for f in s.fixed_patches]:
        idx = np.array(patch, dtype=np.int64)
        local = rest[idx] - rest[idx].mean(axis=0)
        t = s.camera_from_world @ cfg.patches[name]
        ids_list.append(idx)
        pts_list.append(local @ t[:3, :3].T + t[:3, 3])
    return ids_list, np.concatenate(pts_list)


def _config_shape(s: Scenario, cfg: ConfigSpec, which: str, template: Template, camera: Camera) -> FloatArray:
    """The true equilibrium shape of a configuration: patches placed, free part bent, relaxed by the world."""
    groups, pts = patch_targets(s, cfg, template.rest)
    ids = np.concatenate(groups)
    if cfg.shape is None:
        bent = cylinder_bend(template.rest, cfg.curvature, depth=0.0)
        f = _core.rigid_fit(np.ascontiguousarray(bent[ids]), pts)
        start = bent @ f[:3, :3].T + f[:3, 3]
    else:  # a goal given in 3D: the world's equilibrium nearest to it (its branch)
        c_from_w = s.camera_from_world
        start = cfg.shape @ c_from_w[:3, :3].T + c_from_w[:3, 3]
    shape = equilibrium(
        s.world.engine,
        template=template,
        camera=camera,
        camera_from_world=s.camera_from_world,
        start_shape=start,
        pinned_ids=ids,
        patch_groups=groups,
        known_points=pts,
        config=s.world,
    )
    if np.any(shape[:, 2] <= 0):
        raise InputError(f"{which}: part of the object is behind the camera; check {which}.patches and the camera pose")
    return shape


def _make_arm(spec: Any, camera_from_base: FloatArray) -> Arm:
    if spec.robot == "kuka_lwr":
        return Arm.kuka_lwr(camera_from_base, name=spec.name)
    return Arm.panda(camera_from_base, name=spec.name)


def _templates(s: Scenario) -> tuple[Template, Template]:
    true_t = template_of(s.template, s.template.true_bending)
    return true_t, true_t.with_bending(s.template.model_bending)


def _solve_configs(s: Scenario, arms: list[Arm]) -> dict[str, list[FloatArray]]:
    """Joint angles of every arm in the initial and the desired configuration (IK from ``q_seed``)."""
    q_cfg: dict[str, list[FloatArray]] = {}
    for which, cfg in (("initial", s.initial), ("desired", s.desired)):
        qs = []
        for i, (a, arm) in enumerate(zip(s.arms, arms, strict=True)):
            target = s.camera_from_world @ cfg.patches[a.name] @ a.patch_from_ee
            if which == "desired":
                seed = q_cfg["initial"][i]
            elif a.q_seed is not None:
                if len(a.q_seed) != arm.nq:
                    raise InputError(f"arms[{i}].q_seed = {list(a.q_seed)} must have {arm.nq} values")
                seed = np.array(a.q_seed)
            else:
                seed = arm.q_neutral
            res = arm.ik(target, seed, max_iters=2000, tol_m=IK_TOL_M, tol_rad=IK_TOL_RAD)
            if not res.success:
                raise UnreachableError(
                    f"{which}.patches.{a.name}: arm {a.name!r} cannot reach this pose ({res.reason}; residual "
                    f"{res.position_error_m * 1000:.1f} mm, {np.degrees(res.rotation_error_rad):.2f} deg)"
                )
            qs.append(res.q)
        q_cfg[which] = qs
    return q_cfg


def build_setup(s: Scenario) -> ServoSetup:
    """Builds the templates, camera, arms, true initial and desired shapes; checks reachability.

    Raises:
        UnreachableError: an arm cannot reach its initial or desired pose.
        ShapeServoError: the object leaves the view, or another check fails.
    """
    true_t, model_t = _templates(s)
    camera = Camera(s.camera_K, size=s.image_size)
    arms = []
    for i, a in enumerate(s.arms):
        try:
            arms.append(_make_arm(a, s.camera_from_world @ a.world_from_base))
        except ShapeServoError as exc:
            raise InputError(f"arms[{i}].world_from_base: {exc}") from exc
    q_cfg = _solve_configs(s, arms)
    initial_shape = _config_shape(s, s.initial, "initial", true_t, camera)
    desired_shape = _config_shape(s, s.desired, "desired", true_t, camera)
    arm_ids = [np.array(a.patch, dtype=np.int64) for a in s.arms]
    patches = [
        Patch.from_shape(ids, initial_shape, arm.fk(q))
        for ids, arm, q in zip(arm_ids, arms, q_cfg["initial"], strict=True)
    ]
    fixed = [np.array(f.patch, dtype=np.int64) for f in s.fixed_patches]
    fixed_ids = np.concatenate([np.zeros(0, dtype=np.int64), *fixed])
    fixed_points = initial_shape[fixed_ids] if fixed_ids.size else np.empty((0, 3))
    return ServoSetup(
        s,
        true_t,
        model_t,
        camera,
        arms,
        arm_ids,
        fixed,
        fixed_points,
        q_cfg["initial"],
        q_cfg["desired"],
        initial_shape,
        desired_shape,
        patches,
        _goal_in_camera(s),
    )


def _goal_in_camera(s: Scenario) -> FloatArray | None:
    goal = s.desired.shape
    if goal is None:
        return None
    c_from_w = s.camera_from_world
    return np.asarray(goal @ c_from_w[:3, :3].T + c_from_w[:3, 3])
