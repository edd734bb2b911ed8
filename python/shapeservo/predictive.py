"""A model-predictive shape controller that crosses the flat configuration deterministically.

The object's quasi-static shape is set by where its held patches are and by which equilibrium
branch it is on (a compressed sheet buckled up or down). The desired shape fixes the goal pose of
every gripper: ``camera_from_goal = rigid_fit(points_ee, desired[ids])`` (Procrustes of the
recorded grasp onto the desired shape). The controller therefore has two jobs:

1. **Reach the goal poses** (saturated steps of the pose error (t, θu) toward them), and
2. **Reach them on the right branch.** When the grippers are at their goal poses and the tracked
   shape is still further than ``eps_c`` (RMS) from the desired one, the object is on another
   branch (the flat stall of Algorithm 2 is one such state). The controller then plans an
   excursion: every candidate is a path from the current poses to a *via* pose and back to the
   goal poses, and is scored by a forward model -- the template relaxed quasi-statically from the
   tracked shape along the path (the core's position-based dynamics with the patches pinned, the
   same relaxation as the PBD world but with the model's β) -- by the RMS distance of the predicted
   final shape to the desired one, plus a small cost per step. The best plan is executed;
   back at the goal poses the check is repeated, with larger excursions if the last one failed.

The via poses are built from the shapes, not from the scenario: per gripper, a tilt about the
patch toward the desired shape (the rotation that maps the patch's neighbour ring in the tracked
shape onto the ring in the desired shape, in the gripper frame: for a buckle it points across the
flat state) times several amplitudes, combined with a pull away from the other held patches
(which lowers the compression and with it the snap-through threshold). No noise and no random
numbers are involved: the same tracked shapes give the same commands.

A plan the robots cannot follow is no plan: with ``feasible`` (a check of a path of gripper poses,
e.g. :class:`~shapeservo.sim.loop.ArmsReach`: the arms' inverse kinematics along it, as the loop
will do it) the search takes the best-scored candidate that passes, checked in order of score, so
that where the best one is feasible the choice is what it was without the check. Where every candidate
that would help fails it, uneven excursions (each gripper its own bend amplitude) are scored and checked
the same way: an arm near a joint limit can often bend less while the other bends more.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from shapeservo import _core
from shapeservo._validate import FloatArray, id_array, points, transforms
from shapeservo.control import ControlStep, Patch, checked_patches
from shapeservo.errors import InputError
from shapeservo.template import Template

__all__ = ["MAX_PATH_STEPS", "PredictiveController", "PredictiveParams", "check_step_limits"]

#: Most saturated steps of an excursion out to the largest amplitude and back that the step limits may
#: imply (:func:`check_step_limits`): the planner lists every step of a candidate and relaxes the model
#: along it, so step limits far below the excursions' amplitudes would stall it (at ``max_step_rad`` =
#: 1e-12 the first search listed poses for hours). The built-ins' largest takes 60 steps.
MAX_PATH_STEPS = 10_000
#: A planned path longer than this (legs from poses off the goal included) is refused while planning.
_PATH_STEPS_GUARD = 10 * MAX_PATH_STEPS


@dataclass(frozen=True)
class PredictiveParams:
    """Parameters of :class:`PredictiveController` (lengths in m, angles in rad).

    Attributes:
        max_step_m, max_step_rad: saturation of each gripper's motion per step.
        eps_c: RMS distance tracked-desired under which the shape counts as reached at the goal poses.
        tilts_rad: excursion tilt amplitudes tried (the first search; each failed search adds larger ones).
        pulls_m: excursion pull amplitudes tried.
        relax_iters: relaxation iterations per predicted waypoint; ``final_iters`` at the last one.
        stride: predict every ``stride``-th waypoint of a path (the last always).
        step_cost_m: RMS cost of one step of a plan (prefers short excursions when equally good).
        max_tilt_rad, max_pull_m: the largest excursion amplitudes the escalation reaches.
        hold_steps: after a search that found nothing better than staying, hold that many steps before
            searching again (the tracked shape refines meanwhile).
        goal_tol_m, goal_tol_rad: a gripper is at its target when its pose error is below these.
    """

    max_step_m: float = 0.01
    max_step_rad: float = 0.05
    eps_c: float = 0.02
    tilts_rad: tuple[float, ...] = (0.3, 0.45, 0.6, 0.75, 0.9)
    pulls_m: tuple[float, ...] = (0.0, 0.01, 0.02)
    relax_iters: int = 20
    final_iters: int = 200
    stride: int = 3
    step_cost_m: float = 1e-4
    max_tilt_rad: float = 1.5
    max_pull_m: float = 0.05
    hold_steps: int = 10
    goal_tol_m: float = 1e-5
    goal_tol_rad: float = 1e-4


def check_step_limits(
    max_step_m: float, max_step_rad: float, params: PredictiveParams | None = None, *, prefix: str = ""
) -> None:
    """Refuses step limits at which an excursion out to the controller's largest amplitude
    (``max_tilt_rad``, ``max_pull_m`` of ``params``) and back takes more than :data:`MAX_PATH_STEPS`
    steps (InputError naming ``prefix`` + the key)."""
    p = params or PredictiveParams()
    for key, step, amplitude, unit, what in (
        ("max_step_rad", max_step_rad, p.max_tilt_rad, "rad", "tilt"),
        ("max_step_m", max_step_m, p.max_pull_m, "m", "pull"),
    ):
        if not (np.isfinite(step) and step > 0.0):
            raise InputError(f"{prefix}{key} = {step!r} must be a finite number > 0")
        steps = 2.0 * amplitude / step
        if steps > MAX_PATH_STEPS:
            raise InputError(
                f"{prefix}{key} = {step:g} {unit}: an excursion of the predictive controller out to its largest {what} "
                f"({amplitude:g} {unit}) and back would take {steps:.3g} steps of it, more than {MAX_PATH_STEPS:,} "
                f"(it plans every step): give at least {2.0 * amplitude / MAX_PATH_STEPS:g} {unit}"
            )


@dataclass
class _Plan:
    """The targets still to visit (each (m, 4, 4)); the goal poses are always visited last."""

    vias: list[FloatArray] = field(default_factory=list)
    predicted: FloatArray | None = None
    cost: float = float("nan")


class PredictiveController:
    """Goal poses from the desired shape, reached on the desired branch (see the module docstring).

    Args:
        template: the object's MODEL template (its β is the forward model's).
        patches: one per gripper: a :class:`Patch` or a pair (ids, points_ee).
        fixed_ids, fixed_points: world-fixed particles and their positions (camera frame), pinned in the
            forward model too.
        params: :class:`PredictiveParams`.
        feasible: whether the grippers can follow a path (a list of (m, 4, 4) camera_from_ee poses)
            from where they are; an excursion that fails it is not chosen. None: every path can be.
    """

    def __init__(
        self,
        template: Template,
        patches: Sequence[Patch | tuple[ArrayLike, ArrayLike]],
        *,
        fixed_ids: ArrayLike = (),
        fixed_points: ArrayLike = (),
        params: PredictiveParams | None = None,
        feasible: Callable[[list[FloatArray]], bool] | None = None,
    ) -> None:
        self.template = template
        self.feasible = feasible
        self.infeasible = 0  # excursions scored better than staying but refused by ``feasible``, over the run
        self.patches = checked_patches(template, patches)
        self.params = params or PredictiveParams()
        check_step_limits(self.params.max_step_m, self.params.max_step_rad, self.params)
        self.fixed_ids = id_array("fixed_ids", fixed_ids, template.n)
        self.fixed_points = points(
            "fixed_points", fixed_points if len(self.fixed_ids) else np.empty((0, 3)), len(self.fixed_ids)
        )
        self.pinned = np.concatenate([*(p.ids for p in self.patches), self.fixed_ids]).astype(np.int64)
        p = self.params
        self._relax = _relaxer(template, max_iters=p.relax_iters, eps=0.0)
        self._final = _relaxer(template, max_iters=p.final_iters, eps=1e-9)
        self._rings = [self._ring(pa) for pa in self.patches]
        self._plan = _Plan()
        self._hold = 0
        self.searches = 0

    # ------------------------------------------------------------------------------------------ the step

    def step(self, tracked: ArrayLike, desired: ArrayLike, camera_from_ee: ArrayLike) -> ControlStep:
        """One control step from the tracked and desired shapes and the grippers' poses (m, 4, 4)."""
        n = self.template.n
        x = points("tracked", tracked, n)
        d = points("desired", desired, n)
        poses = self._poses("camera_from_ee", camera_from_ee)
        goal = self.goal_poses(d)
        while self._plan.vias and self._at(poses, self._plan.vias[0]):
            self._plan.vias.pop(0)
        at_goal = not self._plan.vias and self._at(poses, goal)
        reached = _rms(x, d) <= self.params.eps_c
        self._hold = max(0, self._hold - 1)
        if at_goal and not reached and self._hold == 0:
            self._plan = self._search(x, d, poses, goal)
            if not self._plan.vias:
                self._hold = self.params.hold_steps
        target = self._plan.vias[0] if self._plan.vias else goal
        nxt, err = self._toward(poses, target)
        predicted = self._plan.predicted if self._plan.predicted is not None else x
        return ControlStep(predicted, target, nxt, err, bool(at_goal and reached))

    def goal_poses(self, desired: FloatArray) -> FloatArray:
        """Every gripper's pose (m, 4, 4) that puts its grasp onto ``desired``."""
        desired = points("desired", desired, self.template.n)
        return np.stack([_core.rigid_fit(p.points_ee, np.ascontiguousarray(desired[p.ids])) for p in self.patches])

    # ------------------------------------------------------------------------------------------ motion

    def _errors(self, poses: FloatArray, target: FloatArray) -> FloatArray:
        return np.stack([_core.pose_error(np.linalg.inv(c) @ t) for c, t in zip(poses, target, strict=True)])

    def _at(self, poses: FloatArray, target: FloatArray) -> bool:
        e = self._errors(poses, target)
        p = self.params
        return bool(
            np.all(np.linalg.norm(e[:, :3], axis=1) <= p.goal_tol_m)
            and np.all(np.linalg.norm(e[:, 3:], axis=1) <= p.goal_tol_rad)
        )

    def _steps(self, e: FloatArray) -> int:
        p = self.params
        return max(
            1,
            int(
                np.ceil(
                    max(
                        np.linalg.norm(e[:, :3], axis=1).max() / p.max_step_m,
                        np.linalg.norm(e[:, 3:], axis=1).max() / p.max_step_rad,
                    )
                    - 1e-9
                )
            ),
        )

    def _toward(self, poses: FloatArray, target: FloatArray) -> tuple[FloatArray, FloatArray]:
        """One saturated step of every gripper toward ``target`` (the same fraction for all) and the errors."""
        e = self._errors(poses, target)
        k = self._steps(e)
        nxt = np.stack([c @ _core.from_pose_error(ei / k) for c, ei in zip(poses, e, strict=True)])
        return nxt, e

    def _path(self, poses: FloatArray, targets: list[FloatArray]) -> list[FloatArray]:
        """The poses after every saturated step from ``poses`` through each of ``targets``."""
        out: list[FloatArray] = []
        cur = poses
        for t in targets:
            e = self._errors(cur, t)
            k = self._steps(e)
            if len(out) + k > _PATH_STEPS_GUARD:
                p = self.params
                leg_m, leg_rad = np.linalg.norm(e[:, :3], axis=1).max(), np.linalg.norm(e[:, 3:], axis=1).max()
                raise InputError(
                    f"a planned path takes more than {_PATH_STEPS_GUARD:,} steps of at most max_step_m = "
                    f"{p.max_step_m:g} m and max_step_rad = {p.max_step_rad:g} rad (a leg of {leg_m:.3g} m, "
                    f"{leg_rad:.3g} rad): give larger steps"
                )
            out += [
                np.stack([c @ _core.from_pose_error(ei * j / k) for c, ei in zip(cur, e, strict=True)])
                for j in range(1, k + 1)
            ]
            cur = t
        return out

    # ------------------------------------------------------------------------------------------ planning

    def _poses(self, name: str, value: ArrayLike) -> FloatArray:
        poses = transforms(name, value)
        if len(poses) != len(self.patches):
            raise InputError(f"{name} has {len(poses)} poses for {len(self.patches)} patches")
        return poses

    def _pins(self, poses: FloatArray) -> FloatArray:
        held = [p.points_ee @ t[:3, :3].T + t[:3, 3] for p, t in zip(self.patches, poses, strict=True)]
        return np.ascontiguousarray(np.concatenate([*held, self.fixed_points]))

    def predict(self, shape: FloatArray, path: list[FloatArray]) -> FloatArray:
        """The model's shape after following ``path`` (a list of the grippers' poses, each (m, 4, 4))
        quasi-statically from ``shape``."""
        shape = points("shape", shape, self.template.n)
        if isinstance(path, np.ndarray) or not isinstance(path, list) or not path:
            raise InputError(f"path must be a non-empty list of the grippers' poses, got {type(path).__name__}")
        return self._predict(shape, [self._poses(f"path[{k}]", poses) for k, poses in enumerate(path)])

    def _predict(self, shape: FloatArray, path: list[FloatArray]) -> FloatArray:
        """:meth:`predict` of checked arguments (the planner's own, many per step)."""
        stride = max(1, self.params.stride)
        keep = path[stride - 1 :: stride]
        if not keep or keep[-1] is not path[-1]:
            keep.append(path[-1])
        none_i, none_r = np.zeros(0, dtype=np.int64), np.empty((0, 3))
        x = np.ascontiguousarray(shape)
        for i, poses in enumerate(keep):
            core = self._final if i == len(keep) - 1 else self._relax
            core.reset(x)
            x = core.track(none_i, none_r, self.pinned, self._pins(poses))[0]
        return np.asarray(x)

    def _ring(self, patch: Patch) -> np.ndarray:
        """Free particles near the patch in the rest shape (within 2.5 mean edge lengths of a patch particle)."""
        rest = self.template.rest
        edges = self.template.edges_a
        h = float(np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1).mean())
        dist = np.linalg.norm(rest[:, None, :] - rest[patch.ids][None, :, :], axis=2).min(axis=1)
        ring = np.flatnonzero(dist <= 2.5 * h)
        return np.setdiff1d(ring, self.pinned)

    def _directions(self, x: FloatArray, d: FloatArray, poses: FloatArray, goal: FloatArray) -> FloatArray:
        """Per gripper (m, 6), in the gripper frame: the unit pull away from the other held particles and the
        unit tilt toward the desired ring.

        With other held particles the tilt is a pure bend: about the axis in the patch's plane perpendicular
        to the pull (the axis a compressed strip buckles about), signed toward the desired ring; twisting
        about the pull axis is never commanded. Without them it is the whole ring rotation.
        """
        out = np.zeros((len(self.patches), 6))
        for i, (pa, ring, c, g) in enumerate(zip(self.patches, self._rings, poses, goal, strict=True)):
            w = np.zeros(3)
            if ring.size:
                cur = np.concatenate([pa.points_ee, _apply(np.linalg.inv(c), x[ring])])
                des = np.concatenate([pa.points_ee, _apply(np.linalg.inv(g), d[ring])])
                w = _core.pose_error(_core.rigid_fit(cur, des))[3:]
            others = np.setdiff1d(self.pinned, pa.ids)
            if others.size:
                away = c[:3, :3].T @ (x[pa.ids].mean(axis=0) - x[others].mean(axis=0))
                out[i, :3] = away / max(np.linalg.norm(away), 1e-12)
                bend = np.cross(_normal(pa.points_ee), out[i, :3])
                bend = bend / max(float(np.linalg.norm(bend)), 1e-12)
                w = bend * np.sign(w @ bend)
            if np.linalg.norm(w) > 1e-3:
                out[i, 3:] = w / np.linalg.norm(w)
        return out

    def _candidates(self, poses: FloatArray, dirs: FloatArray) -> list[list[FloatArray]]:
        """Excursions: [out, back], out = bend ``a`` and pull ``b``, back = the bend alone (the pull is undone
        first, with the grippers still bent toward the desired buckle, then the bend)."""
        p = self.params
        extra = self.searches  # each failed search tries larger excursions
        grow = range(1, extra + 1)
        tilts = sorted({*p.tilts_rad, *(min(max(p.tilts_rad) * (1 + 0.33 * k), p.max_tilt_rad) for k in grow)})
        pulls = sorted({*p.pulls_m, *(min(max(p.pulls_m) * (1 + 0.5 * k), p.max_pull_m) for k in grow)})
        return [self._excursion(poses, dirs, np.full(len(poses), a), b) for a in tilts for b in pulls]

    def _uneven(self, poses: FloatArray, dirs: FloatArray) -> list[list[FloatArray]]:
        """Excursions whose grippers bend by different amplitudes (each 0 or one of ``tilts_rad``; all equal
        left out: those are :meth:`_candidates`'), for up to 3 grippers: tried when every even excursion
        predicted to help was refused as out of reach (an arm near a joint limit can often bend less while
        the other bends more)."""
        p = self.params
        if not 2 <= len(poses) <= 3:
            return []
        amps = sorted({0.0, *p.tilts_rad})
        combos = [np.array(c) for c in itertools.product(amps, repeat=len(poses)) if len(set(c)) > 1]
        return [self._excursion(poses, dirs, a, b) for a in combos for b in p.pulls_m]

    def _excursion(self, poses: FloatArray, dirs: FloatArray, amps: FloatArray, pull: float) -> list[FloatArray]:
        """The via poses of bending gripper i by ``amps[i]`` and pulling by ``pull``: [out, back], out = bend
        and pull, back = the bend alone (the pull is undone first, with the grippers still bent toward the
        desired buckle, then the bend); [out] without a pull."""
        bend = dirs[:, 3:] * amps[:, None]
        out = np.concatenate([dirs[:, :3] * pull, bend], axis=1)
        back = np.concatenate([dirs[:, :3] * 0.0, bend], axis=1)
        return [self._moved(poses, out), self._moved(poses, back)] if pull > 0 else [self._moved(poses, out)]

    @staticmethod
    def _moved(poses: FloatArray, twists: FloatArray) -> FloatArray:
        return np.stack([c @ _core.from_pose_error(t) for c, t in zip(poses, twists, strict=True)])

    def _search(self, x: FloatArray, d: FloatArray, poses: FloatArray, goal: FloatArray) -> _Plan:
        """The best excursion (or staying put) by predicted final distance to ``d``."""
        stay = self._predict(x, [goal])
        staying = _Plan([], stay, _rms(stay, d))
        dirs = self._directions(x, d, poses, goal)
        better = self._better(x, d, poses, goal, self._candidates(poses, dirs), staying.cost)
        self.searches += 1
        plan = self._first_feasible(better)
        if plan is None and better and self.feasible is not None:  # every one that would help is out of reach
            plan = self._first_feasible(self._better(x, d, poses, goal, self._uneven(poses, dirs), staying.cost))
        return plan or staying

    def _better(
        self,
        x: FloatArray,
        d: FloatArray,
        poses: FloatArray,
        goal: FloatArray,
        candidates: list[list[FloatArray]],
        bar: float,
    ) -> list[tuple[_Plan, list[FloatArray]]]:
        """The plans of ``candidates`` (via poses) predicted to end nearer ``d`` than ``bar``, with their paths."""
        out = []
        for vias in candidates:
            path = self._path(poses, [*vias, goal])
            pred = self._predict(x, path)
            cost = _rms(pred, d) + self.params.step_cost_m * len(path)
            if cost < bar:
                out.append((_Plan(vias, pred, cost), path))
        return out

    def _first_feasible(self, plans: list[tuple[_Plan, list[FloatArray]]]) -> _Plan | None:
        """The best-scored of ``plans`` that ``feasible`` passes (the first of equal scores first, the plan taken
        before ``feasible`` existed; once one passes, the rest are not checked), else None."""
        for plan, path in sorted(plans, key=lambda p: p[0].cost):  # a stable sort: equal scores keep their order
            if self.feasible is None or self.feasible(path):
                return plan
            self.infeasible += 1
        return None


def _normal(pts: FloatArray) -> FloatArray:
    """Unit normal of the best-fit plane of ``pts``."""
    return np.asarray(np.linalg.svd(pts - pts.mean(axis=0))[2][2])


def _rms(a: FloatArray, b: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def _apply(t: FloatArray, x: FloatArray) -> FloatArray:
    return np.asarray(x @ t[:3, :3].T + t[:3, 3])


def _relaxer(template: Template, *, max_iters: int, eps: float) -> _core.TrackerCore:
    """A core tracker used only to relax the model (Algorithm 1 with nothing observed; never refines)."""
    return _core.TrackerCore(
        template._core,
        max_iters=max_iters,
        solver_iters=1,
        eps=eps,
        damping=0.2,
        init_bending=0.4,
        pixel_scale=(1.0, 1.0, 0.0),  # no camera: the refinement, which needs one, is never asked for
        refine_max_iters=_core.DEFAULT_REFINE_MAX_ITERS,
        refine_stiffness=_core.DEFAULT_REFINE_STIFFNESS,
        refine_bending=_core.DEFAULT_REFINE_BENDING,
        refine_loss=_core.DEFAULT_REFINE_LOSS,
        refine_scale_px=_core.DEFAULT_REFINE_SCALE_PX,
        refine_tolerance=_core.DEFAULT_REFINE_TOLERANCE,
    )
