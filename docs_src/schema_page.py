"""The scenario-file schema page, rendered from the pydantic models that validate a scenario.

Each table model gets a section (its docstring, then one row per key: type and bounds from
``model_json_schema()``, default or "required"); an index lists every key path of the file.
"""

from __future__ import annotations

import json
import typing
from collections.abc import Iterator
from typing import Any

from griffe_rst_roles import rst_to_markdown
from pydantic import BaseModel
from shapeservo.scenario_schema import ScenarioFile
from shapeservo.sim.mujoco_config import MujocoConfig

#: Tables that the scenario model keeps as a free table (``dict``) and checks with their own model later.
NESTED: dict[str, type[BaseModel]] = {"world.mujoco": MujocoConfig}

_BOUNDS = {"minimum": "≥", "exclusiveMinimum": ">", "maximum": "≤", "exclusiveMaximum": "<"}
_NAMES = {"number": "number", "integer": "integer", "string": "string", "boolean": "true/false", "null": ""}


def models_in(annotation: Any) -> Iterator[tuple[type[BaseModel], str]]:
    """The models inside a field's annotation, each with the key suffix that reaches it (``[]``, ``.NAME``)."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        yield annotation, ""
    elif origin is list:
        yield from ((m, "[]" + s) for m, s in models_in(args[0]))
    elif origin is dict:
        yield from ((m, ".NAME" + s) for m, s in models_in(args[1]))
    else:  # Optional, Union, Annotated
        for arg in args:
            yield from models_in(arg)


def walk(model: type[BaseModel], prefix: str = "") -> Iterator[tuple[str, type[BaseModel] | None]]:
    """``(key path, None)`` for every key of ``model`` and the tables below it, ``(path, model)`` per table."""
    for name, field in model.model_fields.items():
        path = f"{prefix}.{name}" if prefix else name
        yield path, None
        subs = list(models_in(field.annotation)) + ([(NESTED[path], "")] if path in NESTED else [])
        for sub, suffix in subs:
            yield path + suffix, sub
            yield from walk(sub, path + suffix)


def _type(s: dict[str, Any]) -> str:
    if "$ref" in s:
        name = s["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#{name.lower()})"
    if "anyOf" in s:
        return " or ".join(t for t in (_type(a) for a in s["anyOf"]) if t)
    if "const" in s or "enum" in s:
        return "one of " + ", ".join(f"`{json.dumps(v)}`" for v in s.get("enum", [s.get("const")]))
    kind = s.get("type", "any")
    if kind == "array":
        n = (s.get("minItems"), s.get("maxItems"))
        size = f"{n[0]} " if n[0] is not None and n[0] == n[1] else (f"≥ {n[0]} " if n[0] else "")
        return f"list of {size}{_type(s.get('items', {}))}".replace("list of 1 ", "list of ")
    if kind == "object":
        inner = s.get("additionalProperties")
        return f"table of NAME = {_type(inner)}" if isinstance(inner, dict) and inner else "table"
    bounds = ", ".join(f"{op} {s[k]}" for k, op in _BOUNDS.items() if k in s)
    return str(_NAMES.get(kind, kind)) + (f" ({bounds})" if bounds else "")


def _section(model: type[BaseModel], where: list[str]) -> Iterator[str]:
    schema = model.model_json_schema()
    required = set(schema.get("required", []))
    yield f"## {model.__name__}"
    yield ""
    yield rst_to_markdown(" ".join((model.__doc__ or "").split()))
    yield ""
    yield "At: " + ", ".join(f"`{w}`" for w in where) + "."
    yield ""
    yield "| key | type | default |"
    yield "|---|---|---|"
    for name, prop in schema.get("properties", {}).items():
        yield f"| `{name}` | {_kind(prop, [f'{w}.{name}' for w in where])} | {_default(prop, name in required)} |"
    yield ""


def _kind(prop: dict[str, Any], paths: list[str]) -> str:
    nested = [NESTED[p] for p in paths if p in NESTED]
    kind = f"[{nested[0].__name__}](#{nested[0].__name__.lower()})" if nested else _type(prop)
    return kind.replace("|", "\\|")


def _default(prop: dict[str, Any], required: bool) -> str:
    if required:
        return "required"
    if prop.get("default") is None:
        return "not set"
    if "$ref" in prop:
        return "the table's defaults"
    return f"`{json.dumps(prop['default'], ensure_ascii=False)}`"


def schema_page() -> str:
    """The whole page."""
    keys = [path for path, sub in walk(ScenarioFile) if sub is None]
    where: dict[type[BaseModel], list[str]] = {ScenarioFile: ["(top level)"]}
    for path, sub in walk(ScenarioFile):
        if sub is not None:
            where.setdefault(sub, []).append(path)
    lines = [
        "# The scenario file",
        "",
        "Generated at every documentation build from the pydantic models that check a scenario file",
        "(`shapeservo.scenario_schema`), so it cannot drift from the code. A scenario is a TOML file;",
        "[Simulation](simulation.md) explains what the keys do and shows the built-in scenarios. Every",
        "table refuses unknown keys and takes numbers strictly (no strings, no NaN); an error names",
        "the key path and the value.",
        "",
    ]
    for model, at in where.items():
        lines += _section(model, at)
    lines += ["## Every key", "", *(f"- `{path}`" for path in keys), ""]
    return "\n".join(lines)
