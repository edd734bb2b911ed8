"""Success rates of a varied sweep split by what its runs drew, from the study's runs.csv.

Usage: python scripts/sweep_by_draw.py STUDY [--by varied.true_bending] [--bins 3] [--combination LABEL]

Reads STUDY/runs.csv (written by ``shapeservo sweep``), splits the runs of each combination into
``--bins`` groups of equal size by the column ``--by`` (a drawn value: ``varied.true_bending``,
``varied.desired_offset_mm.ARM``, ``varied.desired_turn_deg.ARM``, ... or ``max_offset_mm`` /
``max_turn_deg``, the largest over the arms and both configurations), and prints one Markdown row per
group: the range of the value, runs, successes, the rate with its 95 % Wilson interval and the failure
reasons. Runs without the value (no ``[vary]``, a crash) are left out and counted.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import Counter
from pathlib import Path

from shapeservo.sweep import wilson_interval


def _value(row: dict[str, str], by: str) -> float | None:
    if by in ("max_offset_mm", "max_turn_deg"):
        what = by[4:]
        cells = [v for k, v in row.items() if k.startswith("varied.") and k.split(".")[1].endswith(what) and v != ""]
        return max(float(v) for v in cells) if cells else None
    cell = row.get(by)
    if cell is None:
        sys.exit(f"sweep_by_draw: runs.csv has no column {by!r}; its columns: {', '.join(row)}")
    return float(cell) if cell != "" else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--by", default="varied.true_bending")
    ap.add_argument("--bins", type=int, default=3)
    ap.add_argument("--combination", default=None, help="only this combination (its label in summary.md)")
    a = ap.parse_args()
    if a.bins < 1:
        sys.exit(f"sweep_by_draw: --bins {a.bins} must be >= 1")
    path = a.study / "runs.csv"
    if not path.is_file():
        sys.exit(f"sweep_by_draw: {path} not found (a study folder written by shapeservo sweep)")
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    groups: dict[str, list[dict[str, str]]] = {}
    for row in rows:
        if a.combination is None or row["combination"] == a.combination:
            groups.setdefault(row["combination"], []).append(row)
    if not groups:
        sys.exit(f"sweep_by_draw: no runs of combination {a.combination!r} in {path}")
    print(f"`{a.study}`: success by `{a.by}`, {a.bins} groups of equal size per combination\n")
    print("| combination | range | runs | successes | rate | 95 % CI | failures |")
    print("|---|---|---:|---:|---:|---:|---|")
    for label, runs in groups.items():
        valued = sorted(((v, r) for r in runs if (v := _value(r, a.by)) is not None), key=lambda t: t[0])
        if len(valued) < len(runs):
            print(f"| {label} | no value | {len(runs) - len(valued)} | | | | |")
        for k in range(a.bins):
            part = valued[math.floor(k * len(valued) / a.bins) : math.floor((k + 1) * len(valued) / a.bins)]
            if not part:
                continue
            ok = sum(r["status"] == "ok" for _, r in part)
            lo, hi = wilson_interval(ok, len(part))
            fails = Counter(r["reason"] for _, r in part if r["status"] != "ok")
            reasons = ", ".join(f"{n} {c}" for n, c in sorted(fails.items())) or "-"
            print(
                f"| {label} | {part[0][0]:.3g}-{part[-1][0]:.3g} | {len(part)} | {ok} | {100 * ok / len(part):.0f} % | "
                f"{100 * lo:.0f}-{100 * hi:.0f} % | {reasons} |"
            )


if __name__ == "__main__":
    main()
