"""Shape-servoing scenarios: a TOML description of the object, robots, camera, noise and goal.

A scenario is read from a TOML file or by built-in name (the files in
``shapeservo/scenarios``). Everything is checked before a run starts; any
unknown key, wrong type or out-of-range value raises
:class:`~shapeservo.errors.InputError` naming the key and the value. The schema is one pydantic model
per table (:mod:`shapeservo.scenario_schema`); this module turns the checked tables into the
:class:`Scenario` dataclasses and does the checks that span tables.

Frames: poses are given in a world frame (z up) as tables with either
``matrix`` (4x4) or ``position`` (m) and ``rpy_deg`` (roll, pitch, yaw in
degrees, R = Rz(yaw) Ry(pitch) Rx(roll)); the camera pose may also be given as
``eye`` and ``target`` (look-at, image y pointing down). Internally everything
is converted to the camera frame (``camera_from_world = inv(world_from_camera)``).

Configurations (``[initial]`` and ``[desired]``): the pose of every patch in
the world (``[initial.patches]``: name -> pose; the patch frame is the rest
frame of the template moved to the patch's rest centroid) and a ``curvature``
(1/m) with which the free particles start rolled about the template's y axis
before relaxing to equilibrium with the true β (its sign picks the buckle).
An arm's gripper holds its patch with ``patch_from_ee`` fixed; its joint angles
in a configuration are found by IK from ``q_seed``.

Seeds (``[vary]``): a run's seed draws the pixel noise and the matches; with ``[vary]`` it also
draws the conditions, so that a study over seeds repeats different experiments rather than one:
each arm's desired (and initial) patch pose moved and turned within the given bounds, the world's β in a range
(:mod:`shapeservo.sim.vary`). ``result.json`` records what was drawn.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, cast

import numpy as np

from shapeservo._io import as_path, is_file, toml_document
from shapeservo._validate import FloatArray
from shapeservo.errors import InputError
from shapeservo.scenario_schema import ControlTable, ScenarioFile, TrackerTable, VaryTable, WorldTable, validate

__all__ = [
    "ArmSpec",
    "ConfigSpec",
    "ControlSpec",
    "FixedPatchSpec",
    "Scenario",
    "TemplateSpec",
    "TrackerSpec",
    "VarySpec",
    "WorldSpec",
    "builtin_names",
    "load_scenario",
    "parse_scenario",
]


@dataclass(frozen=True)
class TemplateSpec:
    """The object: a rows x cols grid of width x height metres, or explicit points (and triangles)."""

    kind: str
    rows: int = 0
    cols: int = 0
    width: float = 0.0
    height: float = 0.0
    points: tuple[tuple[float, float, float], ...] = ()
    triangles: tuple[tuple[int, int, int], ...] | None = None
    true_bending: float = 1.0
    model_bending: float = 1.0

    @property
    def n(self) -> int:
        return self.rows * self.cols if self.kind == "grid" else len(self.points)


@dataclass(frozen=True)
class ArmSpec:
    """A robot arm holding one patch rigidly."""

    name: str
    robot: str
    world_from_base: FloatArray
    patch: tuple[int, ...]
    patch_from_ee: FloatArray
    q_seed: tuple[float, ...] | None


@dataclass(frozen=True)
class FixedPatchSpec:
    """A patch held fixed in the world (used for tracking, not controlled)."""

    name: str
    patch: tuple[int, ...]


@dataclass(frozen=True)
class ConfigSpec:
    """A configuration: world_from_patch per patch name and the starting curvature (1/m) of the free part;
    ``shape``: the goal's particle positions (n, 3, world frame) when ``[desired] shape`` gave them (the
    patch poses are then fitted to it)."""

    patches: dict[str, FloatArray]
    curvature: float
    shape: FloatArray | None = None


@dataclass(frozen=True)
class ControlSpec:
    """``[control]``: the method (``"fsi"``: Algorithm 2; ``"predictive"``: see :mod:`shapeservo.predictive`),
    λ, FSI constraint passes, ε_c (m RMS), saturation per step (m, rad). Defaults: :class:`ControlTable`."""

    method: str
    lam: float
    solver_iters: int
    eps_c: float
    max_step_m: float
    max_step_rad: float


@dataclass(frozen=True)
class TrackerSpec:
    """``[tracker]``: Algorithm 1 (maxIters, solverIters, ε in m, μ) and the divergence flag threshold (mm)."""

    max_iters: int
    solver_iters: int
    eps: float
    damping: float
    divergence_mm: float


@dataclass(frozen=True)
class WorldSpec:
    """``[world]``: the engine, the PBD relaxation budget, RMS-velocity threshold (m) and passes; ``mujoco``:
    the ``[world.mujoco]`` table as parsed by the MuJoCo world module (None for PBD)."""

    engine: str
    relax_iters: int
    relax_eps: float
    solver_iters: int
    mujoco: Any = None


@dataclass(frozen=True)
class VarySpec:
    """``[vary]``: what each run's seed draws (:mod:`shapeservo.sim.vary`): the arms' desired patch poses moved
    by up to ``desired_position_m`` (m, per world axis) and turned by up to ``desired_rotation_deg``, the
    initial ones by ``initial_position_m`` / ``initial_rotation_deg``; the world's β drawn log-uniformly in
    ``true_bending`` (``None``: the template's). Defaults: nothing drawn."""

    desired_position_m: float = 0.0
    desired_rotation_deg: float = 0.0
    true_bending: tuple[float, float] | None = None
    initial_position_m: float = 0.0
    initial_rotation_deg: float = 0.0

    @property
    def pose_bounds(self) -> dict[str, float]:
        """The bounds of the drawn poses by their key in ``[vary]`` (0: not drawn)."""
        return {
            "desired_position_m": self.desired_position_m,
            "desired_rotation_deg": self.desired_rotation_deg,
            "initial_position_m": self.initial_position_m,
            "initial_rotation_deg": self.initial_rotation_deg,
        }

    @property
    def moved(self) -> tuple[str, ...]:
        """The configurations whose patch poses are drawn (``"initial"``, ``"desired"``, in that order)."""
        b = self.pose_bounds
        return tuple(w for w in ("initial", "desired") if b[f"{w}_position_m"] > 0 or b[f"{w}_rotation_deg"] > 0)

    @property
    def active(self) -> bool:
        """Whether anything is drawn (a range of one value draws nothing)."""
        b = self.true_bending
        return bool(self.moved) or (b is not None and b[0] < b[1])


def _spec(cls: Any, table: Any) -> Any:
    return cls(**table.model_dump())


@dataclass(frozen=True)
class Scenario:
    """A full shape-servoing scenario (see the module docstring)."""

    name: str
    description: str
    template: TemplateSpec
    camera_K: FloatArray  # noqa: N815 (the paper's K)
    image_size: tuple[int, int]
    world_from_camera: FloatArray
    sigma_px: float
    matches: tuple[int, int]
    init_frames: int
    arms: tuple[ArmSpec, ...]
    fixed_patches: tuple[FixedPatchSpec, ...]
    initial: ConfigSpec
    desired: ConfigSpec
    control: ControlSpec = field(default_factory=lambda: _spec(ControlSpec, ControlTable()))
    tracker: TrackerSpec = field(default_factory=lambda: _spec(TrackerSpec, TrackerTable()))
    world: WorldSpec = field(default_factory=lambda: _spec(WorldSpec, WorldTable()))
    vary: VarySpec = VarySpec()
    iterations: int = 300
    seed: int = 0
    tolerance_mm: float = 1.0
    source: str = ""
    #: The keys that ``load_scenario(..., overrides=...)`` set (dotted, e.g. ``noise.sigma_px``) and their values.
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def camera_from_world(self) -> FloatArray:
        return cast(FloatArray, np.linalg.inv(self.world_from_camera))


# ---------------------------------------------------------------------------------------------- loading


def _scenario_dir() -> Any:
    return resources.files("shapeservo") / "scenarios"


def builtin_names() -> list[str]:
    """Names of the scenarios shipped in ``shapeservo/scenarios``."""
    return sorted(p.name[:-5] for p in _scenario_dir().iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path, *, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """A built-in scenario by name, or a TOML file by path; ``overrides`` update top-level tables/keys."""
    src = str(as_path(name_or_path, "scenario (a built-in name or a TOML file)"))
    path = Path(src)
    if src.endswith(".toml") or is_file(path):
        if not is_file(path):
            raise InputError(f"scenario file not found: {src}")
        raw = path.read_bytes()
    else:
        names = builtin_names()
        if src not in names:
            raise InputError(f"unknown built-in scenario {src!r}; available: {', '.join(names)}")
        raw = (_scenario_dir() / f"{src}.toml").read_bytes()
    data = toml_document(raw, src)
    overrides = _nested(overrides)
    if overrides:
        data = _merge(data, overrides)
    try:
        scenario = parse_scenario(data, source=src, base_dir=path.parent if path.is_file() else None)
    except InputError as exc:
        if not path.is_file():  # a built-in: its name is the whole context
            raise
        hint = ""
        if str(exc).startswith("missing key"):
            hint = f"; a scenario file has every table: start from a built-in one ({_scenario_dir()})"
        raise InputError(f"scenario {src}: {exc}{hint}") from exc
    return replace(scenario, overrides=tuple(_dotted(overrides or {})))


def _dotted(table: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """``{"noise": {"sigma_px": 0}}`` -> ``[("noise.sigma_px", 0)]``."""
    out: list[tuple[str, Any]] = []
    for k, v in table.items():
        out.extend(_dotted(v, f"{prefix}{k}.") if isinstance(v, dict) else [(f"{prefix}{k}", v)])
    return out


def _nested(overrides: object) -> dict[str, Any]:
    """``overrides`` as nested tables: a mapping of str keys, where a dotted key (``"noise.sigma_px"``, as
    ``--set`` writes it) stands for its tables (``{"noise": {"sigma_px": ...}}``)."""
    if overrides is None:
        return {}
    if not isinstance(overrides, Mapping):
        raise InputError(
            f"overrides must be a mapping such as {{'noise': {{'sigma_px': 0}}}} or {{'noise.sigma_px': 0}}, "
            f"got {type(overrides).__name__}"
        )
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        if not isinstance(key, str) or not key:
            raise InputError(f"overrides: keys must be scenario keys (non-empty str), got {key!r}")
        *tables, leaf = key.split(".")
        node = out
        for t in tables:
            node = node.setdefault(t, {})
            if not isinstance(node, dict):
                raise InputError(f"overrides: {key} sets a key inside {t}, which is given a value of its own")
        if isinstance(value, Mapping):
            value = _nested(value)
        if isinstance(node.get(leaf), dict) and isinstance(value, dict):
            node[leaf] = _merge(node[leaf], value)
        else:
            node[leaf] = value
    return out


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


# ---------------------------------------------------------------------------------------------- building


_FIXED_TOL = 1e-3  # how far (4x4 entries: m, rotation) a fixed patch may differ between initial and desired


def _ids_in_range(key: str, ids: list[int], n: int) -> tuple[int, ...]:
    bad = [i for i in ids if not 0 <= i < n]
    if bad:
        raise InputError(f"{key}: particle id {bad[0]} is outside the template (0..{n - 1})")
    if len(set(ids)) != len(ids):
        raise InputError(f"{key} = {ids!r} repeats a particle id")
    return tuple(ids)


def _template(f: ScenarioFile) -> TemplateSpec:
    t = f.template
    if t.kind == "grid":
        return TemplateSpec(
            "grid",
            rows=cast(int, t.rows),
            cols=cast(int, t.cols),
            width=cast(float, t.width),
            height=cast(float, t.height),
            true_bending=t.true_bending,
            model_bending=t.model_bending,
        )
    pts = cast("tuple[tuple[float, float, float], ...]", tuple(tuple(p) for p in t.points or []))
    tri = (
        None if t.triangles is None else cast("tuple[tuple[int, int, int], ...]", tuple(tuple(x) for x in t.triangles))
    )
    return TemplateSpec("points", points=pts, triangles=tri, true_bending=t.true_bending, model_bending=t.model_bending)


def _rest_points(t: TemplateSpec, ids: tuple[int, ...]) -> FloatArray:
    """The rest positions of particles ``ids`` (grid: particle r * cols + c at column c, row r)."""
    if t.kind == "grid":
        r, c = np.divmod(np.asarray(ids, dtype=np.int64), t.cols)
        return np.stack([c * (t.width / (t.cols - 1)), r * (t.height / (t.rows - 1)), np.zeros(len(ids))], axis=1)
    return np.asarray([t.points[i] for i in ids], dtype=np.float64)


def _check_grasp(name: str, ids: tuple[int, ...], t: TemplateSpec) -> None:
    """A gripper's patch must span a plane: the core's rigid fit, which each control step makes of it,
    refuses one on a line (the rotation of the grasp about it would be free)."""
    from shapeservo import _core

    pts = np.ascontiguousarray(_rest_points(t, ids))
    try:
        _core.rigid_fit(pts, pts)
    except InputError:
        where = (
            f"the {t.rows} x {t.cols} grid (particle r * cols + c is at row r, column c: patch ids follow the grid's "
            "rows and cols)"
            if t.kind == "grid"
            else "the template's points"
        )
        raise InputError(
            f"{name} = {list(ids)}: its particles lie on one line of {where}; a gripped patch needs 3 "
            "particles not on one line"
        ) from None


def _patches(f: ScenarioFile, t: TemplateSpec) -> tuple[tuple[ArmSpec, ...], tuple[FixedPatchSpec, ...]]:
    n = t.n
    arms = tuple(
        ArmSpec(
            name=a.name,
            robot=a.robot,
            world_from_base=a.world_from_base.transform(),
            patch=_ids_in_range(f"arms[{i}].patch", a.patch, n),
            patch_from_ee=a.patch_from_ee.transform(),
            q_seed=None if a.q_seed is None else tuple(a.q_seed),
        )
        for i, a in enumerate(f.arms)
    )
    fixed = tuple(
        FixedPatchSpec(p.name, _ids_in_range(f"fixed_patches[{i}].patch", p.patch, n))
        for i, p in enumerate(f.fixed_patches)
    )
    names = [a.name for a in arms] + [p.name for p in fixed]
    if len(set(names)) != len(names):
        raise InputError(f"arm and patch names must be unique, got {names}")
    all_ids = [i for a in arms for i in a.patch] + [i for p in fixed for i in p.patch]
    if len(set(all_ids)) != len(all_ids):
        raise InputError("patches overlap: a particle belongs to two patches")
    for i, a in enumerate(arms):
        _check_grasp(f"arms[{i}].patch", a.patch, t)
    return arms, fixed


def _configs(
    f: ScenarioFile, names: list[str], fixed: tuple[FixedPatchSpec, ...], goal: ConfigSpec | None
) -> dict[str, ConfigSpec]:
    out = {} if goal is None else {"desired": goal}
    for which in ("initial", "desired") if goal is None else ("initial",):
        cfg = getattr(f, which)
        for nm in names:
            if nm not in cfg.patches:
                raise InputError(f"missing key {which}.patches.{nm}")
        extra = sorted(set(cfg.patches) - set(names))
        if extra:
            raise InputError(f"unknown key {which}.patches.{extra[0]} (no arm or fixed patch of that name)")
        out[which] = ConfigSpec({nm: cfg.patches[nm].transform() for nm in names}, cfg.curvature)
    for p in fixed:
        moved = float(np.abs(out["initial"].patches[p.name] - out["desired"].patches[p.name]).max())
        if goal is None and moved > 1e-9:
            raise InputError(f"desired.patches.{p.name}: a world-fixed patch cannot move from its initial pose")
        if goal is not None and moved > _FIXED_TOL:
            raise InputError(
                f"desired.shape: the world-fixed patch {p.name!r} is not where it is in [initial] (a difference of "
                f"{moved:.3g} in its pose matrix; at most {_FIXED_TOL:g})"
            )
    return out


def _world(f: ScenarioFile) -> WorldSpec:
    w = f.world
    mujoco = None
    if w.engine == "mujoco":
        from shapeservo.sim.world import engine_config

        mujoco = engine_config("mujoco", w.mujoco or {})
    elif w.mujoco is not None:
        raise InputError("world.mujoco is given but world.engine = 'pbd'; set world.engine = \"mujoco\"")
    return WorldSpec(w.engine, w.relax_iters, w.relax_eps, w.solver_iters, mujoco)


def _vary(f: ScenarioFile, world: WorldSpec) -> VarySpec:
    v: VaryTable = f.vary
    moves = v.desired_position_m > 0 or v.desired_rotation_deg > 0
    if moves and f.desired.shape is not None:
        raise InputError(
            "vary.desired_position_m / vary.desired_rotation_deg move the [desired] patch poses, "
            "but [desired] is a goal shape (desired.shape): give [desired.patches] to vary them"
        )
    if v.true_bending is not None and world.engine != "pbd":
        raise InputError(
            f"vary.true_bending draws the PBD world's β, but world.engine = {world.engine!r} takes its stiffness "
            "from [world.mujoco]: sweep its keys with --set instead"
        )
    bending = None if v.true_bending is None else (v.true_bending[0], v.true_bending[1])
    return VarySpec(v.desired_position_m, v.desired_rotation_deg, bending, v.initial_position_m, v.initial_rotation_deg)


def parse_scenario(data: dict[str, Any], *, source: str = "", base_dir: str | Path | None = None) -> Scenario:
    """Checks a scenario given as a TOML-like dict and builds the :class:`Scenario`.

    ``base_dir``: the folder relative file names (``[desired] shape``) are read from (default: the current one).
    """
    f = validate(data)
    tmpl = _template(f)
    if f.noise.matches[1] > tmpl.n:  # was cut to the particle count without a word
        raise InputError(
            f"noise.matches = {f.noise.matches}: at most {tmpl.n} matches per frame (the template's particles)"
        )
    arms, fixed = _patches(f, tmpl)
    goal = None
    if f.desired.shape is not None:
        from shapeservo.goal import goal_config

        path = Path(f.desired.shape) if base_dir is None else Path(base_dir) / f.desired.shape
        goal = goal_config(path, tmpl, [(a.name, a.patch) for a in arms] + [(p.name, p.patch) for p in fixed])
    configs = _configs(f, [a.name for a in arms] + [p.name for p in fixed], fixed, goal)
    world = _world(f)
    if f.control.method == "predictive":  # it plans every step of its excursions
        from shapeservo.predictive import check_step_limits

        check_step_limits(f.control.max_step_m, f.control.max_step_rad, prefix="control.")
    return Scenario(
        name=f.name,
        description=f.description,
        template=tmpl,
        camera_K=f.camera.matrix(),
        image_size=(f.camera.width, f.camera.height),
        world_from_camera=f.camera.world_from_camera.transform(),
        sigma_px=f.noise.sigma_px,
        matches=(f.noise.matches[0], f.noise.matches[1]),
        init_frames=f.noise.init_frames,
        arms=arms,
        fixed_patches=fixed,
        initial=configs["initial"],
        desired=configs["desired"],
        control=_spec(ControlSpec, f.control),
        tracker=_spec(TrackerSpec, f.tracker),
        world=world,
        vary=_vary(f, world),
        iterations=f.iterations,
        seed=f.seed,
        tolerance_mm=f.tolerance_mm,
        source=source,
    )
