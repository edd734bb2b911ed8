"""``shapeservo eval-sft``: from-scratch Shape-from-Template on a dataset with ground truth."""

from __future__ import annotations

import argparse
from pathlib import Path

from shapeservo._core import DEFAULT_INIT_BENDING
from shapeservo._io import atomic_file, check_output
from shapeservo.cli._common import add_output, check_json_out, write_json_out

NAME = "eval-sft"
HELP = "from-scratch Shape-from-Template on a dataset with ground truth"
EXAMPLE = "shapeservo eval-sft kinect_paper.npz --out result.json --beta 0.4"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", help="NPZ in the Kinect-paper layout (P_gt, q_px, vis, K, units, template_frame)")
    add_output(p, "write the per-frame results to this .json file (and the figure beside it, NAME.png)")
    p.add_argument("--figure", help="the per-frame figure, PNG (default: --out with .png)")
    p.add_argument(
        "--beta",
        type=float,
        default=DEFAULT_INIT_BENDING,
        help=f"bending strength (beta) of the from-scratch inference (default {DEFAULT_INIT_BENDING})",
    )
    p.add_argument(
        "--pixel-origin",
        type=int,
        choices=(0, 1),
        default=0,
        help="coordinate of the first pixel's centre in q_px under K's convention: 0 (default), "
        "or 1 for MATLAB-style pixels against a 0-based K (the Kinect paper subset)",
    )
    p.add_argument(
        "--refine",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="also run the maximum-likelihood refinement after Particle-SfT and print both (default: --no-refine)",
    )


def run(args: argparse.Namespace) -> int:
    from shapeservo.evaluation import eval_sft

    out = check_json_out(args)
    figure = Path(args.figure) if args.figure else (out.with_suffix(".png") if out is not None else None)
    if figure is not None:
        check_output(figure, overwrite=args.overwrite, kind="file")
    report = eval_sft(args.data, bending=args.beta, refine=args.refine, pixel_origin=args.pixel_origin)
    print(report.table())
    if out is not None:
        write_json_out(out, report.to_dict(), overwrite=args.overwrite)
    if figure is not None:
        from shapeservo.eval_plots import plot_sft_frames

        with atomic_file(figure, overwrite=args.overwrite) as tmp:
            plot_sft_frames(report, tmp, title=Path(args.data).name)
        print(f"wrote {figure}")
    return 0
