"""A finished sweep given again: recognised from the files' metadata, so that it imports and computes nothing.

After writing the summary, the driver records in ``.summary-inputs.json`` what the summary
was made from and what it wrote: for every run, in sweep order, its folder and the size,
modification time and inode of its ``result.json``; the same for summary.json, .csv, .md and
sweep.png. When the same sweep is asked for again and every one of these is as recorded, the
summary is read back from summary.json: the scenario is not validated again (each run on disk
was made from a validated one with the same fingerprint), no worker, Ray, Pinocchio or MuJoCo
is started, nothing is redrawn or rewritten. Any difference (a run missing or rewritten, a
seed or ``--set`` value added, an output deleted or touched) sends the sweep down its full
path, which reads every run again.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from shapeservo._io import atomic_file, write_json
from shapeservo.sweep.summary import SweepSummary

__all__ = ["MANIFEST", "OUTPUTS", "finished_summary", "write_manifest"]

#: the record of what the last summary was made from (hidden: it is bookkeeping, not a result)
MANIFEST = ".summary-inputs.json"
#: the files the summary step writes
OUTPUTS = ("summary.json", "summary.csv", "summary.md", "runs.csv", "sweep.png")


def _signature(path: Path) -> list[int] | None:
    """Size, modification time (ns) and inode of a file; ``None`` when it does not exist."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return [st.st_size, st.st_mtime_ns, st.st_ino]


def _state(out: Path, folders: Sequence[str]) -> dict[str, Any]:
    return {
        "runs": [[folder, _signature(out / folder / "result.json")] for folder in folders],
        "outputs": {name: _signature(out / name) for name in OUTPUTS},
    }


def write_manifest(out: Path, folders: Sequence[str]) -> None:
    """Records the state of the runs ``folders`` (in sweep order) and of the outputs, just written."""
    with atomic_file(out / MANIFEST, overwrite=True) as tmp:
        write_json(tmp, _state(out, folders))


def finished_summary(out: Path, fingerprint: str, folders: Sequence[str]) -> SweepSummary | None:
    """The summary of a finished sweep of exactly ``folders`` whose files are all as the last summary
    left them; ``None`` when anything differs (the caller then takes the full path)."""
    try:
        meta = json.loads((out / "sweep.json").read_text())
        recorded = json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError):  # missing or unreadable: not a finished sweep as far as this check goes
        return None
    if not isinstance(meta, dict) or meta.get("scenario_fingerprint") != fingerprint:
        return None  # another scenario: the full path refuses the folder with its message
    state = _state(out, folders)
    if state != recorded or any(sig is None for _, sig in state["runs"]):
        return None
    try:
        return replace(SweepSummary.from_dict(json.loads((out / "summary.json").read_text())), reused=True)
    except (OSError, ValueError, KeyError, TypeError):
        return None
