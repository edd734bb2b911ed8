"""Success rates of `shapeservo simulate` over many seeds, for σ = 0 and each scenario's default σ.

Usage: python scripts/servo_success.py [--scenarios a4-sheet,shoe-sole,panda-sheet] [--seeds 100-139]
       [--sigmas 0,default] [--method predictive|fsi] [--perception synthetic|images] [--workers 2]

Prints one markdown table (the tables in README.md and docs/simulation.md are its output). A run
succeeds when its final max servo error is within the scenario's bound (a4-sheet 1 mm, shoe-sole
10 mm, panda-sheet 2 mm, a4-sheet-mujoco 2 mm, card-gravity-mujoco 5 mm, others the scenario's
tolerance_mm). "distinct paths" counts the different servo-error trajectories among a row's runs: 1 means
every seed drove the sheet the same way, so the row repeats one experiment. Seeds 100-139 were not used to tune
anything. Each run is one `simulate` call in a pool of worker processes (a run depends only on its
scenario, overrides and seed, so the worker count does not change the numbers).
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

BOUNDS_MM = {"a4-sheet": 1.0, "shoe-sole": 10.0, "panda-sheet": 2.0, "a4-sheet-mujoco": 2.0, "card-gravity-mujoco": 5.0}


@dataclass(frozen=True)
class Job:
    scenario: str
    seed: int
    sigma: float | None  # None: the scenario's own
    method: str | None
    perception: str


@dataclass(frozen=True)
class Outcome:
    job: Job
    final_mm: float
    iterations: int
    converged: bool
    desired_flagged: bool
    bound_mm: float
    loop_ms: float
    message: str
    path: tuple[float, ...]  # max_servo_error_mm per iteration


def run_one(job: Job) -> Outcome:
    from shapeservo.scenario import load_scenario
    from shapeservo.servo import simulate

    s = load_scenario(job.scenario)
    if job.sigma is not None:
        s = replace(s, sigma_px=job.sigma)
    if job.method is not None:
        s = replace(s, control=replace(s.control, method=job.method))
    r = simulate(s, seed=job.seed, perception=job.perception)
    flagged = bool(getattr(r, "desired_doubtful", False))
    bound = BOUNDS_MM.get(job.scenario, s.tolerance_mm)
    return Outcome(
        job,
        r.final_max_servo_error_mm,
        r.iterations,
        r.converged,
        flagged,
        bound,
        r.loop_ms_median,
        r.message,
        tuple(r.max_servo_error_mm),
    )


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def table(outcomes: list[Outcome]) -> str:
    """The markdown table: one row per (scenario, σ)."""
    rows = [
        "| scenario | perception | σ px | method | runs | distinct paths | success (≤ bound) | bound mm "
        "| median final mm | p90 final mm | median iterations | desired flagged | failed seeds |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted({(o.job.scenario, o.job.sigma, o.job.method) for o in outcomes}, key=str)
    for sc, sigma, method in keys:
        group = [o for o in outcomes if (o.job.scenario, o.job.sigma, o.job.method) == (sc, sigma, method)]
        final = np.array([o.final_mm for o in group])
        ok = [o for o in group if o.final_mm <= o.bound_mm]
        bad = [str(o.job.seed) for o in group if o.final_mm > o.bound_mm]
        failed = (",".join(bad[:6]) + (f" (+{len(bad) - 6})" if len(bad) > 6 else "")) or "-"
        rows.append(
            f"| {sc} | {group[0].job.perception} | {'default' if sigma is None else f'{sigma:g}'} "
            f"| {method or 'default'} | {len(group)} | {len({o.path for o in group})} "
            f"| {len(ok)}/{len(group)} ({100 * len(ok) / len(group):.0f} %) | {group[0].bound_mm:g} "
            f"| {np.median(final):.3f} | {np.percentile(final, 90):.3f} "
            f"| {np.median([o.iterations for o in group]):.0f} | {sum(o.desired_flagged for o in group)} | {failed} |"
        )
    return "\n".join(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", default="a4-sheet,shoe-sole,panda-sheet")
    p.add_argument("--seeds", default="100-139")
    p.add_argument("--sigmas", default="0,default", help="comma list of σ in px; 'default' = the scenario's")
    p.add_argument("--method", default=None, help="control method override (default: the scenario's)")
    p.add_argument("--perception", default="synthetic", choices=["synthetic", "images"])
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args()
    sigmas = [None if x == "default" else float(x) for x in a.sigmas.split(",")]
    jobs = [
        Job(sc, seed, sg, a.method, a.perception)
        for sc in a.scenarios.split(",")
        for sg in sigmas
        for seed in _seeds(a.seeds)
    ]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        outcomes = list(pool.map(run_one, jobs))
    print(table(outcomes))
    print(
        f"\n{len(jobs)} runs, seeds {a.seeds}, perception {a.perception}, {a.workers} workers, "
        f"{time.perf_counter() - t0:.0f} s"
    )


if __name__ == "__main__":
    main()
