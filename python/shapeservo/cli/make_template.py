"""``shapeservo make-template``: printable ArUco marker sheet (PDF, PNG) and its template file."""

from __future__ import annotations

import argparse

NAME = "make-template"
HELP = "printable ArUco marker sheet (PDF, PNG) and its template file"
EXAMPLE = "shapeservo make-template --rows 8 --cols 10 --width 0.297 --height 0.21 --out a4"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rows", type=int, required=True, help="particle rows (rows x cols <= 1000)")
    p.add_argument("--cols", type=int, required=True, help="particle columns")
    p.add_argument("--width", type=float, required=True, help="span of the particle columns, m")
    p.add_argument("--height", type=float, required=True, help="span of the particle rows, m")
    p.add_argument("--dict", default=None, help="ArUco dictionary (default: the smallest 4x4 one that fits)")
    p.add_argument("--marker-size", type=float, default=None, help="marker side, m (default 0.65 x spacing)")
    p.add_argument("--dpi", type=float, default=300.0, help="PNG resolution")
    p.add_argument("--beta", type=float, default=1.0, help="bending strength stored in the template")
    p.add_argument("--out", required=True, help="NAME: writes NAME.npz, NAME.json, NAME.png, NAME.pdf")
    p.add_argument("--overwrite", action="store_true", help="replace existing NAME.* files (refused otherwise)")
    p.add_argument("-q", "--quiet", action="store_true", help="say nothing while a large sheet is rendered")


def run(args: argparse.Namespace) -> int:
    from shapeservo.printable import make_template

    out = make_template(
        args.out,
        args.rows,
        args.cols,
        args.width,
        args.height,
        dictionary=args.dict,
        marker_size=args.marker_size,
        dpi=args.dpi,
        bending=args.beta,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    for what, path in out.items():
        print(f"wrote {what}: {path}")
    return 0
