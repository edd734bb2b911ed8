"""RAY: ``shapeservo sweep`` through a real local Ray cluster (started and shut down here, ~15 s).

The cluster is a head on 127.0.0.1 with 2 CPUs and no dashboard, in its own temporary
folder so that no other Ray instance on the machine is found or disturbed. The same 8
runs go through the local process pool and through Ray; every run's result (final
error, iterations, errors per iteration, trajectories) and the summary must be
identical, apart from the fields that measure time.
"""

from __future__ import annotations

import csv
import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import untimed
from shapeservo.errors import InputError
from shapeservo.sweep import sweep

ray = pytest.importorskip("ray")  # the test extras include shapeservo[ray]; CI installs them

pytestmark = pytest.mark.ray

SEEDS = "0-3"
SETS = ["iterations=12", "noise.sigma_px=0,3"]


@pytest.fixture(scope="module")
def cluster():
    temp = tempfile.mkdtemp(prefix="ssray", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", _temp_dir=temp, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()
        shutil.rmtree(temp, ignore_errors=True)


def run_files(out: Path) -> dict[str, tuple[dict[str, Any], dict[str, np.ndarray]]]:
    files = {}
    for path in sorted(out.glob("runs/*/*/result.json")):
        with np.load(path.parent / "trajectory.npz") as npz:
            files[str(path.parent.relative_to(out))] = (json.loads(path.read_text()), dict(npz))
    return files


def test_ray_and_the_local_pool_give_identical_runs_and_summary(cluster, tmp_path) -> None:
    local = sweep("a4-sheet", seeds=SEEDS, sets=SETS, out=tmp_path / "local", workers=2, progress=False)
    on_ray = sweep("a4-sheet", seeds=SEEDS, sets=SETS, out=tmp_path / "ray", ray=True, progress=False)
    assert cluster.is_initialized()  # the sweep used the running cluster and left it running
    a, b = run_files(tmp_path / "local"), run_files(tmp_path / "ray")
    assert sorted(a) == sorted(b) and len(a) == 8
    for key in a:
        (res_a, arr_a), (res_b, arr_b) = a[key], b[key]
        assert res_a["final_max_servo_error_mm"] == res_b["final_max_servo_error_mm"]
        assert res_a["iterations"] == res_b["iterations"]
        assert untimed(res_a) == untimed(res_b)
        assert sorted(arr_a) == sorted(arr_b) and {"true", "tracked", "q"} <= set(arr_a)
        for name in arr_a:
            np.testing.assert_array_equal(arr_a[name], arr_b[name], err_msg=f"{key}: {name}")
    assert untimed(local.to_dict()) == untimed(on_ray.to_dict())
    assert [r.successes for r in local.rows] == [r.successes for r in on_ray.rows]


def test_a_varied_sweep_draws_the_same_conditions_on_ray_as_in_one_process(cluster, tmp_path) -> None:
    sets = ["iterations=12", "vary.desired_position_m=0.02", "vary.true_bending=[0.3, 1.0]"]
    here = sweep("a4-sheet", seeds=SEEDS, sets=sets, out=tmp_path / "here", workers=1, progress=False)
    on_ray = sweep("a4-sheet", seeds=SEEDS, sets=sets, out=tmp_path / "ray", ray=True, progress=False)
    a, b = run_files(tmp_path / "here"), run_files(tmp_path / "ray")
    assert sorted(a) == sorted(b) and len(a) == 4
    assert len({json.dumps(a[k][0]["varied"]) for k in a}) == 4  # four seeds, four draws
    for key in a:
        assert untimed(a[key][0]) == untimed(b[key][0])  # the draw ("varied") included
        for name in a[key][1]:
            np.testing.assert_array_equal(a[key][1][name], b[key][1][name], err_msg=f"{key}: {name}")
    assert untimed(here.to_dict()) == untimed(on_ray.to_dict())
    timed = ("loop_ms_median", "cpu_s")

    def rows(out: Path) -> list[dict[str, str]]:
        with (out / "runs.csv").open(newline="") as fh:
            return [{k: v for k, v in r.items() if k not in timed} for r in csv.DictReader(fh)]

    assert rows(tmp_path / "here") == rows(tmp_path / "ray") and len(rows(tmp_path / "ray")) == 4


def test_workers_are_refused_for_a_cluster_that_has_its_own_cpus(cluster, tmp_path) -> None:
    """--workers sizes a new local Ray instance only; with a running one it would be ignored, so it is refused."""
    with pytest.raises(InputError, match=r"workers = 2 with the Ray instance this process already runs: a cluster"):
        sweep("a4-sheet", seeds="0-1", out=tmp_path / "s", ray=True, workers=2, progress=False)
    assert cluster.is_initialized()  # left running
    assert not any((tmp_path / "s").glob("runs/*/*"))
