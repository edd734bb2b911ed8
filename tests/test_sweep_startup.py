"""What a sweep starts and imports: a finished sweep given again imports nothing heavy and writes
nothing; a changed study folder takes the full path; ``--workers 1`` runs in the driver's process
with the pool's results; the pool forks only while the core's thread pool is unused.

The sweeps here are a4-sheet cut to 10 iterations (about 0.2 s a run); the import checks run
the command line in a fresh interpreter and read its ``sys.modules``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import untimed
from shapeservo.sweep import InProcess, ProcessPool, RunSpec, sweep
from shapeservo.sweep.resume import MANIFEST
from shapeservo.sweep.run import RunOutput, simulate_run

SEEDS = "0-2"
SETS = ["iterations=10"]
HEAVY = ("numpy", "pydantic", "pinocchio", "mujoco", "ray", "cv2", "matplotlib", "tqdm", "concurrent.futures.process")

#: runs the command line in this interpreter, then prints the heavy modules it imported
_CLI_THEN_MODULES = f"""
import json, sys
from shapeservo.cli import main
code = main(sys.argv[1:])
print(json.dumps({{"code": code, "heavy": sorted(m for m in {HEAVY!r} if m in sys.modules)}}))
"""


def cli_modules(*args: str) -> tuple[dict[str, Any], str]:
    """The exit code and the heavy modules imported by ``shapeservo ARGS`` in a fresh interpreter; its stdout."""
    done = subprocess.run(
        [sys.executable, "-c", _CLI_THEN_MODULES, *args], capture_output=True, text=True, timeout=300, check=True
    )
    *printed, last = done.stdout.strip().splitlines()
    return json.loads(last), "\n".join(printed)


def sweep_args(out: Path, seeds: str = SEEDS) -> list[str]:
    return ["sweep", "a4-sheet", "--seeds", seeds, *(a for s in SETS for a in ("--set", s)), "--out", str(out), "-q"]


def files(out: Path) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("startup") / "study"
    sweep("a4-sheet", seeds=SEEDS, sets=SETS, out=out, workers=2, progress=False)
    return out


def test_a_finished_sweep_given_again_imports_nothing_heavy_and_writes_nothing(finished) -> None:
    before = files(finished)
    status, printed = cli_modules(*sweep_args(finished), "--workers", "2", "--ray")  # not even Ray is looked at
    assert status == {"code": 0, "heavy": []}
    assert files(finished) == before
    summary = json.loads((finished / "summary.json").read_text())
    row = summary["rows"][0]
    assert f"{row['successes']}/{row['runs']} converged" in printed  # the summary, read back, is printed


def test_a_changed_study_takes_the_full_path(finished, tmp_path) -> None:
    out = tmp_path / "copy"
    subprocess.run(["cp", "-a", str(finished), str(out)], check=True)
    (out / "sweep.png").unlink()  # an output gone: the summary step runs again and draws it
    status, _ = cli_modules(*sweep_args(out), "--workers", "2")
    assert status["code"] == 0 and "pydantic" in status["heavy"] and (out / "sweep.png").is_file()
    before = files(out)
    status, _ = cli_modules(*sweep_args(out, "0-3"), "--workers", "2")  # one seed more: only it is run
    after = files(out)
    assert status["code"] == 0 and "runs/iterations=10/seed-3/result.json" in after
    assert all(after[f] == t for f, t in before.items() if f.startswith("runs/"))
    manifest = json.loads((out / MANIFEST).read_text())
    assert [folder for folder, _ in manifest["runs"]] == [f"runs/iterations=10/seed-{s}" for s in range(4)]


def with_pid(spec: RunSpec) -> RunOutput:
    """simulate_run, the result marked with the process that computed it."""
    result, arrays = simulate_run(spec)
    return {**result, "pid": os.getpid()}, arrays


def results(out: Path) -> dict[str, dict[str, Any]]:
    return {str(p.parent.relative_to(out)): json.loads(p.read_text()) for p in sorted(out.glob("runs/*/*/result.json"))}


def test_one_worker_runs_in_this_process_with_the_pools_results(finished, tmp_path) -> None:
    here = sweep("a4-sheet", seeds=SEEDS, sets=SETS, out=tmp_path / "w1", backend=InProcess(run_fn=with_pid))
    pooled = sweep("a4-sheet", seeds=SEEDS, sets=SETS, out=tmp_path / "w2", backend=ProcessPool(2, run_fn=with_pid))
    a, b = results(tmp_path / "w1"), results(tmp_path / "w2")
    assert {d["pid"] for d in a.values()} == {os.getpid()}
    assert os.getpid() not in {d["pid"] for d in b.values()}
    strip = {k: {f: v for f, v in d.items() if f != "pid"} for k, d in a.items()}
    assert untimed(strip) == untimed({k: {f: v for f, v in d.items() if f != "pid"} for k, d in b.items()})
    assert untimed(strip) == untimed(results(finished))
    assert untimed(here.to_dict()) == untimed(pooled.to_dict())


_FORK_STATE = """
import shapeservo.servo
from shapeservo import _core
from shapeservo.sweep.pool import fork_is_safe
print(_core.global_pool_used(), fork_is_safe())
from shapeservo.scenario import load_scenario
from shapeservo.servo import simulate
simulate(load_scenario("a4-sheet", overrides={"iterations": 2}), seed=0)
print(_core.global_pool_used(), fork_is_safe())
"""


def test_the_pool_forks_only_before_the_core_used_its_threads() -> None:
    done = subprocess.run([sys.executable, "-c", _FORK_STATE], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.split() == ["False", "True", "True", "False"]


_AFTER_A_SWEEP = """
import sys, threading
from shapeservo.sweep import sweep
from shapeservo.sweep.procs import fork_is_safe
if __name__ == "__main__":
    for k in range(2):
        sweep("a4-sheet", seeds="0-1", sets=["iterations=3"], out=f"{sys.argv[1]}/s{k}", workers=2, progress=True)
        print(threading.active_count(), fork_is_safe())
"""


def test_a_second_sweep_forks_its_workers_as_the_first_did(tmp_path) -> None:
    # tqdm's monitor thread, started with the first progress bar, outlived it: fork_is_safe() was False
    # from then on, so every later sweep in the process spawned its workers
    script = tmp_path / "two.py"
    script.write_text(_AFTER_A_SWEEP)
    done = subprocess.run(
        [sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, timeout=120, check=True
    )
    assert done.stdout.split() == ["1", "True", "1", "True"], done.stderr


def test_the_drawing_process_draws_and_hands_its_failure_to_the_driver(finished, tmp_path, monkeypatch) -> None:
    import errno

    import matplotlib.figure
    from shapeservo.errors import InputError, OutputError, RunError
    from shapeservo.sweep.drawer import Drawer
    from shapeservo.sweep.summary import SweepSummary

    summary = SweepSummary.from_dict(json.loads((finished / "summary.json").read_text()))
    curves = {row.combination: np.array([[100.0, 10.0, 1.0]]) for row in summary.rows}
    Drawer().draw(summary, curves, tmp_path / "sweep.png")
    assert (tmp_path / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "a-file").write_text("")
    with pytest.raises(InputError, match=r"cannot write .*a-file/sweep.png: .* is not a writable folder"):
        Drawer().draw(summary, curves, tmp_path / "a-file" / "sweep.png")  # the package's own error, as raised

    def full(*args: object, **kwargs: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full)  # before the fork: the drawer has it
    with pytest.raises(OutputError, match=r"^cannot write .*full.png: No space left on device"):
        Drawer().draw(summary, curves, tmp_path / "full.png")
    assert not (tmp_path / "full.png").exists()
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda *a, **k: 1 / 0)  # anything else: a RunError
    with pytest.raises(RunError, match=r"drawing .*odd.png: ZeroDivisionError"):
        Drawer().draw(summary, curves, tmp_path / "odd.png")


def test_the_drawing_process_prebuilds_the_figure_that_a_fresh_draw_gives(finished, tmp_path) -> None:
    import matplotlib.image
    from shapeservo.sweep.drawer import Drawer
    from shapeservo.sweep.plots import draw
    from shapeservo.sweep.summary import Layout, SweepSummary

    summary = SweepSummary.from_dict(json.loads((finished / "summary.json").read_text()))
    curves = {row.combination: np.array([[100.0, 10.0, 1.0], [80.0, 20.0, 2.0]]) for row in summary.rows}
    draw(summary, curves, tmp_path / "fresh.png")
    Drawer(Layout.of(summary)).draw(summary, curves, tmp_path / "prebuilt.png")
    other = Layout("another", 3, ("x=1",))  # not this summary's layout: drawn afresh
    Drawer(other).draw(summary, curves, tmp_path / "redrawn.png")
    fresh, prebuilt, redrawn = (
        matplotlib.image.imread(tmp_path / f"{n}.png") for n in ("fresh", "prebuilt", "redrawn")
    )
    assert fresh.shape == prebuilt.shape and np.array_equal(fresh, prebuilt)
    assert np.array_equal(fresh, redrawn)
