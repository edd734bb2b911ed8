"""One message for a pydantic ``ValidationError`` of a TOML file (a scenario, a cell): the first bad key and its value.

``describe`` names the key path (``control.lam``, ``arms[1].patch``) and what is wrong with its value
in the file's terms (a number, a table, a range), and says how many other problems there are; when
the first problem is a missing key, every missing key is listed at once (a new file often lacks
several tables).
"""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

__all__ = ["describe"]


def _key(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


_WANT = {
    "float_type": "must be a number",
    "finite_number": "must be a finite number",
    "int_type": "must be an integer",
    "string_type": "must be a string",
    "list_type": "must be a list",
    "dict_type": "must be a table",
    "model_type": "must be a table",
    "dataclass_type": "must be a table",
    "bool_type": "must be true or false",
}


def _message(err: Any, whole: str) -> str:
    loc, kind, value = tuple(err["loc"]), err["type"], err.get("input")
    key = _key(loc)
    if kind == "extra_forbidden":
        return f"unknown key {key} = {value!r}"
    if kind == "missing":
        return f"missing key {key}"
    if kind in _WANT:
        return f"{key} = {value!r} {_WANT[kind]}"
    if kind == "value_error":
        what = str(err["ctx"]["error"])
        if isinstance(value, dict):  # a check of a whole table
            return f"{key or whole}: {what}"
        return f"{key} = {value!r} {what}"
    bound = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}
    if kind in bound:
        limit = next(iter(err["ctx"].values()))
        return f"{key} = {value!r} is out of range: must be {bound[kind]} {limit}"
    if kind in ("too_short", "too_long"):
        return f"{key} = {value!r} has the wrong length: {err['msg'].lower()}"
    if kind == "literal_error":
        return f"{key} = {value!r} must be one of {err['ctx']['expected']}"
    return f"{key} = {value!r}: {err['msg']}"


def describe(exc: ValidationError, whole: str) -> str:
    """The message of ``exc``: its first error, every missing key if that is one, and the count of the others;
    ``whole`` names the file's top level (``scenario``, ``cell``) where a check of it failed."""
    errors = exc.errors(include_url=False)
    missing = [_key(tuple(e["loc"])) for e in errors if e["type"] == "missing"]
    if errors[0]["type"] == "missing" and len(missing) > 1:
        more = len(errors) - len(missing)
        return f"missing keys {', '.join(missing)}" + (f" (and {more} more)" if more else "")
    return _message(errors[0], whole) + (f" (and {len(errors) - 1} more)" if len(errors) > 1 else "")
