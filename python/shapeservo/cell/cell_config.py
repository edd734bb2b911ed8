"""The cell file (TOML) of ``shapeservo servo``: camera source, robot links, safety limits, loop rate.

The geometry, the template, the patches, the tracker and controller parameters and the desired
configuration come from a scenario (``scenario = "a4-sheet"`` or a scenario file, see
docs/simulation.md); the cell file says where the real things are::

    name = "my-cell"
    scenario = "my-sheet.toml"        # template, arms (models, bases, patches), desired configuration
    loop_rate_hz = 10.0               # velocity limits are checked on this period
    iterations = 400                  # most loop iterations (default: the scenario's)
    max_lost_frames = 5               # lost frames in a row (nothing commanded) before the run stops

    [camera]
    source = 0                        # "sim" (rendered), a camera index, a video/folder path or a URL
    intrinsics = "camera.yaml"        # shapeservo calibrate (default: the scenario's camera)
    handeye = "handeye.json"          # shapeservo calibrate-handeye, eye-to-hand (default: the scenario's)
    frame_timeout_s = 0.5             # a frame later than this stops the loop

    [desired]
    image = "desired.png"             # the desired configuration seen by the camera (an image or a folder)

    [[links]]
    address = "tcp://192.168.1.10:5555"   # or "sim": the reference server on 127.0.0.1, started here
    arms = ["left"]
    keys = "keys"                     # a `shapeservo cell-keys` folder (client.key_secret, server.key)
    deadline_s = 0.05                 # a reply later than this stops the loop

    [safety.arms.left]                # every joint of every arm: rad, rad/s
    lower = [...]; upper = [...]; velocity = [...]
    [safety.workspace.left]           # the gripper's box, world frame, m
    lower = [-0.5, -0.4, 0.1]; upper = [0.1, 0.4, 0.8]

Every table refuses unknown keys; errors name the key and the value.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from shapeservo._schema_errors import describe
from shapeservo.errors import InputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["BUILTIN_CELLS", "CellFile", "load_cell_file"]

BUILTIN_CELLS = {"sim-a4-sheet": Path(__file__).parent / "cells" / "sim-a4-sheet.toml"}

_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)
Positive = Annotated[float, Field(gt=0.0)]
Name = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]


#: The slowest loop a cell runs (one iteration per 1,000 s) and the most matches a camera frame may give.
MIN_LOOP_RATE_HZ = 1e-3
MAX_MATCHES = 1_000_000
MatchCount = Annotated[int, Field(ge=1, le=MAX_MATCHES)]


class _Table(BaseModel):
    model_config = _STRICT


class CameraTable(_Table):
    source: str | Annotated[int, Field(ge=0)]
    intrinsics: str | None = None
    handeye: str | None = None
    frame_timeout_s: Positive = 0.5
    matches: Annotated[list[Annotated[int, Field(ge=1, le=MAX_MATCHES)]], Field(min_length=2, max_length=2)] | None = (
        None
    )
    jitter_px: Annotated[float, Field(ge=0.0)] = 0.0

    @field_validator("matches")
    @classmethod
    def _order(cls, m: list[int] | None) -> list[int] | None:
        if m is not None and m[0] > m[1]:  # drew from an empty range: a ValueError traceback in the loop
            raise ValueError("must be [min, max] with min <= max")
        return m


class DesiredTable(_Table):
    image: str | None = None


class LinkTable(_Table):
    address: str
    arms: Annotated[list[Name], Field(min_length=1)]
    keys: str | None = None
    deadline_s: Positive = 0.05
    heartbeat_s: Positive = 0.25


#: The widest joint limit (rad or m) and workspace bound (m) a cell may give: beyond them the safety layer
#: would check nothing (limits of 1e300 were accepted).
MAX_JOINT_LIMIT = 100.0
MAX_WORKSPACE_M = 100.0
JointLimit = Annotated[float, Field(ge=-MAX_JOINT_LIMIT, le=MAX_JOINT_LIMIT)]
WorkspaceBound = Annotated[float, Field(ge=-MAX_WORKSPACE_M, le=MAX_WORKSPACE_M)]


class ArmLimitsTable(_Table):
    lower: list[JointLimit]
    upper: list[JointLimit]
    velocity: list[Annotated[float, Field(gt=0.0, le=MAX_JOINT_LIMIT)]]


class BoxTable(_Table):
    lower: Annotated[list[WorkspaceBound], Field(min_length=3, max_length=3)]
    upper: Annotated[list[WorkspaceBound], Field(min_length=3, max_length=3)]


class SafetyTable(_Table):
    arms: dict[Name, ArmLimitsTable]
    workspace: dict[Name, BoxTable]


class CellFile(_Table):
    name: Name
    description: str = ""
    scenario: str
    loop_rate_hz: Annotated[float, Field(ge=MIN_LOOP_RATE_HZ, le=1000.0)]  # 1e-300 overflowed time.sleep
    iterations: Annotated[int, Field(ge=1, le=10_000_000)] | None = None
    seed: Annotated[int, Field(ge=0)] = 0
    max_lost_frames: Annotated[int, Field(ge=0, le=1000)] = 5
    camera: CameraTable
    desired: DesiredTable = DesiredTable()
    links: Annotated[list[LinkTable], Field(min_length=1)]
    safety: SafetyTable


def load_cell_file(name_or_path: str | Path) -> tuple[CellFile, Path]:
    """The checked cell file (a built-in name or a path) and the folder its relative paths start from."""
    path = BUILTIN_CELLS.get(str(name_or_path), Path(name_or_path))
    if not path.is_file():
        known = ", ".join(BUILTIN_CELLS)
        raise InputError(f"cell {str(name_or_path)!r}: no such file and not a built-in cell ({known})")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"cell file {path}: cannot read it ({exc})") from None
    try:
        return CellFile.model_validate(data), path.parent
    except ValidationError as exc:
        raise InputError(f"cell file {path}: {describe(exc, 'cell')}") from None
