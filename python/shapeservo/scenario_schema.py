"""The scenario file's schema: one pydantic model per TOML table; errors become InputError naming the key.

Every table refuses unknown keys (``extra="forbid"``), takes numbers strictly (no strings, no
booleans for integers, no NaN or infinity) and checks ranges. :func:`validate` turns the first
pydantic error into an :class:`~shapeservo.errors.InputError` that names the key path
(``arms[0].patch``) and the value. Checks that need several tables (patch ids against the particle
count, names, overlaps) are done where the :class:`~shapeservo.scenario.Scenario` is built.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any, Literal

import numpy as np
import pinocchio as pin
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from shapeservo import _core
from shapeservo._schema_errors import describe
from shapeservo._validate import FloatArray, noise_within_image
from shapeservo.errors import InputError, ShapeServoError

__all__ = [
    "ArmTable",
    "CameraTable",
    "ConfigTable",
    "ControlTable",
    "DesiredTable",
    "FixedPatchTable",
    "LookAtPose",
    "NoiseTable",
    "Pose",
    "ScenarioFile",
    "TemplateTable",
    "TrackerTable",
    "VaryTable",
    "WorldTable",
    "validate",
]

CONTROL_METHODS = ("fsi", "predictive")
_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Positive = Annotated[float, Field(gt=0.0)]
NonNegative = Annotated[float, Field(ge=0.0)]
Bending = Annotated[float, Field(gt=0.0, le=1.0)]


#: The most loop iterations a run may ask for (a scenario's ``iterations``, ``simulate(iterations=)``).
MAX_ITERATIONS = 10_000_000


class _Table(BaseModel):
    model_config = _STRICT


class Pose(_Table):
    """A pose: ``matrix`` (4x4), or ``position`` (m) and ``rpy_deg`` (R = Rz(yaw) Ry(pitch) Rx(roll))."""

    matrix: list[list[float]] | None = None
    position: Vec3 | None = None
    rpy_deg: Vec3 | None = None

    @field_validator("matrix")
    @classmethod
    def _rigid(cls, m: list[list[float]] | None) -> list[list[float]] | None:
        if m is None:
            return m
        arr = np.array(m, dtype=np.float64) if all(len(r) == 4 for r in m) else np.zeros(0)
        if arr.shape != (4, 4):
            raise ValueError("must be a 4x4 matrix")
        try:
            _core.pose_error(arr)  # the core's SE(3) check
        except ShapeServoError as exc:
            raise ValueError(f"is not a rigid transform (SE(3)): {exc}") from None
        return m

    @model_validator(mode="after")
    def _one_form(self) -> Pose:
        if self.matrix is not None and (self.position is not None or self.rpy_deg is not None):
            raise ValueError("give matrix, or position and rpy_deg, not both")
        return self

    def transform(self) -> FloatArray:
        """The 4x4 matrix."""
        if self.matrix is not None:
            return np.array(self.matrix, dtype=np.float64)
        t = np.eye(4)
        t[:3, :3] = pin.rpy.rpyToMatrix(*np.deg2rad(self.rpy_deg or [0.0, 0.0, 0.0]))
        t[:3, 3] = self.position or [0.0, 0.0, 0.0]
        return t


class LookAtPose(Pose):
    """A :class:`Pose`, or ``eye`` and ``target`` (m) with ``up`` (default world z): a camera looking at target."""

    eye: Vec3 | None = None
    target: Vec3 | None = None
    up: Vec3 = [0.0, 0.0, 1.0]

    @model_validator(mode="after")
    def _look_at(self) -> LookAtPose:
        if (self.eye is None) != (self.target is None):
            raise ValueError("give eye and target together")
        if self.eye is not None and (self.matrix is not None or self.position is not None):
            raise ValueError("give eye/target, or matrix, or position/rpy_deg")
        if self.eye is not None:
            z, x = self._axes()
            if np.linalg.norm(z) < 1e-9 or np.linalg.norm(x) < 1e-9:
                raise ValueError("eye, target and up must not be aligned")
        return self

    def _axes(self) -> tuple[FloatArray, FloatArray]:
        z = np.subtract(np.asarray(self.target, dtype=np.float64), np.asarray(self.eye, dtype=np.float64))
        return z, np.cross(z, self.up)

    def transform(self) -> FloatArray:
        if self.eye is None:
            return super().transform()
        z, x = self._axes()
        z, x = z / np.linalg.norm(z), x / np.linalg.norm(x)
        t = np.eye(4)
        t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, np.cross(z, x), z, self.eye
        return t


#: the largest ratio of a grid cell's sides (a ribbon 1 m by 1 cm sampled 8 x 8 has 100)
_MAX_CELL_RATIO = 1000.0


class TemplateTable(_Table):
    """``[template]``: a grid (rows, cols, width, height in m) or explicit points (and triangles); both β."""

    kind: Literal["grid", "points"] = "grid"
    rows: Annotated[int, Field(ge=2)] | None = None
    cols: Annotated[int, Field(ge=2)] | None = None
    width: Positive | None = None
    height: Positive | None = None
    points: Annotated[list[Vec3], Field(min_length=3)] | None = None
    triangles: list[Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=3, max_length=3)]] | None = None
    true_bending: Bending
    model_bending: Bending

    @model_validator(mode="after")
    def _kind(self) -> TemplateTable:
        need = ("rows", "cols", "width", "height") if self.kind == "grid" else ("points",)
        other = ("points", "triangles") if self.kind == "grid" else ("rows", "cols", "width", "height")
        for k in need:
            if getattr(self, k) is None:
                raise ValueError(f"kind = {self.kind!r} needs {k}")
        for k in other:
            if getattr(self, k) is not None:
                raise ValueError(f"kind = {self.kind!r} takes no {k}")
        if self.triangles and self.points and max(max(t) for t in self.triangles) >= len(self.points):
            raise ValueError(f"triangles: a vertex id is outside the points (0..{len(self.points) - 1})")
        if self.kind == "grid" and self.rows and self.cols and self.width and self.height:
            dx, dy = self.width / (self.cols - 1), self.height / (self.rows - 1)
            if max(dx, dy) > _MAX_CELL_RATIO * min(dx, dy):
                raise ValueError(
                    f"the grid's cells are {dx:.3g} x {dy:.3g} m (width / (cols - 1) by height / (rows - 1)): "
                    f"sides over {_MAX_CELL_RATIO:g} times apart make sliver triangles that hold no shape"
                )
        return self


class CameraTable(_Table):
    """``[camera]``: ``K`` (3x3) or ``f_px`` (principal point at the image centre), image size, pose."""

    K: list[list[float]] | None = None
    f_px: Positive | None = None
    width: Annotated[int, Field(ge=1, le=MAX_IMAGE_SIDE_PX)] = 640  # 1e8 asked --perception images for 179 GiB
    height: Annotated[int, Field(ge=1, le=MAX_IMAGE_SIDE_PX)] = 480
    world_from_camera: LookAtPose

    @field_validator("K")
    @classmethod
    def _k(cls, k: list[list[float]] | None) -> list[list[float]] | None:
        if k is not None and (
            len(k) != 3 or any(len(r) != 3 for r in k) or k[0][0] <= 0 or k[1][1] <= 0 or k[2] != [0, 0, 1]
        ):
            raise ValueError("must be a 3x3 matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with positive focal lengths")
        return k

    @model_validator(mode="after")
    def _one(self) -> CameraTable:
        if self.K is not None and self.f_px is not None:
            raise ValueError("give K or f_px, not both")
        return self

    def matrix(self) -> FloatArray:
        if self.K is not None:
            return np.array(self.K, dtype=np.float64)
        f = 600.0 if self.f_px is None else self.f_px
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0.0, 0.0, 1.0]])


class NoiseTable(_Table):
    """``[noise]``: pixel noise σ, [min, max] matches per iteration, frames averaged for the static views."""

    sigma_px: NonNegative
    matches: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]
    init_frames: Annotated[int, Field(ge=1, le=10_000)] = 1  # frames are kept until averaged: bounded

    @field_validator("matches")
    @classmethod
    def _order(cls, m: list[int]) -> list[int]:
        if m[0] > m[1]:
            raise ValueError("must be [min, max] with min <= max")
        return m


def _patch_size(ids: list[int]) -> list[int]:
    if len(ids) < 3:
        raise ValueError("is too small: a patch needs at least 3 particles")
    return ids


PatchIds = Annotated[list[Annotated[int, Field(ge=0)]], AfterValidator(_patch_size)]


class ArmTable(_Table):
    """``[[arms]]``: a robot holding one patch rigidly (``patch_from_ee``); its IK seed."""

    name: str
    robot: Literal["kuka_lwr", "panda"]
    world_from_base: Pose
    patch: PatchIds
    patch_from_ee: Pose = Pose()
    q_seed: list[float] | None = None


class FixedPatchTable(_Table):
    """``[[fixed_patches]]``: a patch held fixed in the world (used for tracking, not controlled)."""

    name: str
    patch: PatchIds


class ConfigTable(_Table):
    """``[initial]`` / ``[desired]``: every patch's world pose and the starting curvature (1/m)."""

    patches: dict[str, Pose]
    curvature: float = 0.0


class DesiredTable(ConfigTable):
    """``[desired]``: as ``[initial]``, or ``shape = "goal.npz"``: the goal's particle positions (world frame,
    metres; an array ``shape`` of (n, 3)), from which the patch poses follow."""

    patches: dict[str, Pose] | None = None  # type: ignore[assignment]
    shape: Annotated[str, Field(min_length=1)] | None = None

    @model_validator(mode="after")
    def _one(self) -> DesiredTable:
        if (self.patches is None) == (self.shape is None):
            raise ValueError("give patches or shape (a goal .npz), one of them")
        return self


class ControlTable(_Table):
    """``[control]``: the method and its parameters (see :class:`shapeservo.scenario.ControlSpec`)."""

    method: Literal[CONTROL_METHODS] = "predictive"  # type: ignore[valid-type]
    lam: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.2
    solver_iters: Annotated[int, Field(ge=0, le=100_000)] = 20
    eps_c: NonNegative = 0.02
    max_step_m: Positive = 0.01
    max_step_rad: Positive = 0.05


class TrackerTable(_Table):
    """``[tracker]``: Algorithm 1's budget, passes, ε (m), μ, and the divergence flag threshold (mm)."""

    max_iters: Annotated[int, Field(ge=1, le=10_000_000)] = 2000
    solver_iters: Annotated[int, Field(ge=1, le=100_000)] = 2
    eps: NonNegative = 1e-5
    damping: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.2
    divergence_mm: Positive = 100.0


class WorldTable(_Table):
    """``[world]``: the engine; PBD relaxation budget, RMS-velocity threshold (m) and passes; ``[world.mujoco]``."""

    engine: Literal["pbd", "mujoco"] = "pbd"
    relax_iters: Annotated[int, Field(ge=1, le=10_000_000)] = 5000
    relax_eps: NonNegative = 1e-8
    solver_iters: Annotated[int, Field(ge=1, le=100_000)] = 2
    mujoco: dict[str, Any] | None = None


class VaryTable(_Table):
    """``[vary]``: what each run's seed draws, so that runs over seeds are different experiments.

    Every arm's desired patch is moved by up to ``desired_position_m`` along each world axis
    (uniform) and turned about a uniformly random axis by up to ``desired_rotation_deg``
    (uniform in angle); ``initial_position_m`` and ``initial_rotation_deg`` do the same to the initial
    patch poses; the world's β is drawn log-uniformly in ``true_bending`` = [lo, hi].
    Nothing is drawn by default. See :mod:`shapeservo.sim.vary`.
    """

    desired_position_m: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    desired_rotation_deg: Annotated[float, Field(ge=0.0, le=180.0)] = 0.0
    initial_position_m: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    initial_rotation_deg: Annotated[float, Field(ge=0.0, le=180.0)] = 0.0
    true_bending: Annotated[list[Bending], Field(min_length=2, max_length=2)] | None = None

    @field_validator("true_bending")
    @classmethod
    def _range(cls, b: list[float] | None) -> list[float] | None:
        if b is not None and b[0] > b[1]:
            raise ValueError("must be [lo, hi] with lo <= hi")
        return b


def _file_name_safe(name: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]{0,63}", name):
        raise ValueError(
            "must be 1-64 letters, digits, '_', '-' or '.' (not first): it names the output folder runs/NAME-seedN"
        )
    return name


#: The largest image side a scenario's camera may have, pixels (a 16K sensor is 15,360 wide).
MAX_IMAGE_SIDE_PX = 32768


#: A scenario's name: it names the default output folder (runs/NAME-seedN), so no separators, no "..".
ScenarioName = Annotated[str, AfterValidator(_file_name_safe)]


class ScenarioFile(_Table):
    """The whole file: top-level keys and every table."""

    name: ScenarioName
    description: str = ""
    iterations: Annotated[int, Field(ge=1, le=MAX_ITERATIONS)] = 300
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
    tolerance_mm: Positive = 1.0
    template: TemplateTable
    camera: CameraTable
    noise: NoiseTable
    arms: Annotated[list[ArmTable], Field(min_length=1)]
    fixed_patches: list[FixedPatchTable] = []
    initial: ConfigTable
    desired: DesiredTable
    control: ControlTable = ControlTable()
    tracker: TrackerTable = TrackerTable()
    world: WorldTable = WorldTable()
    vary: VaryTable = VaryTable()

    @model_validator(mode="after")
    def _noise_within_the_image(self) -> ScenarioFile:
        size = (self.camera.width, self.camera.height)
        noise_within_image(f"noise.sigma_px = {self.noise.sigma_px:g}", self.noise.sigma_px, size)
        return self

    @model_validator(mode="after")
    def _tolerance_within_the_sheet(self) -> ScenarioFile:
        # 1e300 "converged" a run 145 mm from its goal after one iteration (and overflowed the error plot)
        t = self.template
        if t.width is not None and t.height is not None:  # a grid
            diagonal_m = math.hypot(t.width, t.height)
        else:
            corners = np.ptp(np.asarray(t.points or [[0.0, 0.0, 0.0]], dtype=float), axis=0)
            diagonal_m = float(np.linalg.norm(corners))
        if self.tolerance_mm > 1e3 * diagonal_m:
            raise ValueError(
                f"tolerance_mm = {self.tolerance_mm:g} exceeds the sheet's diagonal ({1e3 * diagonal_m:.0f} mm): "
                "a shape anywhere near the goal would meet it"
            )
        return self


def validate(data: Any) -> ScenarioFile:
    """The checked file; raises :class:`InputError` naming the first bad key and its value."""
    if not isinstance(data, dict):
        raise InputError(f"a scenario must be a table, got {type(data).__name__}")
    try:
        return ScenarioFile.model_validate(data)
    except ValidationError as exc:
        raise InputError(describe(exc, "scenario")) from None
