"""The World protocol: the true object of a simulated run, and the factory that builds one per engine.

A world holds the TRUE object (its own template, its own physics) and moves it quasi-statically: the
loop commands the robots, the world sets the gripped particles from the grippers' poses and runs until
the object is at rest (:meth:`World.settle`). Tracking and control never see the world, only the
camera's view of it. Two engines implement the protocol: ``"pbd"`` (:mod:`shapeservo.sim.pbd_world`,
the template's own particle system with the true β) and ``"mujoco"``
(:mod:`shapeservo.sim.mujoco_world`, a MuJoCo flex shell of a named material; optional extra
``shapeservo[mujoco]``). Each engine module exposes one class with the constructor of
:func:`make_world` (keyword arguments), a classmethod ``equilibrium`` (same arguments plus
``known_points``) used for the initial and desired true shapes, and optionally a classmethod
``parse_config(table: dict) -> object`` that checks the scenario's ``[world.ENGINE]`` table (raising
:class:`~shapeservo.errors.InputError` naming ``world.ENGINE.key`` and the value); its result is
``config.mujoco`` (for engine ``"mujoco"``) in the ``config`` the world receives.

All positions are in the camera frame, metres; ``camera_from_world`` (4x4) tells a world with gravity
where down is (world -z).
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from shapeservo._validate import FloatArray, IntArray
from shapeservo.errors import InputError

if TYPE_CHECKING:
    from shapeservo.camera import Camera
    from shapeservo.template import Template

__all__ = ["ENGINES", "SettleInfo", "World", "engine_config", "equilibrium", "make_world"]


@dataclass(frozen=True)
class SettleInfo:
    """How one :meth:`World.settle` went.

    Attributes:
        steps: solver iterations (PBD) or physics steps (MuJoCo) run.
        sim_time_s: simulated time elapsed (0 for a quasi-static solver without time, like PBD).
        settled: the engine's rest criterion was met within its budget.
        wall_ms: wall-clock time of the call.
    """

    steps: int
    sim_time_s: float
    settled: bool
    wall_ms: float


class World(Protocol):
    """The true object of a simulated run (see the module docstring)."""

    template: Template
    """The TRUE object's template (particle count, triangles)."""

    @property
    def shape(self) -> FloatArray:
        """The current true particle positions (n, 3), camera frame, metres (a copy)."""
        ...

    def settle(self, known_points: FloatArray) -> SettleInfo:
        """Moves the pinned particles (``pinned_ids`` order, camera frame) to ``known_points`` and runs the
        world until it is quasi-static.

        Raises:
            WorldError: the world blew up (non-finite or exploding velocities).
        """
        ...


# engine name -> (module, class, the PyPI package the module needs or None)
ENGINES: dict[str, tuple[str, str, str | None]] = {
    "pbd": ("shapeservo.sim.pbd_world", "PbdWorld", None),
    "mujoco": ("shapeservo.sim.mujoco_world", "MujocoWorld", "mujoco"),
}


def _engine_class(engine: str) -> Any:
    if engine not in ENGINES:
        raise InputError(f"world.engine = {engine!r} must be one of {sorted(ENGINES)}")
    module, cls, needs = ENGINES[engine]
    try:
        return getattr(importlib.import_module(module), cls)
    except ModuleNotFoundError as exc:
        if needs is not None and exc.name is not None and exc.name.split(".")[0] == needs:
            raise InputError(
                f'world.engine = {engine!r} needs the {needs!r} package: pip install "shapeservo[{engine}]"'
            ) from exc
        if exc.name == module:
            raise InputError(f"world.engine = {engine!r} is not available in this build ({module} is missing)") from exc
        raise


def engine_config(engine: str, table: dict[str, Any]) -> Any:
    """The engine's own ``[world.ENGINE]`` table, checked by its class's ``parse_config`` (key path in errors)."""
    cls = _engine_class(engine)
    parse = getattr(cls, "parse_config", None)
    return table if parse is None else parse(table)


def make_world(
    engine: str,
    *,
    template: Template,
    camera: Camera,
    camera_from_world: FloatArray,
    start_shape: FloatArray,
    pinned_ids: IntArray,
    patch_groups: Sequence[IntArray],
    config: Any,
) -> World:
    """A world of ``engine`` holding the true object at ``start_shape``.

    Args:
        engine: a key of :data:`ENGINES`.
        template: the TRUE template.
        camera: the simulated camera.
        camera_from_world: 4x4, the world frame (z up) in the camera frame.
        start_shape: (n, 3) the starting true shape, camera frame.
        pinned_ids: every held particle (arm patches in arm order, then the fixed patches).
        patch_groups: the particle ids of each gripped or fixed patch (same order, concatenated = pinned_ids).
        config: the scenario's ``[world]`` table (:class:`shapeservo.scenario.WorldSpec`).
    """
    cls = _engine_class(engine)
    world: World = cls(
        template=template,
        camera=camera,
        camera_from_world=camera_from_world,
        start_shape=start_shape,
        pinned_ids=pinned_ids,
        patch_groups=list(patch_groups),
        config=config,
    )
    return world


def equilibrium(
    engine: str,
    *,
    template: Template,
    camera: Camera,
    camera_from_world: FloatArray,
    start_shape: FloatArray,
    pinned_ids: IntArray,
    patch_groups: Sequence[IntArray],
    known_points: FloatArray,
    config: Any,
) -> FloatArray:
    """The engine's rest shape (n, 3) with the pinned particles at ``known_points``, found from ``start_shape``.

    Used for the true initial and desired shapes; a tighter rest criterion than :meth:`World.settle`'s.
    """
    shape: FloatArray = _engine_class(engine).equilibrium(
        template=template,
        camera=camera,
        camera_from_world=camera_from_world,
        start_shape=start_shape,
        pinned_ids=pinned_ids,
        patch_groups=list(patch_groups),
        known_points=known_points,
        config=config,
    )
    return shape
