"""Writing a run's outputs: result.json, trajectory.npz, errors.png, shapes.png, in one atomic folder."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from shapeservo._io import atomic_dir, write_json

if TYPE_CHECKING:
    from shapeservo.sim.records import ServoResult
    from shapeservo.sim.setup import ServoSetup

__all__ = ["RUN_FILES", "write_outputs"]

#: what a run folder holds (besides ``extra_json``); ``--overwrite`` replaces only a folder of these
RUN_FILES = ("result.json", "trajectory.npz", "errors.png", "shapes.png")


def write_outputs(
    result: ServoResult,
    setup: ServoSetup,
    out_dir: str | Path,
    *,
    overwrite: bool = False,
    extra_json: Mapping[str, Any] | None = None,
) -> Path:
    """Writes result.json, trajectory.npz, errors.png and shapes.png into ``out_dir``.

    ``extra_json``: more JSON files for the same folder (file name -> data), e.g. a cell run's cell.json.

    The folder appears complete or not at all (:func:`shapeservo._io.atomic_dir`); an existing
    non-empty ``out_dir`` is refused unless ``overwrite``, and even then unless it holds nothing
    but these files (an earlier run's).
    """
    from shapeservo.plots import first_snap, plot_errors, plot_shapes

    with atomic_dir(out_dir, overwrite=overwrite, outputs=(*RUN_FILES, *(extra_json or {}))) as tmp:
        write_json(tmp / "result.json", result.to_dict())
        for name, data in (extra_json or {}).items():
            write_json(tmp / name, data)
        tr = result.trajectory
        np.savez_compressed(
            tmp / "trajectory.npz",
            true=tr["true"],
            tracked=tr["tracked"],
            predicted=tr["predicted"],
            q=tr["q"],
            desired_true=tr["desired_true"],
            desired_inferred=tr["desired_inferred"],
            arm_names=np.array([a.name for a in setup.arms]),
            triangles=setup.true_template.triangles,
        )
        snap = first_snap(result, setup.scenario.control.eps_c)
        plot_errors(result, tmp / "errors.png", tolerance_mm=setup.scenario.tolerance_mm, snap=snap)
        plot_shapes(result, setup, tmp / "shapes.png")
    return Path(out_dir)
