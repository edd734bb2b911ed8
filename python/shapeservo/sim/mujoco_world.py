"""An independent physics world: the true sheet as a MuJoCo flex shell (``[world] engine = "mujoco"``).

The object is a MuJoCo (>= 4.1) 2-D flex: one vertex per template particle, the template's
triangles as elements, linear elasticity with stretching and bending (``elastic2d="both"``) from
a named real material (:mod:`shapeservo.sim.materials`: Young's modulus, Poisson ratio, thickness),
lumped vertex masses ``ρ h A / 3`` per adjacent triangle of area A. Its stress-free shape is the
template's flat rest shape. Contacts (with itself and anything else) are off, as in the PBD world.

Gripped and world-fixed patches: the patch's vertices belong to one rigid body (free joint) that
is welded to a mocap body; flex elasticity refuses vertices on mocap bodies, so the weld carries
the motion. The patch body is heavy (200 x the sheet's mass) and gravity-compensated, so the
sheet's elastic forces leave the weld's static error below a micrometre. :meth:`MujocoWorld.settle`
fits one rigid pose per patch to the commanded points (the core's Kabsch, ``_core.rigid_fit``)
and moves each mocap body there over ``ramp_steps`` steps (pose error (t, θu) scaled linearly,
``_core.pose_error`` / ``_core.from_pose_error``), then steps until quasi-static.

Integrator: ``discrete``. MuJoCo 4.1 refuses flex elasticity under ``implicit`` and
``implicitfast``; ``discrete`` solves the constraints and the velocity update in the metric
``M + h D + h² K`` (implicit in the elastic stiffness K), so a stiff paper sheet is stable at
h = 5 ms, where explicit Euler needs a step near the sheet's highest in-plane frequency (µs).
Damping is the elasticity's own (stiffness-proportional, ``damping_s``): MuJoCo refuses joint
damping on flex vertex bodies and edge damping under ``discrete``.

Quasi-static criterion: after the ramp, the largest speed of any free vertex stays below
``settle_speed_m_s`` for ``settle_consecutive`` consecutive steps; ``max_steps`` bounds the work
(``settled = False`` when it runs out). A non-finite state, a vertex faster than
``blowup_speed_m_s`` or a MuJoCo instability warning raises :class:`~shapeservo.errors.WorldError`
at once. Gravity acts along world -z, i.e. ``camera_from_world[:3, :3] @ (0, 0, -g)`` in the camera
frame in which the world is built. Everything is in the camera frame, metres.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from shapeservo import _core
from shapeservo._validate import FloatArray, IntArray, float_array, id_array, points
from shapeservo.errors import InputError, WorldError
from shapeservo.sim.mujoco_config import MujocoConfig, parse_mujoco_config
from shapeservo.sim.mujoco_mjcf import SheetLayout, sheet_mjcf
from shapeservo.sim.world import SettleInfo
from shapeservo.template import Template

if TYPE_CHECKING:
    from shapeservo.camera import Camera
    from shapeservo.scenario import WorldSpec

__all__ = ["MujocoConfig", "MujocoWorld", "mujoco_equilibrium", "parse_mujoco_config"]

_RIGID_TOL_M = 1e-4  # commanded patch points further than this from their rigid fit are refused


def _import_mujoco() -> Any:
    try:
        import mujoco
    except ImportError as exc:
        raise InputError(
            '[world] engine = "mujoco" needs MuJoCo, an optional extra: pip install "shapeservo[mujoco]"'
        ) from exc
    return mujoco


class MujocoWorld:
    """The true sheet simulated by MuJoCo (see the module docstring).

    Args:
        template: the TRUE template (rest shape and triangles; its β is not used).
        camera_from_world: 4x4; tells where down is (gravity along world -z).
        start_shape: (n, 3) starting shape, camera frame; its patches must be rigid images of the rest patches.
        pinned_ids: every held particle, in the order of ``settle``'s ``known_points``.
        patch_groups: the particle ids of each gripped or fixed patch (together: exactly ``pinned_ids``).
        config: material and numerics: a :class:`MujocoConfig`, or the scenario's ``[world]`` spec whose
            ``mujoco`` attribute is one (None: the defaults).
        camera: accepted for the :func:`~shapeservo.sim.world.make_world` signature; not used.
    """

    def __init__(
        self,
        *,
        template: Template,
        camera_from_world: ArrayLike,
        start_shape: ArrayLike,
        pinned_ids: Sequence[int] | IntArray,
        patch_groups: Sequence[Sequence[int] | IntArray],
        config: MujocoConfig | WorldSpec | None = None,
        camera: Camera | None = None,
    ) -> None:
        self._mj = _import_mujoco()
        self.template = template
        self.config = _mujoco_config(config)
        self.material = self.config.resolved_material()
        n = template.n
        self.pinned_ids = id_array("pinned_ids", pinned_ids, n)
        self._groups = _patch_slots(self.pinned_ids, patch_groups, n)
        c_from_w = float_array("camera_from_world", camera_from_world, (4, 4))
        g = self.config.gravity_m_s2 if self.config.gravity else 0.0
        gravity = c_from_w[:3, :3] @ np.array([0.0, 0.0, -g])
        rest = template.rest
        self._local = [rest[ids] - rest[ids].mean(axis=0) for ids, _ in self._groups]
        layout = SheetLayout(rest, template.triangles, [ids for ids, _ in self._groups])
        xml = sheet_mjcf(layout, self.material, gravity=gravity, config=self.config)
        self._model = self._mj.MjModel.from_xml_string(xml)
        self._data = self._mj.MjData(self._model)
        self._free = layout.free_ids
        m = self._model
        jadr = [m.body(f"v{i}").jntadr[0] for i in self._free]
        self._free_q = np.array([m.jnt_qposadr[j] for j in jadr], dtype=np.int64)[:, None] + np.arange(3)
        self._free_v = np.array([m.jnt_dofadr[j] for j in jadr], dtype=np.int64)[:, None] + np.arange(3)
        self._patch_q = [int(m.jnt_qposadr[m.body(f"patch{k}").jntadr[0]]) for k in range(len(self._groups))]
        self._rest_free = rest[self._free]
        self._set_state(points("start_shape", start_shape, n))

    @property
    def shape(self) -> FloatArray:
        """The current true shape (n, 3), camera frame, a copy."""
        return np.array(self._data.flexvert_xpos, dtype=np.float64)

    def settle(self, known_points: ArrayLike) -> SettleInfo:
        """Ramps the patches to the poses fitted to ``known_points`` (``pinned_ids`` order) and runs to rest."""
        t0 = time.perf_counter()
        pts = points("known_points", known_points, len(self.pinned_ids))
        targets = [self._fit(k, pts[slots], "known_points") for k, (_, slots) in enumerate(self._groups)]
        starts = [self._mocap_pose(k) for k in range(len(targets))]
        moves = [_core.pose_error(np.linalg.inv(s) @ t) for s, t in zip(starts, targets, strict=True)]
        cfg = self.config
        steps, quiet = 0, 0
        for s in range(1, cfg.ramp_steps + 1):
            for k, (start, move) in enumerate(zip(starts, moves, strict=True)):
                self._set_mocap(k, start @ _core.from_pose_error(move * (s / cfg.ramp_steps)))
            self._step(steps)
            steps += 1
        while steps < cfg.max_steps and quiet < cfg.settle_consecutive:
            quiet = quiet + 1 if self._step(steps) < cfg.settle_speed_m_s else 0
            steps += 1
        self._mj.mj_forward(self._model, self._data)
        settled = quiet >= cfg.settle_consecutive
        return SettleInfo(steps, steps * cfg.timestep_s, settled, (time.perf_counter() - t0) * 1e3)

    @classmethod
    def parse_config(cls, table: dict[str, Any]) -> MujocoConfig:
        """The scenario's ``[world.mujoco]`` table checked (errors name ``world.mujoco.KEY`` and the value)."""
        return parse_mujoco_config(table)

    @classmethod
    def equilibrium(cls, *, known_points: ArrayLike, **world_args: Any) -> FloatArray:
        """:func:`mujoco_equilibrium` with this class's constructor arguments (the engine protocol's hook)."""
        world_args.pop("camera", None)
        return mujoco_equilibrium(known_points=known_points, **world_args)

    def patch_poses(self) -> list[FloatArray]:
        """``camera_from_patch`` (4x4) of every patch body as simulated (the welds' followers)."""
        d = self._data
        return [_pose(d.qpos[a : a + 3], d.qpos[a + 3 : a + 7], self._mj) for a in self._patch_q]

    # ------------------------------------------------------------------------------------------ internals

    def _fit(self, k: int, pts: FloatArray, what: str) -> FloatArray:
        t = _core.rigid_fit(self._local[k], pts)
        residual = float(np.abs(self._local[k] @ t[:3, :3].T + t[:3, 3] - pts).max())
        if residual > _RIGID_TOL_M:
            raise InputError(
                f"{what}: patch {k} (particles {self._groups[k][0].tolist()}) is not a rigid motion of its rest "
                f"patch: residual {residual * 1e3:.3f} mm > {_RIGID_TOL_M * 1e3:g} mm"
            )
        return t

    def _set_state(self, shape: FloatArray) -> None:
        d = self._data
        d.qpos[self._free_q] = shape[self._free] - self._rest_free
        for k, (ids, _) in enumerate(self._groups):
            t = self._fit(k, shape[ids], "start_shape")
            self._set_mocap(k, t)
            a = self._patch_q[k]
            d.qpos[a : a + 3] = t[:3, 3]
            d.qpos[a + 3 : a + 7] = _quat(t[:3, :3], self._mj)
        d.qvel[:] = 0.0
        self._mj.mj_forward(self._model, d)

    def _mocap_pose(self, k: int) -> FloatArray:
        return _pose(self._data.mocap_pos[k], self._data.mocap_quat[k], self._mj)

    def _set_mocap(self, k: int, t: FloatArray) -> None:
        self._data.mocap_pos[k] = t[:3, 3]
        self._data.mocap_quat[k] = _quat(t[:3, :3], self._mj)

    def _step(self, step: int) -> float:
        """One MuJoCo step; the largest free-vertex speed (m/s) afterwards. Raises WorldError on a blow-up."""
        mj, d = self._mj, self._data
        mj.mj_step(self._model, d)
        v = d.qvel[self._free_v]
        speed = float(np.sqrt((v * v).sum(axis=1)).max()) if len(v) else 0.0
        unstable = [w.name for w in _BAD_WARNINGS(mj) if d.warning[w].number > 0]
        if unstable or not np.isfinite(d.qpos).all() or not speed < self.config.blowup_speed_m_s:
            cfg = self.config
            cause = (
                f"MuJoCo warning {', '.join(unstable)}"
                if unstable
                else f"max vertex speed {speed:.3g} m/s >= blowup_speed_m_s = {cfg.blowup_speed_m_s:g}"
            )
            raise WorldError(
                f"the MuJoCo world blew up at step {step} of a settle ({cause}) with [world.mujoco] integrator = "
                f"{cfg.integrator!r}, timestep_s = {cfg.timestep_s:g}, material {self.material.name!r}; "
                + ("use integrator 'discrete'" if cfg.integrator != "discrete" else "lower timestep_s")
                + " or check that the start shape and commanded patches are near the sheet's rest lengths"
            )
        return speed


def _mujoco_config(config: MujocoConfig | WorldSpec | None) -> MujocoConfig:
    """The MujocoConfig in ``config``: itself, the ``mujoco`` attribute of a scenario's world spec, or the defaults."""
    if config is None:
        return MujocoConfig()
    if isinstance(config, MujocoConfig):
        return config
    inner = getattr(config, "mujoco", None)
    if inner is None:
        return MujocoConfig()
    if not isinstance(inner, MujocoConfig):
        raise InputError(f"world.mujoco must be parsed by MujocoWorld.parse_config, got {type(inner).__name__}")
    return inner


def _BAD_WARNINGS(mj: Any) -> tuple[Any, ...]:  # noqa: N802 (reads as a constant)
    w = mj.mjtWarning
    return (w.mjWARN_BADQACC, w.mjWARN_BADQVEL, w.mjWARN_BADQPOS)


def _quat(r: FloatArray, mj: Any) -> FloatArray:
    q = np.zeros(4)
    mj.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=np.float64).ravel())
    return q


def _pose(pos: FloatArray, quat: FloatArray, mj: Any) -> FloatArray:
    r = np.zeros(9)
    mj.mju_quat2Mat(r, np.asarray(quat, dtype=np.float64))
    t = np.eye(4)
    t[:3, :3] = r.reshape(3, 3)
    t[:3, 3] = pos
    return t


def _patch_slots(
    pinned: IntArray, groups: Sequence[Sequence[int] | IntArray], n: int
) -> list[tuple[IntArray, IntArray]]:
    """Each patch's particle ids and their positions in ``pinned``; the patches must partition ``pinned``."""
    where = {int(p): i for i, p in enumerate(pinned)}
    out, seen = [], 0
    for k, g in enumerate(groups):
        ids = id_array(f"patch_groups[{k}]", g, n)
        missing = [int(i) for i in ids if int(i) not in where]
        if missing:
            raise InputError(f"patch_groups[{k}]: particle {missing[0]} is not in pinned_ids")
        if len(ids) < 3:
            raise InputError(f"patch_groups[{k}] = {ids.tolist()}: a patch needs at least 3 particles")
        out.append((ids, np.array([where[int(i)] for i in ids], dtype=np.int64)))
        seen += len(ids)
    covered = np.concatenate([ids for ids, _ in out]) if out else np.zeros(0, dtype=np.int64)
    if seen != len(pinned) or len(np.unique(covered)) != seen:
        raise InputError(
            f"patch_groups must split pinned_ids = {pinned.tolist()} into disjoint patches, got "
            f"{[ids.tolist() for ids, _ in out]}"
        )
    return out


def mujoco_equilibrium(
    *,
    template: Template,
    camera_from_world: ArrayLike,
    start_shape: ArrayLike,
    pinned_ids: Sequence[int] | IntArray,
    patch_groups: Sequence[Sequence[int] | IntArray],
    known_points: ArrayLike,
    config: MujocoConfig | WorldSpec | None = None,
    budget_factor: int = 20,
) -> FloatArray:
    """The MuJoCo equilibrium with the patches at ``known_points``, relaxed from ``start_shape``.

    A tighter criterion than a settle's: ``budget_factor`` x ``max_steps`` steps and a tenth of
    ``settle_speed_m_s``; an equilibrium not reached raises WorldError.
    """
    cfg = _mujoco_config(config)
    cfg = cfg.model_copy(
        update={"max_steps": int(budget_factor) * cfg.max_steps, "settle_speed_m_s": 0.1 * cfg.settle_speed_m_s}
    )
    world = MujocoWorld(
        template=template,
        camera_from_world=camera_from_world,
        start_shape=start_shape,
        pinned_ids=pinned_ids,
        patch_groups=patch_groups,
        config=cfg,
    )
    info = world.settle(known_points)
    if not info.settled:
        raise WorldError(
            f"the MuJoCo sheet did not come to rest within {info.steps} steps ({info.sim_time_s:g} s simulated): "
            f"raise [world.mujoco] max_steps = {cfg.max_steps // int(budget_factor)} or damping_s"
        )
    return world.shape
