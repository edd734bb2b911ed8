"""Robustness studies: ``simulate`` over seeds and a grid of scenario overrides, on a process pool or Ray.

``sweep("a4-sheet", seeds="0-99", sets=["noise.sigma_px=0,3"], out="study")`` runs every
combination for every seed, writes ``study/runs/<combination>/seed-N/`` (result.json and
trajectory.npz, atomically), ``summary.json``, ``summary.csv``, ``summary.md`` and
``sweep.png``, and returns the :class:`~shapeservo.sweep.summary.SweepSummary`. Modules:
``spec`` (seeds, ``--set``, combinations), ``run`` (one run and its folder), ``pool`` (the
backend protocol, the in-process runner and the local process pool), ``procs`` (the cores,
whether forking is safe), ``ray_backend``, ``summary``, ``plots``, ``drawer`` (where the
figure is drawn), ``resume`` (a finished sweep recognised without work).

The names are imported on first use (PEP 562): resuming a finished sweep imports only the
driver, the spec parser and the summary.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from shapeservo.sweep.driver import plan, sweep
    from shapeservo.sweep.pool import Backend, InProcess, ProcessPool
    from shapeservo.sweep.run import RunRecord, RunSpec, failure_reason
    from shapeservo.sweep.spec import Combination, SetSpec, parse_seeds, parse_set
    from shapeservo.sweep.summary import CombinationSummary, SweepSummary, wilson_interval

_LAZY = {
    "plan": "driver",
    "sweep": "driver",
    "Backend": "pool",
    "InProcess": "pool",
    "ProcessPool": "pool",
    "RunRecord": "run",
    "RunSpec": "run",
    "failure_reason": "run",
    "Combination": "spec",
    "SetSpec": "spec",
    "parse_seeds": "spec",
    "parse_set": "spec",
    "CombinationSummary": "summary",
    "SweepSummary": "summary",
    "wilson_interval": "summary",
}

__all__ = [
    "Backend",
    "Combination",
    "CombinationSummary",
    "InProcess",
    "ProcessPool",
    "RunRecord",
    "RunSpec",
    "SetSpec",
    "SweepSummary",
    "failure_reason",
    "parse_seeds",
    "parse_set",
    "plan",
    "sweep",
    "wilson_interval",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:  # a submodule (``shapeservo.sweep.run``) is then imported by Python itself
        raise AttributeError(f"module 'shapeservo.sweep' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"shapeservo.sweep.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
