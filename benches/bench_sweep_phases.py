"""CPU time of each step of a sweep, and what they predict for the speedup of N workers on an idle machine.

Usage: python benches/bench_sweep_phases.py [SCENARIO] [--seeds 0-19] [--workers 2] [--repeats 3]

Wall time on a shared machine measures the neighbours; CPU time (``time.process_time``) much
less. Each repeat runs, in a fresh interpreter, the steps of ``shapeservo sweep`` one after the
other with the driver's own functions and times each: the interpreter, the imports and the
validation a run needs, the runs, writing their folders, importing matplotlib, the summary,
the figure. A pool sweep puts them in three groups:

- serial before the runs (S1): interpreter, command line, validation and the loop's imports,
  which the forked workers then share;
- beside the runs (B): writing each run's folder (the driver, while the workers compute) and
  matplotlib's import (the drawing process, on the core the driver leaves idle during S1);
- serial after the runs (S2): reading the runs back, the summary, the figure.

``--workers 1`` runs everything in one process: T1 = S1 + R + B + S2. With N workers:
TN = S1 + (R + B') / N + S2, where B' = the writes + the part of matplotlib's import that
outlasts S1. Printed: the medians, T1 / TN, and (F + R) / (F + R/N) with F = S1 + S2 as the
lead's check. Run ``bench_sweep.py`` beside it for the measured wall times.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

_STEPS = r"""
import json, sys, tempfile, time
from pathlib import Path
cpu = time.process_time
t = {"interpreter": cpu()}
mark = cpu()
def step(name):
    global mark
    now = cpu(); t[name] = now - mark; mark = now
import shapeservo.cli
from shapeservo.sweep import driver
step("command line")
grid = driver._grid(sys.argv[1], sys.argv[2], [])
specs = grid.validated()
out = Path(tempfile.mkdtemp()) / "study"
driver._open_out(out, grid.source)
import shapeservo.servo
from shapeservo.sweep.run import execute, read_record, write_record
step("validation and the loop's imports")
records = [execute(s) for s in specs]
step("runs")
t["runs' own cpu_s"] = sum(r.cpu_s for r in records)
for r in records:
    write_record(out, r)
step("writing the runs")
import matplotlib.backends.backend_agg, matplotlib.figure
step("importing matplotlib")
from shapeservo.sweep.plots import draw, error_curves
ordered = {}
for s in specs:
    ordered.setdefault(s.combination.label, []).append((s.seed, read_record(out, s.folder)))
summary = driver.summarise(grid.source.source, list(grid.seeds), ordered)
summary.write(out)
step("reading back, summary")
draw(summary, {k: error_curves(ordered, k) for k in ordered}, out / "sweep.png")
step("figure")
print(json.dumps(t))
"""


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("scenario", nargs="?", default="a4-sheet")
    p.add_argument("--seeds", default="0-19")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    rows = []
    for _ in range(a.repeats):
        done = subprocess.run([sys.executable, "-c", _STEPS, a.scenario, a.seeds], capture_output=True, text=True)
        done.check_returncode()
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    print(f"shapeservo sweep {a.scenario} --seeds {a.seeds}: CPU time per step (s, median of {a.repeats})")
    print("| step | CPU (s) |\n|---|---:|")
    for k, v in med.items():
        print(f"| {k} | {v:.3f} |")
    s1 = med["interpreter"] + med["command line"] + med["validation and the loop's imports"]
    r, writes, mpl = med["runs"], med["writing the runs"], med["importing matplotlib"]
    s2 = med["reading back, summary"] + med["figure"]
    n = a.workers
    t1 = s1 + r + writes + mpl + s2
    tn = s1 + (r + writes + max(0.0, mpl - s1)) / n + s2
    f = s1 + s2
    print(
        f"serial before the runs S1 {s1:.2f} s, runs R {r:.2f} s, beside them: writes {writes:.2f} s, "
        f"matplotlib {mpl:.2f} s; serial after S2 {s2:.2f} s"
    )
    print(f"idle machine: T1 {t1:.2f} s, T{n} {tn:.2f} s, speedup {t1 / tn:.2f}x")
    print(
        f"(F + R) / (F + R/{n}) with F = S1 + S2 = {f:.2f} s and R = the rest = {t1 - f:.2f} s: "
        f"{t1 / (f + (t1 - f) / n):.2f}x"
    )


if __name__ == "__main__":
    main()
