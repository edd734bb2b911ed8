"""Wall time of ``shapeservo sweep``: 1 worker against N, the resume of a finished sweep, and the results' equality.

Usage: python benches/bench_sweep.py [SCENARIO] [--seeds 0-19] [--workers 2] [--repeats 1] [--set KEY=V ...]

Each repeat runs the command line exactly as a user types it (the ``shapeservo`` console
script of this interpreter, progress bar on, its output captured) with ``--workers 1`` and
with ``--workers N`` (alternating, so that a change in the machine's load hits both), then
runs the N-worker sweep again (the resume: nothing to compute). Prints the load average
around the runs, the medians of wall time and of CPU time (driver and workers), the speedup,
and checks that both sweeps wrote the same results (timing fields aside).

On a loaded machine the wall times measure the neighbours; the CPU times do not. So it also
splits each sweep's CPU time into the runs' own (the ``cpu_s`` every result.json records,
summed: R) and the rest (F: interpreter, imports, workers' start, writing, summary, figure),
and prints what they predict for an idle machine, counting all of F as serial (a lower bound:
part of F overlaps with the runs): (F1 + R1) / (FN + RN / N). The "cores used" column (CPU
over wall) shows how much of the machine a sweep got: when N workers get no more than one
process did, the machine is saturated and the wall-time speedup says nothing about the code.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def _untimed(value: Any) -> Any:
    if isinstance(value, dict):
        return {
            k: _untimed(v)
            for k, v in value.items()
            if not k.endswith(("_ms_median", "_s_median", "_ms", "wall_s", "cpu_s", "rss_mb", "rss_mb_max"))
        }
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def _command() -> list[str]:
    """``shapeservo``, the console script installed beside this interpreter (else ``python -m shapeservo``)."""
    script = Path(sys.executable).with_name("shapeservo")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "shapeservo"]


def _timed(args: list[str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system of the driver and its workers) of one sweep command."""
    t0, r0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([*_command(), "sweep", *args], check=True, capture_output=True)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.perf_counter() - t0, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def _run_cpu_s(out: Path) -> float:
    """The runs' own CPU time: the sum of the ``cpu_s`` that every result.json of the sweep records."""
    return sum(json.loads(p.read_text())["sweep"]["cpu_s"] for p in out.glob("runs/*/*/result.json"))


def _results(out: Path) -> dict[str, Any]:
    return {str(p.relative_to(out)): _untimed(json.loads(p.read_text())) for p in out.glob("runs/*/*/result.json")}


def _measure(a: argparse.Namespace, common: list[str]) -> tuple[dict[str, list[float]], ...]:
    """Wall times, CPU times (all processes) and the runs' own CPU time, per configuration; and the equality."""
    n = str(a.workers)
    times: dict[str, list[float]] = {"1": [], n: [], "resume": []}
    cpu: dict[str, list[float]] = {k: [] for k in times}
    runs_cpu: dict[str, list[float]] = {"1": [], n: []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeats):
            for w in ("1", n) if r % 2 == 0 else (n, "1"):
                wall, cpu_s = _timed([*common, "--workers", w, "--out", f"{tmp}/w{w}-{r}"])
                times[w].append(wall)
                cpu[w].append(cpu_s)
                runs_cpu[w].append(_run_cpu_s(Path(f"{tmp}/w{w}-{r}")))
            wall, cpu_s = _timed([*common, "--workers", n, "--out", f"{tmp}/w{n}-{r}"])
            times["resume"].append(wall)
            cpu["resume"].append(cpu_s)
        same = all(_results(Path(f"{tmp}/w1-{r}")) == _results(Path(f"{tmp}/w{n}-{r}")) for r in range(a.repeats))
    return times, cpu, runs_cpu, {"same": [float(same)]}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("scenario", nargs="?", default="a4-sheet")
    p.add_argument("--seeds", default="0-19")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--set", dest="sets", action="append", default=[])
    a = p.parse_args()
    common = [a.scenario, "--seeds", a.seeds, *(x for s in a.sets for x in ("--set", s))]
    load_before = os.getloadavg()
    times, cpu, runs_cpu, same = _measure(a, common)
    load_after = os.getloadavg()
    med = {k: statistics.median(v) for k, v in times.items()}
    n = str(a.workers)
    print(f"shapeservo sweep {' '.join(common)}  ({a.repeats} repeat(s), {os.cpu_count()} cores)")
    before, after = (f"{x[0]:.2f} {x[1]:.2f}" for x in (load_before, load_after))
    print(f"load average before {before}, after {after}")
    print("| workers | wall (s, median) | all runs | CPU, all processes (s, median) | cores used (CPU / wall) |")
    print("|---|---:|---|---:|---:|")
    for k, v in times.items():
        c = statistics.median(cpu[k])
        print(f"| {k} | {med[k]:.2f} | {', '.join(f'{x:.2f}' for x in v)} | {c:.2f} | {c / med[k]:.2f} |")
    print(f"speedup {n} workers / 1: {med['1'] / med[n]:.2f}x")
    print(f"resume / first ({n} workers): {100 * med['resume'] / med[n]:.1f} %")
    print(f"results of 1 and {n} workers identical (timing fields aside): {bool(same['same'][0])}")
    r1, rn = statistics.median(runs_cpu["1"]), statistics.median(runs_cpu[n])
    f1, fn = statistics.median(cpu["1"]) - r1, statistics.median(cpu[n]) - rn
    print(f"CPU (s, median): the runs' own R1 {r1:.2f}, R{n} {rn:.2f}; the rest F1 {f1:.2f}, F{n} {fn:.2f}")
    print(f"idle machine, all of F serial: (F1 + R1) / (F{n} + R{n} / {n}) = {(f1 + r1) / (fn + rn / a.workers):.2f}x")


if __name__ == "__main__":
    main()
