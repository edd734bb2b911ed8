"""``shapeservo eval-tracking``: tracking error and time against the number of matches (the paper's Fig. 4)."""

from __future__ import annotations

import argparse
from pathlib import Path

from shapeservo._io import atomic_dir, check_output, write_json
from shapeservo.cli._common import add_output, int_list

NAME = "eval-tracking"
HELP = "tracking RMS error and time against the number of matches on a rendered sequence (Fig. 4)"
EXAMPLE = "shapeservo eval-tracking --counts 1,3,10 --draws 3 --out runs/eval-tracking"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=100, help="frames of the synthetic sequence")
    p.add_argument("--counts", default="1,2,3,5,10,20,40,80", help="numbers of matches, comma separated")
    p.add_argument("--draws", type=int, default=5, help="random draws of the matches per count")
    p.add_argument("--curvature", type=float, default=8.0, help="final curvature, 1/m")
    p.add_argument("--seed", type=int, default=0, help="random seed of the matches and noise")
    add_output(p, "folder: writes eval_tracking.json and eval_tracking.png (written when the run ends)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


#: what --out holds; --overwrite replaces only a folder of these
_FILES = ("eval_tracking.json", "eval_tracking.png")


def run(args: argparse.Namespace) -> int:
    from shapeservo.evaluation import eval_tracking_matches

    counts = int_list("--counts", args.counts)
    if args.out:
        check_output(args.out, overwrite=args.overwrite, outputs=_FILES)
    report = eval_tracking_matches(
        frames=args.frames,
        counts=counts,
        draws=args.draws,
        seed=args.seed,
        max_curvature=args.curvature,
        progress=not args.quiet,
    )
    print(report.table())
    if args.out:
        with atomic_dir(args.out, overwrite=args.overwrite, outputs=_FILES) as tmp:
            write_json(tmp / "eval_tracking.json", report.to_dict())
            report.plot(tmp / "eval_tracking.png")
        out = Path(args.out)
        print(f"wrote {out / 'eval_tracking.json'} and {out / 'eval_tracking.png'}")
    return 0
