"""``shapeservo demo``: track a synthetic bending sheet and print accuracy and speed."""

from __future__ import annotations

import argparse

from shapeservo.cli._common import add_output, check_json_out, write_json_out

NAME = "demo"
HELP = "track a synthetic bending sheet and print accuracy and speed"
EXAMPLE = "shapeservo demo --frames 100 --visible 3 --out demo.json"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=100, help="frames of the synthetic sequence")
    p.add_argument("--visible", type=int, default=3, help="random matches per frame")
    p.add_argument("--sigma", type=float, default=0.0, help="pixel noise, px")
    p.add_argument("--curvature", type=float, default=8.0, help="final curvature, 1/m")
    p.add_argument("--seed", type=int, default=0, help="random seed of the matches and noise")
    add_output(p, "write the per-frame results to this .json file")
    p.add_argument("-v", "--verbose", action="store_true", help="print every frame")


def run(args: argparse.Namespace) -> int:
    from shapeservo.evaluation import eval_tracking

    out = check_json_out(args)
    report = eval_tracking(
        frames=args.frames,
        visible=args.visible,
        sigma_px=args.sigma,
        seed=args.seed,
        max_curvature=args.curvature,
    )
    print(  # after the run, which checks the arguments: bad input prints its one line only
        f"Tracked an A4 sheet (10 x 8 particles) bent from flat to curvature {args.curvature} 1/m over "
        f"{args.frames} frames: {args.visible} random matches per frame, sigma {args.sigma} px, "
        "two gripped 2 x 2 patches at known positions."
    )
    if args.verbose:
        print(report.table(summary=False))  # the summary line follows
    print(
        f"RMSE mean {report.mean_rmse_mm:.3f} mm, max {report.max_rmse_mm:.3f} mm; "
        f"median {report.median_ms:.3f} ms per frame (the paper: about 50 ms)"
    )
    if out is not None:
        write_json_out(out, report.to_dict(), overwrite=args.overwrite)
    return 0
