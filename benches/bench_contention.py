"""Threads on a shared machine: 10,000 particles on 2 threads vs 1 while a busy loop holds one core.

A spin barrier collapses when one of its threads shares a core with another
job (issue 9: 1.1 ms per iteration on 2 threads against 0.5 ms on 1). This
script starts a pure-Python busy loop pinned to CPU 0, then alternates child
processes that time the 100 x 100 grid, 100 iterations (ε = 0), with
``RAYON_NUM_THREADS=2`` and ``=1`` (``bench_tracking.py --only-big``), and
prints the median per-iteration time of each over the rounds. Run it on an
otherwise quiet machine; the load average is printed for reference. Each child
is a fresh process, so the team's pacer (``pbd_core::pace``, which hands the
iterations to one thread while the team is the slower) learns from nothing in
each: its first tries of the team fall in the warm-up call.

Usage::

    python benches/bench_contention.py [--rounds 5] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

_TRACKING = Path(__file__).resolve().parent / "bench_tracking.py"
_BUSY = "import os; os.sched_setaffinity(0, {0})\nwhile True:\n    pass\n"


def one_run(threads: int, repeats: int) -> float:
    """Median ms of the 100-iteration call in a child process with `threads` rayon threads."""
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    cmd = [sys.executable, str(_TRACKING), "--only-big", "--repeats", str(repeats)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return float(json.loads(done.stdout)["ms_median"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="alternating 1- and 2-thread child runs")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per child run")
    args = parser.parse_args()
    busy = subprocess.Popen([sys.executable, "-c", _BUSY])
    try:
        times: dict[int, list[float]] = {1: [], 2: []}
        for _ in range(args.rounds):
            for threads in (2, 1):
                times[threads].append(one_run(threads, args.repeats))
    finally:
        busy.kill()
        busy.wait()
    load = os.getloadavg()
    print(f"busy loop on CPU 0; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {os.cpu_count()} CPUs")
    print("10,000 particles, 100 iterations, eps = 0: median over rounds of the per-run medians")
    for threads in (1, 2):
        ms = float(np.median(times[threads]))
        runs = " ".join(f"{t:.1f}" for t in times[threads])
        print(f"  {threads} thread{'s' if threads > 1 else ' '}: {ms * 10:8.1f} us/iteration   (runs, ms/call: {runs})")
    ratio = float(np.median(times[2])) / float(np.median(times[1]))
    print(f"  2 threads / 1 thread: {ratio:.2f} (target <= 1)")


if __name__ == "__main__":
    main()
