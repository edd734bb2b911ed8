"""``shapeservo sweep``: spec parsing and bad input, the summary against the per-run files, resume,
Ctrl-C and re-run, and failing runs (crash, timeout) recorded without stopping the sweep.

The sweeps here run the real a4-sheet loop, cut to a few dozen iterations, on a spawned process pool.
"""

from __future__ import annotations

import csv
import errno
import json
import os
import signal
import subprocess
import sys
import time
from collections import deque
from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import untimed
from shapeservo.errors import InputError, OutputError, RunError
from shapeservo.sweep import (
    ProcessPool,
    RunSpec,
    failure_reason,
    parse_seeds,
    parse_set,
    plan,
    sweep,
    wilson_interval,
)
from shapeservo.sweep.pool import InProcess
from shapeservo.sweep.run import RunOutput, simulate_run
from shapeservo.sweep.spec import Combination, combinations
from shapeservo.sweep.summary import percent

SEEDS = "0-3"
N_RUNS = 8
SETS = ["iterations=30", "noise.sigma_px=0,3"]  # runs of about 0.3 s; sigma 0 stalls, sigma 3 may converge


def results(out: Path) -> dict[str, dict[str, Any]]:
    return {str(p.parent.relative_to(out)): json.loads(p.read_text()) for p in sorted(out.glob("runs/*/*/result.json"))}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """One uninterrupted sweep (2 workers) that the other tests compare against."""
    out = tmp_path_factory.mktemp("sweep") / "ref"
    sweep("a4-sheet", seeds=SEEDS, sets=SETS, out=out, workers=2, progress=False)
    return out


# ------------------------------------------------------------------ spec and bad input


def test_seed_ranges() -> None:
    assert parse_seeds("0-3") == (0, 1, 2, 3)
    assert parse_seeds("7") == (7,)
    assert parse_seeds("0-2, 10-11") == (0, 1, 2, 10, 11)
    for bad, words in [("5-2", "reversed"), ("a-b", "'a-b'"), ("", "give seeds"), ("  ", "give seeds")]:
        with pytest.raises(InputError, match=words):
            parse_seeds(bad)
    for bad in ["1,,2", "-1", "0-2,2", "1.5", "3-"]:
        with pytest.raises(InputError, match="--seeds"):
            parse_seeds(bad)


def test_sweeps_beyond_a_million_runs_are_refused_before_anything_is_listed(tmp_path: Path) -> None:
    from shapeservo.sweep.spec import MAX_RUNS, SetSpec, combinations

    assert MAX_RUNS == 1_000_000
    seeds = parse_seeds("0-999999")  # the most seeds a sweep takes, parsed in linear time
    assert len(seeds) == MAX_RUNS and seeds[-1] == 999_999
    with pytest.raises(InputError, match=r"1,000,000,001 seeds, more than a sweep's 1,000,000 runs"):
        parse_seeds("0-1000000000")  # 8 GB of a list before: refused before listing
    with pytest.raises(InputError, match=r"--seeds '5,5': seed 5 is given twice"):
        parse_seeds("5,5")
    with pytest.raises(InputError, match=r"seed 9223372036854775808 is beyond the largest seed"):
        parse_seeds("9223372036854775808")
    wide = [SetSpec("control.lam", tuple(range(1001))), SetSpec("control.eps_c", tuple(range(1001)))]
    with pytest.raises(InputError, match=r"1,002,001 combinations, more than a sweep's 1,000,000 runs"):
        combinations(wide)
    out = tmp_path / "s"
    with pytest.raises(InputError, match=r"2 combinations x 500,001 seeds = 1,000,002 runs, more than a sweep's"):
        sweep("a4-sheet", seeds="0-500000", sets=["noise.sigma_px=0,3"], out=out, workers=1, progress=False)
    for bad, words in [
        ([-1], r"seeds: -1 is not a seed"),
        ([3, 4, 3], r"seeds: 3 is given twice"),
        ([], "seeds is empty"),
    ]:
        with pytest.raises(InputError, match=words):
            sweep("a4-sheet", seeds=bad, out=out, workers=1, progress=False)
    assert not out.exists()


def test_set_values_follow_toml() -> None:
    s = parse_set("control.lam=0.2,0.3")
    assert s.key == "control.lam" and s.values == (0.2, 0.3) and all(isinstance(v, float) for v in s.values)
    assert parse_set("noise.sigma_px=0,3").values == (0, 3)
    assert parse_set("noise.matches=[1, 10],[5,5]").values == ([1, 10], [5, 5])
    assert parse_set('control.method="fsi","mpc"').values == ("fsi", "mpc")
    assert parse_set("x.flag=true").values == (True,)
    for bad, words in [
        ("control.lam", "KEY=VALUE"),
        ("control.lam=", "no value"),
        ("control.method=fsi", "must be TOML"),
        ("seed=1,2", "--seeds"),
        ("control.lam=0.2,0.2", "values 0.2 and 0.2 are the same value"),
        ("noise.sigma_px=0,0.0,-0.0", "values 0 and 0.0 are the same value"),  # three runs of one experiment
        ("arms.0.name='x'", r"an entry of an array of tables \(\[\[arms\]\]\) cannot be set"),
        ("a..b=1", "KEY=VALUE"),
    ]:
        with pytest.raises(InputError, match=words):
            parse_set(bad)


def test_combinations_are_the_cartesian_product_with_safe_unique_names() -> None:
    combos = combinations([parse_set("control.lam=0.2,0.3"), parse_set("noise.matches=[1,10],[1,5]")])
    assert [c.label for c in combos] == [
        "control.lam=0.2 noise.matches=[1,10]",
        "control.lam=0.2 noise.matches=[1,5]",
        "control.lam=0.3 noise.matches=[1,10]",
        "control.lam=0.3 noise.matches=[1,5]",
    ]
    names = [c.name for c in combos]
    assert len(set(names)) == 4 and all("[" not in n and "/" not in n and " " not in n for n in names)
    assert combos[0].overrides() == {"control": {"lam": 0.2}, "noise": {"matches": [1, 10]}}
    assert Combination().name == "default"
    with pytest.raises(InputError, match="given twice"):
        combinations([parse_set("control.lam=0.2"), parse_set("control.lam=0.3")])


def test_unknown_key_is_refused_before_anything_runs(tmp_path) -> None:
    out = tmp_path / "study"
    with pytest.raises(InputError) as info:
        sweep("a4-sheet", seeds="0-1", sets=["control.lamb=0.2"], out=out, progress=False)
    msg = str(info.value)
    assert "control.lamb" in msg and "valid keys" in msg and "control.lam," in msg and "noise.sigma_px" in msg
    assert not out.exists()
    # an optional key the document leaves out (it has a default) is accepted
    _, specs = plan("a4-sheet", seeds="0", sets=["tracker.divergence_mm=50"])
    assert specs[0].scenario.tracker.divergence_mm == 50.0


def test_refused_value_names_the_combination(tmp_path) -> None:
    out = tmp_path / "study"
    with pytest.raises(InputError, match=r"combination control\.lam=1\.5 noise\.sigma_px=0: control\.lam = 1\.5"):
        sweep("a4-sheet", seeds="0-1", sets=["control.lam=0.3,1.5", "noise.sigma_px=0"], out=out, progress=False)
    assert not out.exists()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"seeds": [0, 1.5]}, r"seeds must be an integer, got 1\.5 \(float\)"),  # ran seeds [0, 1]
        ({"seeds": [True]}, r"seeds must be an integer, got True \(bool\)"),
        ({"seeds": 3}, "seeds must be a range like '0-99' or integers, got int"),
        ({"workers": 1.5}, r"workers must be an integer, got 1\.5"),  # a pool of int(1.5) = 1
        ({"workers": "2"}, "workers must be an integer, got '2'"),  # a TypeError from '<'
        ({"timeout_s": "5"}, "timeout_s must be a number of seconds, got '5'"),
        ({"sets": "iterations=5"}, "sets must be a list of KEY=VALUE strings"),  # read letter by letter
        ({"workers": 10**11}, r"workers = 100000000000 is out of range: >= 1 and <= 1024"),  # a C int overflowed
        ({"timeout_s": float("inf")}, r"timeout = inf s is out of range"),  # every run a "crash"
    ],
)
def test_arguments_of_the_wrong_type_are_refused(tmp_path, kwargs: dict[str, Any], match: str) -> None:
    args = {"seeds": "0", **kwargs}
    with pytest.raises(InputError, match=match):
        sweep("a4-sheet", out=tmp_path / "s", progress=False, **args)
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        ({"workers": 2}, "workers"),
        ({"ray": True}, "ray"),
        ({"timeout_s": 5.0}, "timeout_s"),
        ({"run_fn": simulate_run}, "run_fn"),
    ],
)
def test_a_backend_is_refused_with_what_it_would_override(tmp_path, extra: dict[str, Any], named: str) -> None:
    out = tmp_path / "study"
    with pytest.raises(InputError, match=rf"backend= is given with {named}: a backend brings its own"):
        sweep("a4-sheet", seeds="0-1", out=out, backend=InProcess(), progress=False, **extra)
    assert not out.exists()


def test_ray_without_the_package_names_the_extra(tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(InputError, match=r'pip install "shapeservo\[ray\]"'):
        sweep("a4-sheet", seeds="0", out=tmp_path / "s", ray=True, progress=False)
    assert not (tmp_path / "s").exists()


def test_unreachable_ray_address_fails_fast_naming_it(tmp_path) -> None:
    pytest.importorskip("ray")
    t0 = time.perf_counter()
    with pytest.raises(RunError, match=r"127\.0\.0\.1:1\b"):
        sweep("a4-sheet", seeds="0", out=tmp_path / "s", ray="127.0.0.1:1", progress=False)
    assert time.perf_counter() - t0 < 10.0  # refused at the TCP probe, long before CONNECT_TIMEOUT_S
    assert not (tmp_path / "s").exists()  # not even its sweep.json: refused before the folder is made


def test_out_folder_of_something_else_is_refused(tmp_path) -> None:
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not a sweep folder"):
        sweep("a4-sheet", seeds="0", out=tmp_path / "other", progress=False)


def test_an_out_folder_that_cannot_be_made_is_refused(tmp_path) -> None:
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(InputError, match=r"cannot write .*file/s\b"):
        sweep("a4-sheet", seeds="0", out=tmp_path / "file" / "s", progress=False)


def test_a_full_disk_stops_the_sweep_with_an_output_error_and_keeps_the_finished_runs(tmp_path, monkeypatch) -> None:
    import shapeservo.sweep.run as run_module

    written = []

    def write_json(path, data):
        if written:
            raise OSError(errno.ENOSPC, "No space left on device")
        written.append(path)
        Path(path).write_text(json.dumps(data, default=str))

    monkeypatch.setattr(run_module, "write_json", write_json)
    out = tmp_path / "s"
    with pytest.raises(OutputError, match=r"cannot write .*seed-1: No space left on device"):
        sweep("a4-sheet", seeds="0-2", out=out, workers=1, progress=False)
    runs = out / "runs" / "default"
    assert sorted(p.name for p in runs.iterdir()) == ["seed-0"]  # the finished run kept, no partial folder
    assert (runs / "seed-0" / "result.json").is_file()


def test_failure_reasons_are_read_from_the_result_fields() -> None:
    base = {"converged": False, "stopped": None, "tracking_diverged": False, "desired_doubtful": False}
    assert failure_reason({**base, "converged": True, "tracking_diverged": True}) is None  # flagged, yet converged
    assert failure_reason(base) == "stall"
    assert failure_reason({**base, "stopped": "ik"}) == "ik"
    assert failure_reason({**base, "stopped": "tracking_diverged", "tracking_diverged": True}) == "divergence"
    assert failure_reason({**base, "tracking_diverged": True}) == "divergence"
    assert failure_reason({**base, "desired_doubtful": True}) == "mirrored desired"
    assert failure_reason({**base, "stopped": "world"}) == "world"


# ------------------------------------------------------------------ summary, resume


def test_wilson_interval_matches_the_closed_form_values() -> None:
    # Wilson (1927) score interval, z = 1.96: 8/10 -> [0.490, 0.943]; 0/10 -> [0, 0.278]
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    for n in range(1, 301):  # the rate always lies inside its interval, the ends exact (a plot's error bars >= 0)
        assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_percentages_read_0_or_100_only_when_exact() -> None:
    # 1000/1000: the Wilson interval is 99.6-100 %, which the tables printed as "100-100 %"
    lo, hi = wilson_interval(1000, 1000)
    assert (percent(lo), percent(hi), percent(1.0)) == ("99.6", "100", "100")
    assert (percent(0.0), percent(0.8), percent(0.12345), percent(0.9996), percent(4e-5)) == (
        "0",
        "80",
        "12",
        "99.96",
        "0.004",
    )
    for k in range(1, 5000):  # no rate strictly between 0 and 1 reads as either end
        assert percent(k / 5000) not in ("0", "100", "0.0", "100.0")


def test_summary_equals_what_the_run_files_say(reference) -> None:
    summary = json.loads((reference / "summary.json").read_text())
    runs = results(reference)
    assert len(runs) == N_RUNS and summary["seeds"] == list(range(4))
    for row in summary["rows"]:
        mine = [d for d in runs.values() if d["sweep"]["combination"] == row["combination"]]
        converged = [d["converged"] for d in mine]
        assert row["runs"] == len(mine) == 4
        assert row["successes"] == sum(converged)
        assert row["success_rate"] == pytest.approx(sum(converged) / 4)
        assert row["final_error_median_mm"] == pytest.approx(np.median([d["final_max_servo_error_mm"] for d in mine]))
        assert row["distinct_paths"] == len({json.dumps(d["max_servo_error_mm"]) for d in mine}) >= 1
        failed = sorted((d["sweep"]["seed"], d["sweep"]["reason"]) for d in mine if not d["converged"])
        assert sorted((f["seed"], f["reason"]) for f in row["failures"]) == failed
    by_label = {r["combination"]: r for r in summary["rows"]}
    assert by_label["iterations=30 noise.sigma_px=0"]["failure_counts"] == {"stall": 4}  # the flat configuration
    assert (reference / "sweep.png").stat().st_size > 10_000
    assert (reference / "summary.csv").read_text().count("\n") == 3


class _NoRuns:
    """A backend that fails the test if it is asked to run anything."""

    def results(self, specs):
        specs = list(specs)
        assert not specs, f"a finished sweep re-ran {[s.folder for s in specs]}"
        yield from ()


def test_resume_recomputes_nothing(reference) -> None:
    before = {p: p.stat().st_mtime_ns for p in reference.rglob("*") if p.is_file()}
    summary = sweep("a4-sheet", seeds=SEEDS, sets=SETS, out=reference, backend=_NoRuns(), progress=False)
    after = {p: p.stat().st_mtime_ns for p in reference.rglob("*") if p.is_file()}
    assert {p: t for p, t in after.items() if p.name != "sweep.json"} == {
        p: t for p, t in before.items() if p.name != "sweep.json"
    }
    assert json.loads((reference / "summary.json").read_text()) == json.loads(json.dumps(summary.to_dict()))
    assert summary.reused and "reused" not in summary.to_dict()


def test_the_command_line_says_that_a_finished_sweep_wrote_nothing(reference, capsys) -> None:
    from shapeservo.cli import main

    argv = ["sweep", "a4-sheet", "--seeds", SEEDS, *(a for s in SETS for a in ("--set", s)), "--out", str(reference)]
    assert main([*argv, "-q"]) == 0
    out = capsys.readouterr().out.splitlines()  # it printed "wrote summary.json, ..." for files it had not written
    assert out[-1] == f"nothing written: the {N_RUNS} runs in {reference} are done and its summary is up to date"
    assert len(out) == 3 and not any("wrote" in line for line in out), out


def test_a_summary_written_without_a_column_of_this_version_is_recomputed(reference, tmp_path) -> None:
    """A finished sweep whose summary.json predates a column (here distinct_paths) is summarised again
    from its runs on resume, not answered from the stale file."""
    import shutil

    from shapeservo.sweep.resume import MANIFEST, write_manifest

    out = tmp_path / "old"
    shutil.copytree(reference, out)
    old = json.loads((out / "summary.json").read_text())
    for row in old["rows"]:
        del row["distinct_paths"]
    (out / "summary.json").write_text(json.dumps(old))
    folders = [folder for folder, _ in json.loads((out / MANIFEST).read_text())["runs"]]
    write_manifest(out, folders)  # the files are "as the last summary left them": only the column is missing
    summary = sweep("a4-sheet", seeds=SEEDS, sets=SETS, out=out, backend=_NoRuns(), progress=False)
    assert all(r.distinct_paths >= 1 for r in summary.rows)
    assert json.loads((out / "summary.json").read_text()) == json.loads((reference / "summary.json").read_text())


def test_sigint_halfway_then_rerun_equals_an_uninterrupted_sweep(reference, tmp_path) -> None:
    out = tmp_path / "interrupted"
    cmd = [sys.executable, "-m", "shapeservo", "sweep", "a4-sheet", "--seeds", SEEDS, "--out", str(out)]
    cmd += [a for s in SETS for a in ("--set", s)] + ["--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while len(list(out.glob("runs/*/*/result.json"))) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    first = {p: os.stat(p).st_ino for p in out.glob("runs/*/*/result.json")}
    assert 2 <= len(first) < N_RUNS, "the sweep finished before it was interrupted: nothing was tested"
    assert not list(out.glob("runs/*/.*")), "a partial run folder was left behind"
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    assert f"{len(first)} already done, {N_RUNS - len(first)} to run" in done.stderr
    assert all(os.stat(p).st_ino == ino for p, ino in first.items())  # finished runs were kept, not redone
    assert untimed(results(out)) == untimed(results(reference))
    mine, ref = (json.loads((d / "summary.json").read_text()) for d in (out, reference))
    assert untimed(mine) == untimed(ref)


# ------------------------------------------------------------------ failing runs


def faulty_run(spec: RunSpec) -> RunOutput:
    """Seed 1 kills its worker, seed 2 hangs, seed 3 raises; the others run normally (imported by the workers)."""
    if spec.seed == 1:
        os._exit(3)
    if spec.seed == 2:
        time.sleep(60)
    if spec.seed == 3:
        raise ValueError("a bug in the loop")
    return simulate_run(spec)


class _BreakingPool:
    """A stand-in executor: the first run's worker dies (its future fails with BrokenProcessPool) and
    every later submission is refused, as a real pool does once it knows it is broken."""

    def __init__(self) -> None:
        self.submitted: list[int] = []

    def submit(self, fn: Any, spec: RunSpec, *args: Any) -> Future[Any]:
        if self.submitted:
            raise BrokenProcessPool("a child process terminated abruptly")
        self.submitted.append(spec.seed)
        future: Future[Any] = Future()
        future.set_exception(BrokenProcessPool("a child process terminated abruptly"))
        return future


def test_a_pool_that_refuses_a_submission_sends_the_run_back_to_the_queue() -> None:
    # CI once failed test_crash_and_timeout_... with BrokenProcessPool raised by submit(): a worker had died
    # between two waits, and the next submission was refused instead of the break being handled.
    specs = deque(plan("a4-sheet", seeds="0-2", sets=["iterations=10"])[1])
    suspects: deque[RunSpec] = deque()
    fake = _BreakingPool()
    records = list(ProcessPool(2)._drain(fake, specs, suspects))  # type: ignore[arg-type]
    assert records == [] and fake.submitted == [0]
    assert [s.seed for s in suspects] == [0], "the run in flight is re-run alone"
    assert [s.seed for s in specs] == [1, 2], "the refused run and the rest wait, in order"


_HALF_SENT = r"""
import multiprocessing, os, struct, time
from concurrent.futures import ProcessPoolExecutor
from shapeservo.sweep.pool import _terminate

pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"))
pool.submit(int).result()  # the worker is up
# half a record in the result pipe, as a worker terminated while it sends one leaves it
os.write(pool._result_queue._writer.fileno(), struct.pack("!i", 1000) + b"x" * 10)
time.sleep(0.3)  # the pool's manager thread now waits in recv for the other 990 bytes
_terminate(pool)
print("stopped")
"""


def test_a_worker_stopped_halfway_through_sending_a_record_does_not_hang_the_exit() -> None:
    # Ctrl-C terminates the workers; one terminated mid-send left the driver hanging at exit
    # (CI: test_sigint_halfway... timed out; 1 in 6-15 interrupted sweeps), as this does without the fix.
    done = subprocess.run([sys.executable, "-c", _HALF_SENT], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0 and done.stdout.strip() == "stopped", done.stderr


def test_crash_and_timeout_are_recorded_and_the_sweep_goes_on(tmp_path) -> None:
    out = tmp_path / "faulty"
    pool = ProcessPool(2, timeout_s=5.0, run_fn=faulty_run)  # a 10-iteration run takes ~0.2 s
    summary = sweep("a4-sheet", seeds="0-4", sets=["iterations=10"], out=out, backend=pool, progress=False)
    sweep_blocks = {d["sweep"]["seed"]: d["sweep"] for d in results(out).values()}
    assert sorted(sweep_blocks) == [0, 1, 2, 3, 4]
    assert sweep_blocks[1]["reason"] == "crash" and "worker process died" in sweep_blocks[1]["message"]
    assert sweep_blocks[2]["reason"] == "timeout" and "5 s" in sweep_blocks[2]["message"]
    assert sweep_blocks[3]["reason"] == "crash" and "ValueError: a bug in the loop" in sweep_blocks[3]["message"]
    for seed in (0, 4):  # innocent runs (also those in flight when seed 1 killed its worker) are complete
        assert sweep_blocks[seed]["reason"] in (None, "stall")
        assert (out / f"runs/iterations=10/seed-{seed}/trajectory.npz").is_file()
    row = summary.rows[0]
    assert row.runs == 5 and {f["seed"] for f in row.failures} >= {1, 2, 3}
    assert row.failure_counts["crash"] == 2 and row.failure_counts["timeout"] == 1
    with (out / "runs.csv").open(newline="") as fh:  # runs without a result have their row too
        table = {int(r["seed"]): r for r in csv.DictReader(fh)}
    assert sorted(table) == [0, 1, 2, 3, 4]
    for seed, line in table.items():
        block = sweep_blocks[seed]
        assert (line["status"], line["reason"], line["message"]) == (
            block["status"],
            block["reason"] or "",
            block["message"],
        )
        assert line["set.iterations"] == "10" and line["folder"] == f"runs/iterations=10/seed-{seed}"
        assert (line["final_max_servo_error_mm"] == "") == (block["reason"] in ("crash", "timeout"))
        assert line["varied.attempt"] == ""  # no [vary]


def test_a_long_value_gives_a_short_folder_name() -> None:
    # a 300-letter description made a 315-byte folder name: ENAMETOOLONG after the other runs had started
    (combo,) = combinations([parse_set('description="' + "d" * 300 + '"')])
    assert len(combo.name) <= 160 and combo.name.startswith("description=_dddd")
    (other,) = combinations([parse_set('description="' + "d" * 299 + 'e"')])
    assert other.name != combo.name  # the hash of the whole value tells them apart


def test_the_fingerprint_covers_the_goal_file_a_scenario_names(tmp_path: Path) -> None:
    # a goal.npz replaced between two runs of a sweep had its runs pooled with the earlier ones
    from importlib import resources

    from shapeservo.sweep.spec import read_scenario

    text = (resources.files("shapeservo") / "scenarios" / "a4-sheet.toml").read_text()
    text = text[: text.index("[desired]")] + '[desired]\nshape = "goal.npz"\n'
    (tmp_path / "goal.toml").write_text(text)
    np.savez(tmp_path / "goal.npz", shape=np.zeros((64, 3)))
    first = read_scenario(tmp_path / "goal.toml").fingerprint
    (tmp_path / "goal.toml").write_text("# a comment changes nothing\n" + text)
    assert read_scenario(tmp_path / "goal.toml").fingerprint == first
    np.savez(tmp_path / "goal.npz", shape=np.ones((64, 3)))
    assert read_scenario(tmp_path / "goal.toml").fingerprint != first


def test_a_combination_with_a_pipe_stays_one_markdown_cell(tmp_path) -> None:
    from shapeservo.sweep.summary import _cell

    # description="a|b" added a column to the --markdown table
    assert _cell('description="a|b"') == 'description="a\\|b"' and _cell("plain") == "plain"


def test_ray_is_started_with_its_info_messages_off() -> None:
    """``--ray`` printed Ray's "INFO worker.py -- Started a local Ray instance." between the progress
    bar and the results; Ray is joined or started with its log level at WARNING."""
    import logging

    from shapeservo.sweep.ray_backend import connect

    calls: list[dict[str, Any]] = []

    class StandIn:  # what connect() uses of the ray module
        def is_initialized(self) -> bool:
            return False

        def init(self, **kwargs: Any) -> None:
            calls.append(kwargs)
            if kwargs.get("address") == "auto":
                raise ConnectionError("no cluster running")  # so a local one is started next

    assert connect(StandIn(), None, num_cpus=2)
    assert [(c.get("address"), c.get("num_cpus"), c["logging_level"]) for c in calls] == [
        ("auto", None, logging.WARNING),
        (None, 2, logging.WARNING),
    ]


def test_a_run_folder_written_meanwhile_is_named_as_such(tmp_path) -> None:
    # two sweeps into one folder at once: the second writer said "pass --overwrite", which sweep has not
    from shapeservo.sweep.run import RunRecord, write_record

    record = RunRecord("runs/default/seed-0", 0, "default", {}, "f" * 64, {"converged": True})
    write_record(tmp_path, record)
    with pytest.raises(RunError, match=r"seed-0 was written meanwhile by another process \(two sweeps into one"):
        write_record(tmp_path, record)
    assert json.loads((tmp_path / "runs/default/seed-0/result.json").read_text())["converged"] is True
