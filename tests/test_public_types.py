"""Every public function and method of the package carries type hints an editor can use.

Walks the public modules (no component starting with ``_``), each module's ``__all__`` (or its public
names defined there), their functions, and the methods, properties and dataclass fields of their classes,
and fails on a parameter or return without an annotation or annotated with a bare ``object`` (the whole
annotation or a member of a union such as ``object | None``), and on an ``np.ndarray`` without its dtype
anywhere in an annotation (``NDArray[np.float64]``, ``IntArray``, ... say what the array holds;
``NDArray[Any]`` says explicitly that any dtype is welcome). ``object`` inside a container
(``dict[str, object]`` for JSON-like records, ``Callable[[], object]`` for a result that is ignored) is
allowed: there it says "any value", which is what is meant. Dunder methods other than ``__init__`` and
``__call__`` are skipped (``__exit__(self, *exc: object)`` is the typeshed idiom).
"""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
from collections.abc import Callable, Iterator
from types import ModuleType
from typing import Any

import numpy as np
import shapeservo

_CHECKED_DUNDERS = {"__init__", "__call__"}


def _public_modules() -> list[ModuleType]:
    mods = [shapeservo]
    for info in pkgutil.walk_packages(shapeservo.__path__, "shapeservo."):
        if not any(part.startswith("_") for part in info.name.split(".")[1:]):
            mods.append(importlib.import_module(info.name))
    return mods


def _public_names(mod: ModuleType) -> list[str]:
    names = getattr(mod, "__all__", None)
    if names is not None:
        return list(names)
    return [n for n, v in vars(mod).items() if not n.startswith("_") and getattr(v, "__module__", None) == mod.__name__]


def _is_bare_object(annotation: Any) -> bool:
    """``object``, or a union with ``object`` as a member, written as a string or as a type."""
    if annotation is object:
        return True
    if not isinstance(annotation, str):
        return any(arg is object for arg in getattr(annotation, "__args__", ())) and _is_union(annotation)
    return _bare_in(ast.parse(annotation, mode="eval").body)


def _bare_ndarray(annotation: Any) -> bool:
    """``np.ndarray`` (or ``numpy.ndarray``) anywhere in a string annotation without type arguments."""
    if annotation is np.ndarray:
        return True
    if not isinstance(annotation, str):
        return False
    tree = ast.parse(annotation, mode="eval")
    subscripted = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Subscript)}
    return any(
        isinstance(n, ast.Attribute) and ast.unparse(n) in ("np.ndarray", "numpy.ndarray") and id(n) not in subscripted
        for n in ast.walk(tree)
    )


def _is_union(annotation: Any) -> bool:
    return type(annotation).__name__ in ("UnionType", "_UnionGenericAlias") or str(annotation).startswith(
        "typing.Optional"
    )


def _bare_in(node: ast.expr) -> bool:
    if isinstance(node, ast.Name | ast.Attribute):
        return ast.unparse(node) in ("object", "builtins.object")
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitOr):
        return _bare_in(node.left) or _bare_in(node.right)
    if isinstance(node, ast.Subscript) and ast.unparse(node.value).split(".")[-1] in ("Optional", "Union"):
        members = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
        return any(_bare_in(m) for m in members)
    return False


def _callables(mod: ModuleType) -> Iterator[tuple[str, Callable[..., Any], bool]]:
    """(qualified name, function, is a method taking self/cls) of every public callable of ``mod``."""
    for name in _public_names(mod):
        value = getattr(mod, name)
        if inspect.isfunction(value) and value.__module__ == mod.__name__:
            yield f"{mod.__name__}.{name}", value, False
        elif inspect.isclass(value) and value.__module__ == mod.__name__:
            yield from _methods(f"{mod.__name__}.{name}", value)


def _methods(qual: str, cls: type) -> Iterator[tuple[str, Callable[..., Any], bool]]:
    """The methods written in the class body (not those that dataclass or Protocol generate)."""
    source = inspect.getsourcefile(cls)
    for name, raw in vars(cls).items():
        if name.startswith("_") and name not in _CHECKED_DUNDERS:
            continue
        func = raw.fget if isinstance(raw, property) else getattr(raw, "__func__", raw)
        if inspect.isfunction(func) and inspect.getsourcefile(func) != source:
            continue
        if isinstance(raw, property):
            if raw.fget is not None:
                yield f"{qual}.{name}", raw.fget, True
        elif isinstance(raw, staticmethod):
            yield f"{qual}.{name}", raw.__func__, False
        elif isinstance(raw, classmethod):
            yield f"{qual}.{name}", raw.__func__, True
        elif inspect.isfunction(raw):
            yield f"{qual}.{name}", raw, True


def _problems(qual: str, func: Callable[..., Any], bound: bool) -> list[str]:
    sig = inspect.signature(func)
    params = list(sig.parameters.values())[1:] if bound else list(sig.parameters.values())
    out = []
    for p in params:
        if p.annotation is inspect.Parameter.empty:
            out.append(f"{qual}: parameter {p.name!r} has no annotation")
        elif _is_bare_object(p.annotation) or _bare_ndarray(p.annotation):
            out.append(f"{qual}: parameter {p.name!r} is annotated {p.annotation!r}")
    if sig.return_annotation is inspect.Signature.empty:
        out.append(f"{qual}: no return annotation")
    elif _is_bare_object(sig.return_annotation) or _bare_ndarray(sig.return_annotation):
        out.append(f"{qual}: returns {sig.return_annotation!r}")
    return out


def _field_problems(qual: str, cls: type) -> list[str]:
    hints = vars(cls).get("__annotations__", {})
    return [
        f"{qual}.{name}: annotated {ann!r}" for name, ann in hints.items() if _is_bare_object(ann) or _bare_ndarray(ann)
    ]


def _walk() -> tuple[int, list[str]]:
    checked, problems = 0, []
    for mod in _public_modules():
        for qual, func, bound in _callables(mod):
            checked += 1
            problems += _problems(qual, func, bound)
        for name in _public_names(mod):
            value = getattr(mod, name)
            if inspect.isclass(value) and value.__module__ == mod.__name__:
                problems += _field_problems(f"{mod.__name__}.{name}", value)
    return checked, problems


def test_public_api_has_no_missing_or_bare_object_annotations() -> None:
    checked, problems = _walk()
    assert checked > 300, f"the walk found only {checked} public callables: it has lost its way"
    assert problems == [], "\n".join(problems)


def test_the_checker_catches_what_it_must() -> None:
    """The walk cannot pass vacuously: each kind of offence it looks for is found."""

    def untyped(a, b: int):
        return a

    def bare(a: object, b: object | None = None) -> object:
        return a

    def fine(a: dict[str, object], b: Callable[[], object]) -> list[object]:
        return [a, b]

    assert _problems("untyped", untyped, False) == [
        "untyped: parameter 'a' has no annotation",
        "untyped: no return annotation",
    ]
    assert len(_problems("bare", bare, False)) == 3
    assert _problems("fine", fine, False) == []
    for text in ("object", "object | None", "None | int | object", "Optional[object]", "typing.Union[int, object]"):
        assert _is_bare_object(text), text
    for text in ("ArrayLike", "dict[str, object]", "Sequence[object]", "Callable[[], object]", "objects"):
        assert not _is_bare_object(text), text
    assert _is_bare_object(object) and _is_bare_object(object | None) and not _is_bare_object(int | None)
    for text in ("np.ndarray", "np.ndarray | None", "dict[str, np.ndarray]", "tuple[numpy.ndarray, int]"):
        assert _bare_ndarray(text), text
    for text in ("NDArray[np.float64]", "np.ndarray[tuple[int], np.dtype[np.float64]]", "FloatArray", "NDArray[Any]"):
        assert not _bare_ndarray(text), text
