"""``shapeservo sweep``: a robustness study, ``simulate`` over seeds and a grid of ``--set`` values."""

from __future__ import annotations

import argparse
import os
import sys

NAME = "sweep"
HELP = "run a scenario over many seeds and a grid of parameter values (local process pool or Ray); resumable"
EXAMPLE = "shapeservo sweep a4-sheet --seeds 0-99 --set noise.sigma_px=0,3 --out study --workers 2"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "scenario", help="a built-in name (a4-sheet, shoe-sole, panda-sheet, a4-sheet-mujoco, ...) or FILE.toml"
    )
    p.add_argument("--seeds", required=True, help="seeds: N, A-B (inclusive) or a comma list of them, e.g. 0-99")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="sweep a scenario key over TOML values (repeat for a grid), e.g. control.lam=0.2,0.3; "
        "vary.desired_position_m=0.02 makes each seed draw its own goal ([vary])",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="the study folder (created; given again: resumed)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: the cores)")
    p.add_argument(
        "--ray",
        nargs="?",
        const=True,
        default=False,
        metavar="ADDRESS",
        help="run on Ray: a cluster's HOST:PORT or ray://HOST:PORT; alone: a running cluster, else a local one",
    )
    p.add_argument("--timeout", type=float, default=None, metavar="S", help="most seconds per run (then failed)")
    p.add_argument("--markdown", action="store_true", help="print the summary as a Markdown table")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    # One BLAS thread in the driver, hence in the workers it forks (which inherit NumPy as imported
    # here) and those it spawns (which inherit the variable): the loop's matrices are far too small
    # to share, and OpenBLAS's second thread, spinning after each call, took 0.15 s of CPU from a
    # 20-run a4-sheet sweep (its workers each had one, competing with the other worker's core).
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from shapeservo.sweep import sweep
    from shapeservo.sweep.summary import percent

    summary = sweep(
        args.scenario,
        seeds=args.seeds,
        sets=args.sets,
        out=args.out,
        workers=args.workers,
        ray=args.ray,
        timeout_s=args.timeout,
        progress=not args.quiet,
    )
    if args.markdown:
        print(summary.markdown())
    else:
        for r in summary.rows:
            fails = ", ".join(f"{k} {v}" for k, v in r.failure_counts.items())
            print(
                f"{r.combination}: {r.successes}/{r.runs} converged ({percent(r.success_rate)} %, 95 % CI "
                f"{percent(r.success_ci95_low)}-{percent(r.success_ci95_high)} %); final error median "
                f"{r.final_error_median_mm:.3f} mm, p90 {r.final_error_p90_mm:.3f} mm"
                + (f"; failed: {fails}" if fails else "")
            )
    print(
        f"nothing written: the {len(summary.seeds) * len(summary.rows)} runs in {args.out} are done and its "
        "summary is up to date"
        if summary.reused
        else f"wrote {args.out}/summary.json, summary.csv, summary.md, runs.csv, sweep.png",
        file=sys.stderr if args.markdown else None,
    )
    return 0
