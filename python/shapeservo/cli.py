"""The ``shapeservo`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from shapeservo import __version__
from shapeservo._core import DEFAULT_INIT_BENDING
from shapeservo.errors import ShapeServoError


def _eval_sft(args: argparse.Namespace) -> int:
    from shapeservo.evaluation import eval_sft

    report = eval_sft(args.data, bending=args.beta)
    print(report.table())
    if args.out:
        Path(args.out).write_text(json.dumps(report.to_dict(), indent=2))
        print(f"wrote {args.out}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from shapeservo.evaluation import eval_tracking

    print(
        f"Tracking an A4 sheet (10 x 8 particles) bent from flat to curvature {args.curvature} 1/m over "
        f"{args.frames} frames: {args.visible} random matches per frame, sigma {args.sigma} px, "
        "two gripped 2 x 2 patches at known positions."
    )
    report = eval_tracking(
        frames=args.frames,
        visible=args.visible,
        sigma_px=args.sigma,
        seed=args.seed,
        max_curvature=args.curvature,
    )
    if args.verbose:
        print(report.table())
    print(
        f"RMSE mean {report.mean_rmse_mm:.3f} mm, max {report.max_rmse_mm:.3f} mm; "
        f"median {report.median_ms:.3f} ms per frame (the paper: about 50 ms)"
    )
    if args.out:
        Path(args.out).write_text(json.dumps(report.to_dict(), indent=2))
        print(f"wrote {args.out}")
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from shapeservo.scenario import load_scenario
    from shapeservo.servo import simulate

    scenario = load_scenario(args.scenario)
    out = (
        Path(args.out)
        if args.out
        else Path("runs") / f"{scenario.name}-seed{args.seed if args.seed is not None else scenario.seed}"
    )
    result = simulate(scenario, seed=args.seed, iterations=args.iterations, out_dir=out, progress=not args.quiet)
    print(
        f"{result.scenario} seed {result.seed}: {'converged' if result.converged else 'NOT converged'} after "
        f"{result.iterations} iterations; final max servo error {result.final_max_servo_error_mm:.3f} mm, "
        f"final max tracking error {result.final_max_tracking_error_mm:.3f} mm; median loop "
        f"{result.loop_ms_median:.2f} ms (tracking {result.tracking_ms_median:.2f}, control "
        f"{result.control_ms_median:.2f}, IK {result.ik_ms_median:.2f})"
    )
    if result.tracking_diverged:
        print("shapeservo: warning: the shape tracker diverged", file=sys.stderr)
    if result.message:
        print(f"shapeservo: {result.message}", file=sys.stderr)
    print(f"wrote {out}/result.json, errors.png, shapes.png, trajectory.npz")
    return 0 if result.converged else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="shapeservo", description=__doc__)
    parser.add_argument("--version", action="version", version=f"shapeservo {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("eval-sft", help="from-scratch Shape-from-Template on a dataset with ground truth")
    p.add_argument("data", help="NPZ in the Kinect-paper layout (P_gt, q_px, vis, K, units, template_frame)")
    p.add_argument("--out", help="write the per-frame results as JSON")
    p.add_argument(
        "--beta",
        type=float,
        default=DEFAULT_INIT_BENDING,
        help=f"bending strength (beta) of the from-scratch inference (default {DEFAULT_INIT_BENDING})",
    )
    p.set_defaults(run=_eval_sft)

    p = sub.add_parser("demo", help="track a synthetic bending sheet and print accuracy and speed")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--visible", type=int, default=3, help="random matches per frame")
    p.add_argument("--sigma", type=float, default=0.0, help="pixel noise, px")
    p.add_argument("--curvature", type=float, default=8.0, help="final curvature, 1/m")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="write the per-frame results as JSON")
    p.add_argument("-v", "--verbose", action="store_true", help="print every frame")
    p.set_defaults(run=_demo)

    p = sub.add_parser("simulate", help="closed-loop shape servoing of a built-in scenario or a TOML file")
    p.add_argument("scenario", help="built-in name (a4-sheet, shoe-sole, panda-sheet) or FILE.toml")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--iterations", type=int, default=None, help="most loop iterations (default: the scenario's)")
    p.add_argument("--out", help="output directory (default runs/NAME-seedN)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_simulate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args))
    except ShapeServoError as exc:
        print(f"shapeservo: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
