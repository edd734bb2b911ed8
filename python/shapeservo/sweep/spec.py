"""What a sweep runs: seed ranges, ``--set KEY=V1,V2`` assignments, their cartesian product, checked up front.

A sweep is the cartesian product of the ``--set`` values, times the seeds. Every
combination is validated through :func:`shapeservo.scenario.load_scenario` (the
scenario's own validator) before anything runs, so a bad key or value is refused
with the combination named, never discovered half-way through a study.

Values follow TOML rules (``tomllib`` on ``v = [VALUES]``): ``0.2`` is a float, ``3``
an integer, ``true`` a boolean, ``"fsi"`` a string (quoted), ``[1, 10]`` an array;
commas inside brackets or quotes do not split values.

Reading the scenario document, parsing seeds and ``--set`` values and naming the run
folders import nothing heavy (the resume of a finished sweep needs only these); the
validator (pydantic, Pinocchio) is imported when a scenario is validated.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import sys
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from shapeservo._io import as_path, is_file, toml_document
from shapeservo.errors import InputError

if TYPE_CHECKING:
    from shapeservo.scenario import Scenario

__all__ = [
    "MAX_RUNS",
    "Combination",
    "ScenarioSource",
    "SetSpec",
    "combinations",
    "parse_seeds",
    "parse_set",
    "read_scenario",
    "resolve_scenario",
    "run_folder",
]

#: Most runs in one sweep (combinations x seeds): a million 60 ms a4-sheet runs are 8 CPU-hours;
#: every run is listed (its folder, its spec) before the first starts.
MAX_RUNS = 1_000_000
#: The largest seed (that of a scenario file).
SEED_MAX = 2**63 - 1
_RESERVED = {"seed": "cannot be swept (use --seeds)", "name": "cannot be swept (a sweep keeps the scenario's name)"}
_SAFE = re.compile(r"[^A-Za-z0-9._=+-]")
_SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"  # the built-ins (a plain folder of the package)


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0-99"``, ``"7"``, ``"0-9,20-29"`` -> the seeds in order; refuses empty, reversed, repeated or bad
    parts, and more than :data:`MAX_RUNS` seeds (before listing them)."""
    ranges: list[range] = []
    parts = [p.strip() for p in str(text).split(",")]
    if not text or not text.strip() or any(not p for p in parts):
        raise InputError(f"--seeds {text!r}: give seeds as N, A-B (inclusive) or a comma list of them, e.g. 0-99")
    for part in parts:
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
        if m is None:
            raise InputError(f"--seeds {text!r}: {part!r} is not N or A-B with non-negative integers A <= B")
        lo = int(m.group(1))
        hi = lo if m.group(2) is None else int(m.group(2))
        if hi < lo:
            raise InputError(f"--seeds {text!r}: the range {part!r} is reversed (A-B needs A <= B)")
        if hi > SEED_MAX:
            raise InputError(f"--seeds {text!r}: seed {hi} is beyond the largest seed, {SEED_MAX}")
        ranges.append(range(lo, hi + 1))
    count = sum(len(r) for r in ranges)
    if count > MAX_RUNS:
        raise InputError(f"--seeds {text!r}: {count:,} seeds, more than a sweep's {MAX_RUNS:,} runs")
    seeds = tuple(s for r in ranges for s in r)
    twice = first_repeat(seeds)
    if twice is not None:
        raise InputError(f"--seeds {text!r}: seed {twice} is given twice")
    return seeds


def whole(name: str, value: Any) -> int:
    """``value`` as an int: an int or a NumPy integer (``operator.index``), never a bool, a float (2.9 was
    truncated to 2) or a string; without importing NumPy (a finished sweep given again imports nothing)."""
    import operator

    if isinstance(value, bool) or type(value).__name__ == "bool_":
        raise InputError(f"{name} must be an integer, got {value!r} (bool)")
    try:
        return operator.index(value)
    except TypeError:
        raise InputError(f"{name} must be an integer, got {value!r} ({type(value).__name__})") from None


def first_repeat(seeds: Sequence[int]) -> int | None:
    """The first seed that ``seeds`` holds twice, or None (one pass)."""
    seen: set[int] = set()
    for s in seeds:
        if s in seen:
            return s
        seen.add(s)
    return None


@dataclass(frozen=True)
class SetSpec:
    """One ``--set KEY=V1,V2,...``: a dotted scenario key and its values (TOML-parsed)."""

    key: str
    values: tuple[Any, ...]


#: The longest combination folder name: a long one keeps its start and gets a hash of the whole.
MAX_NAME = 160


def parse_set(text: str, *, reserved: Mapping[str, str] = _RESERVED) -> SetSpec:
    """``"control.lam=0.2,0.3"`` -> ``SetSpec("control.lam", (0.2, 0.3))``; ``reserved`` keys are refused."""
    key, sep, rhs = str(text).partition("=")
    key = key.strip()
    if sep and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.]*", key) and any(p.isdigit() for p in key.split(".")):
        raise InputError(  # "arms.0.name" read as "not a dotted key"
            f"--set {key}: an entry of an array of tables ([[arms]]) cannot be set; edit the scenario file"
        )
    if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*", key):
        raise InputError(f"--set {text!r} must be KEY=VALUE[,VALUE...] with a dotted key, e.g. control.lam=0.2,0.3")
    if key in reserved:
        raise InputError(f"--set {key}: {reserved[key]}")
    if not rhs.strip():
        raise InputError(f"--set {key}= has no value")
    try:
        values = tuple(tomllib.loads(f"v = [{rhs}]")["v"])
    except tomllib.TOMLDecodeError as exc:
        raise InputError(
            f"--set {key}={rhs}: values must be TOML (numbers, true/false, quoted strings, [arrays]): {exc}"
        ) from None
    if not values:
        raise InputError(f"--set {key}= has no value")
    same = [(i, j) for i in range(len(values)) for j in range(i) if _equal(values[i], values[j])]
    if same:  # 0, 0.0 and -0.0 too: three runs of one experiment
        i, j = same[0]
        raise InputError(f"--set {key}: values {_toml_text(values[j])} and {_toml_text(values[i])} are the same value")
    return SetSpec(key, values)


def _equal(a: Any, b: Any) -> bool:
    """Whether two --set values are one value: equal numbers (0 and 0.0 and -0.0), else equal as TOML text."""
    number = (int, float)
    if isinstance(a, number) and isinstance(b, number) and not isinstance(a, bool) and not isinstance(b, bool):
        return a == b
    return _toml_text(a) == _toml_text(b)


def _toml_text(value: Any) -> str:
    """A value as TOML writes it (compact): the text used in combination names."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ",".join(_toml_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}={_toml_text(v)}" for k, v in value.items()) + "}"
    return repr(value)


@dataclass(frozen=True)
class Combination:
    """One point of the grid: ``(key, value)`` pairs in ``--set`` order (empty: the scenario as it is)."""

    assignments: tuple[tuple[str, Any], ...] = ()

    @property
    def label(self) -> str:
        """Human-readable: ``control.lam=0.2 noise.sigma_px=0`` (``default`` without assignments)."""
        return " ".join(f"{k}={_toml_text(v)}" for k, v in self.assignments) or "default"

    @property
    def name(self) -> str:
        """The folder name under ``runs/``: the label made file-name safe (a short hash added if that changed it)."""
        raw = "__".join(f"{k}={_toml_text(v)}" for k, v in self.assignments) or "default"
        safe = _SAFE.sub("_", raw)
        if len(safe) > MAX_NAME:  # a file name has at most 255 bytes (a 300-letter value: ENAMETOOLONG mid-sweep)
            safe = safe[: MAX_NAME - 9]
        if safe != raw:
            safe += "-" + hashlib.sha256(raw.encode()).hexdigest()[:8]
        return safe

    def overrides(self) -> dict[str, Any]:
        """The nested override table for :func:`load_scenario` (``a.b=1`` -> ``{"a": {"b": 1}}``)."""
        out: dict[str, Any] = {}
        for key, value in self.assignments:
            *parents, leaf = key.split(".")
            node = out
            for p in parents:
                node = node.setdefault(p, {})
            node[leaf] = value
        return out


def run_folder(combination: Combination, seed: int) -> str:
    """The folder of one run, relative to the sweep folder: ``runs/<combination>/seed-N``."""
    return f"runs/{combination.name}/seed-{seed}"


def combinations(sets: Sequence[SetSpec]) -> list[Combination]:
    """The cartesian product of the ``--set`` values, first key slowest; ``[Combination()]`` without sets.
    More than :data:`MAX_RUNS` combinations are refused before they are listed."""
    keys = [s.key for s in sets]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise InputError(f"--set {dup[0]} is given twice; give all its values in one --set {dup[0]}=V1,V2")
    count = math.prod(len(s.values) for s in sets)
    if count > MAX_RUNS:
        raise InputError(f"the --set values make {count:,} combinations, more than a sweep's {MAX_RUNS:,} runs")
    return [
        Combination(tuple(zip(keys, values, strict=True))) for values in itertools.product(*(s.values for s in sets))
    ]


@dataclass(frozen=True)
class ScenarioSource:
    """The scenario a sweep starts from: its name or path, its TOML document and a fingerprint of it."""

    source: str
    document: Mapping[str, Any]

    @property
    def fingerprint(self) -> str:
        """sha256 of the document (keys sorted) and of the files it names (``[desired] shape``): changes when
        any value or such a file does, not with comments or layout (a goal file replaced between two runs
        of a sweep had its runs pooled with the earlier ones)."""
        digest = hashlib.sha256(json.dumps(self.document, sort_keys=True, default=str).encode())
        desired = self.document.get("desired")
        shape = desired.get("shape") if isinstance(desired, Mapping) else None
        if isinstance(shape, str):
            base = Path(self.source).parent if Path(self.source).is_file() else Path()
            try:
                digest.update(hashlib.sha256((base / shape).read_bytes()).digest())
            except OSError:  # the scenario's own check names the missing file
                digest.update(b"missing")
        return digest.hexdigest()

    def leaf_keys(self) -> list[str]:
        """The dotted keys of every value in the document's tables (arrays of tables such as ``[[arms]]`` excluded)."""
        return sorted(_leaves(self.document, ""))

    def load(self, combo: Combination) -> Scenario:
        """The validated scenario of ``combo``; a refused value names the combination."""
        from shapeservo.scenario import load_scenario

        try:
            return load_scenario(self.source, overrides=combo.overrides())
        except InputError as exc:
            raise InputError(f"combination {combo.label}: {exc}") from exc


def _leaves(table: Mapping[str, Any], prefix: str) -> list[str]:
    out = []
    for k, v in table.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            out.extend(_leaves(v, path + "."))
        elif not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
            out.append(path)
    return out


def resolve_scenario(name_or_path: str | Path) -> ScenarioSource:
    """:func:`read_scenario`, then the scenario validated unchanged (before any override is looked at)."""
    from shapeservo.scenario import load_scenario

    source = read_scenario(name_or_path)
    load_scenario(source.source)
    return source


def read_scenario(name_or_path: str | Path) -> ScenarioSource:
    """Reads a built-in scenario (by name) or a TOML file (by path) as a document, not validated."""
    src = str(as_path(name_or_path, "scenario (a built-in name or a TOML file)"))
    path = Path(src)
    if src.endswith(".toml") or is_file(path):
        if not is_file(path):
            raise InputError(f"scenario file not found: {src}")
        raw = path.read_bytes()
        src = str(path.resolve())
    elif "/" not in src and is_file(builtin := _SCENARIOS / f"{src}.toml"):
        raw = builtin.read_bytes()
    else:
        from shapeservo.scenario import builtin_names

        raise InputError(f"unknown built-in scenario {src!r}; available: {', '.join(builtin_names())}")
    return ScenarioSource(src, toml_document(raw, src))


def schema_keys() -> list[str]:
    """The dotted keys of the scenario schema's tables (when the schema is pydantic models), defaults included.

    Fields holding arrays of tables (``[[arms]]``) or free-form tables (``world.mujoco``) are not expanded.
    """
    try:
        from pydantic import BaseModel

        from shapeservo.scenario_schema import ScenarioFile
    except ImportError:  # pragma: no cover - a schema of another kind
        return []

    def model_of(annotation: Any) -> type[BaseModel] | None:
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            return annotation
        inner = [model_of(a) for a in typing.get_args(annotation) if a is not type(None)]
        return inner[0] if typing.get_origin(annotation) in (typing.Union, types.UnionType) and inner else None

    def walk(model: type[BaseModel], prefix: str) -> list[str]:
        out = []
        for name, info in model.model_fields.items():
            sub = model_of(info.annotation)
            out.extend(walk(sub, f"{prefix}{name}.") if sub is not None else [f"{prefix}{name}"])
        return out

    return walk(ScenarioFile, "")


def check_keys(source: ScenarioSource, sets: Sequence[SetSpec]) -> None:
    """Refuses a ``--set`` key the scenario does not have, naming it and listing the valid keys.

    Valid: a key of the scenario's document or of the schema (optional keys with defaults
    included), or one the validator accepts (e.g. ``rpy_deg`` of a pose given by ``position``).
    """
    from shapeservo.scenario import load_scenario

    known = set(source.leaf_keys()) | set(schema_keys())
    for s in sets:
        if s.key in known:
            continue
        probe = Combination(((s.key, s.values[0]),))
        try:
            load_scenario(source.source, overrides=probe.overrides())
        except InputError:
            valid = ", ".join(k for k in sorted(known) if k not in _RESERVED)
            raise InputError(f"--set {s.key}: unknown scenario key; valid keys: {valid}") from None
