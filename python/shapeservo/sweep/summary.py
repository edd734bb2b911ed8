"""The sweep's summary table, computed from the per-run ``result.json`` files (never from memory).

Per combination: runs, successes (``converged``), the success rate with its 95 % Wilson
score interval, the median and 90th percentile (linear interpolation) of the final max
servo error, the median iterations, the median of the runs' median loop times, the median
wall and CPU time of one run in its worker, the largest peak memory of a worker, the number of
distinct paths (different ``max_servo_error_mm`` trajectories: 1 when every seed drove the sheet
along the same path, so that the runs repeat one experiment), and every failed seed with its
reason. Errors
and iterations are over the runs that produced a result (a crash or timeout has none); the
success rate is over all runs.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from shapeservo._io import atomic_file, write_json

__all__ = [
    "CombinationSummary",
    "Layout",
    "SweepSummary",
    "percent",
    "run_rows",
    "summarise",
    "wilson_interval",
    "write_runs_csv",
]

_Z95 = 1.959963984540054  # the 97.5 % quantile of the standard normal distribution

#: records per combination label: ``[(seed, result.json data), ...]``
Records = Mapping[str, Sequence[tuple[int, Mapping[str, Any]]]]


def wilson_interval(successes: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (Wilson 1927); ``(nan, nan)`` for ``n = 0``."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n))
    if successes == 0:  # the closed form gives these ends exactly; rounding must not put p outside
        return (0.0, min(1.0, centre + half))
    if successes == n:
        return (max(0.0, centre - half), 1.0)
    return (max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half)))


@dataclass
class CombinationSummary:
    """One row of the summary table (lengths in mm, times in ms)."""

    combination: str
    assignments: dict[str, Any]
    runs: int
    successes: int
    success_rate: float
    success_ci95_low: float
    success_ci95_high: float
    final_error_median_mm: float
    final_error_p90_mm: float
    iterations_median: float
    loop_ms_median: float
    wall_s_median: float  # one run, in its worker
    cpu_s_median: float
    worker_rss_mb_max: float  # the largest peak resident memory of a worker
    #: different max_servo_error_mm trajectories among the runs with a result (1: one path, repeated)
    distinct_paths: int
    failure_counts: dict[str, int] = field(default_factory=dict)
    failures: list[dict[str, Any]] = field(default_factory=list)  # seed, reason, message


@dataclass
class SweepSummary:
    """What :func:`shapeservo.sweep.sweep` returns: the rows, the scenario and the seeds."""

    scenario: str
    seeds: list[int]
    rows: list[CombinationSummary]
    reused: bool = field(default=False, compare=False)
    """Every run was done and the summary on disk up to date: it was read back, nothing was written."""

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        del data["reused"]  # how this call got the summary, not part of it
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SweepSummary:
        """The summary as :meth:`write` stored it in summary.json (``null`` read back as NaN)."""
        floats = {f.name for f in fields(CombinationSummary) if f.type == "float"}
        rows = [CombinationSummary(**_nan_for_null(row, floats)) for row in data["rows"]]
        return cls(str(data["scenario"]), [int(s) for s in data["seeds"]], rows)

    def write(self, out_dir: Path) -> None:
        """summary.json, summary.csv and summary.md in ``out_dir`` (each replaced atomically)."""
        with atomic_file(out_dir / "summary.json", overwrite=True) as tmp:
            write_json(tmp, self.to_dict())
        with atomic_file(out_dir / "summary.csv", overwrite=True) as tmp:
            self._write_csv(tmp)
        with atomic_file(out_dir / "summary.md", overwrite=True) as tmp:
            tmp.write_text(self.markdown() + "\n")

    def _write_csv(self, path: Path) -> None:
        keys = list(dict.fromkeys(k for r in self.rows for k in r.assignments))
        scalar = [f for f in CombinationSummary.__dataclass_fields__ if f not in ("assignments", "failures")]
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow([*scalar[:1], *keys, *scalar[1:], "failed_seeds"])
            for r in self.rows:
                d = asdict(r)
                d["failure_counts"] = " ".join(f"{k}:{v}" for k, v in r.failure_counts.items())
                failed = " ".join(f"{f['seed']}:{f['reason'].replace(' ', '_')}" for f in r.failures)
                w.writerow(
                    [d[scalar[0]], *(r.assignments.get(k, "") for k in keys), *(d[f] for f in scalar[1:]), failed]
                )

    def markdown(self) -> str:
        """The table as Markdown (the form docs/sweeps.md quotes)."""
        lo, hi = (min(self.seeds), max(self.seeds)) if self.seeds else (0, -1)
        lines = [
            f"`{self.scenario}`, {len(self.seeds)} seeds ({lo}-{hi}); success = converged within the tolerance",
            "",
            "| combination | runs | distinct paths | success | 95 % CI | final error median / p90 (mm) | iterations | "
            "loop (ms) | CPU per run (s) | worker RSS (MB) | failures |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
        ]
        for r in self.rows:
            fails = ", ".join(f"{k} {v}" for k, v in r.failure_counts.items()) or "-"
            lines.append(
                f"| {_cell(r.combination)} | {r.runs} | {r.distinct_paths} | {percent(r.success_rate)} % | "
                f"{percent(r.success_ci95_low)}-{percent(r.success_ci95_high)} % | "
                f"{_num(r.final_error_median_mm, 3)} / {_num(r.final_error_p90_mm, 3)} | "
                f"{_num(r.iterations_median, 0)} | {_num(r.loop_ms_median, 2)} | {_num(r.cpu_s_median, 2)} | "
                f"{_num(r.worker_rss_mb_max, 0)} | {fails} |"
            )
        return "\n".join(lines)


@dataclass(frozen=True)
class Layout:
    """What a summary will hold before any run is done (what sweep.png is laid out from): the scenario,
    the number of seeds and the combinations, in the order of its rows."""

    scenario: str
    seeds: int
    labels: tuple[str, ...]

    @classmethod
    def of(cls, summary: SweepSummary) -> Layout:
        return cls(summary.scenario, len(summary.seeds), tuple(r.combination for r in summary.rows))


def _nan_for_null(row: Mapping[str, Any], floats: set[str]) -> dict[str, Any]:
    """A row of summary.json with its ``null`` numbers back as NaN (``json_clean`` wrote NaN as ``null``)."""
    return {k: math.nan if v is None and k in floats else v for k, v in row.items()}


def percent(fraction: float) -> str:
    """``fraction`` as a percentage without decimals, or with as many as it takes (up to 3) not to read
    0 or 100 when it is neither: 1000 successes of 1000 have a Wilson interval of 99.6-100 %, not 100-100 %."""
    for digits in range(4):
        text = f"{100 * fraction:.{digits}f}"
        if fraction in (0.0, 1.0) or float(text) not in (0.0, 100.0):
            return text
    return f"{100 * fraction:.3g}"


def _cell(text: str) -> str:
    """``text`` as one Markdown table cell: its pipes escaped (``description="a|b"`` added a column)."""
    return text.replace("|", "\\|")


def _num(x: float, digits: int) -> str:
    """A table cell: the number, or ``-`` when there is none (not measured, no run with a result)."""
    return f"{x:.{digits}f}" if math.isfinite(x) else "-"


def _median(values: Sequence[float | None]) -> float:
    import numpy as np

    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.median(v)) if v else math.nan


def summarise_combination(label: str, runs: Sequence[tuple[int, Mapping[str, Any]]]) -> CombinationSummary:
    """One row from the result.json data of one combination's runs."""
    import numpy as np

    results = [d for _, d in runs if "final_max_servo_error_mm" in d]
    failures = [
        {"seed": seed, "reason": d["sweep"]["reason"], "message": d["sweep"]["message"]}
        for seed, d in runs
        if d["sweep"]["reason"] is not None
    ]
    n, k = len(runs), len(runs) - len(failures)
    low, high = wilson_interval(k, n)
    # a non-finite error is written as null: such a run has no final error to rank
    finals = [float(d["final_max_servo_error_mm"]) for d in results if d["final_max_servo_error_mm"] is not None]
    return CombinationSummary(
        combination=label,
        assignments=dict(runs[0][1]["sweep"]["assignments"]) if runs else {},
        runs=n,
        successes=k,
        success_rate=k / n if n else math.nan,
        success_ci95_low=low,
        success_ci95_high=high,
        final_error_median_mm=float(np.median(finals)) if finals else math.nan,
        final_error_p90_mm=float(np.percentile(finals, 90)) if finals else math.nan,
        iterations_median=_median([float(d["iterations"]) for d in results]),
        loop_ms_median=_median([d.get("loop_ms_median") for d in results]),
        wall_s_median=_median([d["sweep"].get("wall_s") for _, d in runs]),
        cpu_s_median=_median([d["sweep"].get("cpu_s") for _, d in runs]),
        worker_rss_mb_max=max((d["sweep"].get("max_rss_mb") or math.nan for _, d in runs), default=math.nan),
        distinct_paths=len({tuple(d.get("max_servo_error_mm") or ()) for d in results}),
        failure_counts=dict(sorted(Counter(f["reason"] for f in failures).items())),
        failures=failures,
    )


def summarise(scenario: str, seeds: Sequence[int], records: Records) -> SweepSummary:
    """The summary of every combination, in the order of ``records``."""
    return SweepSummary(scenario, list(seeds), [summarise_combination(k, v) for k, v in records.items()])


#: runs.csv's columns before the combination's keys and the draws (``[vary]``)
_RUN_COLUMNS = (
    "combination",
    "seed",
    "status",
    "reason",
    "final_max_servo_error_mm",
    "initial_max_servo_error_mm",
    "iterations",
    "loop_ms_median",
    "cpu_s",
)


def run_rows(records: Records, folders: Mapping[tuple[str, int], str]) -> tuple[list[str], list[list[Any]]]:
    """runs.csv's header and rows: one run a row (``folders``: its folder by combination and seed), its
    combination's values (columns ``set.KEY``) and what it drew ([vary]).

    The draw's columns: ``varied.attempt``, ``varied.true_bending`` and, per configuration the draw moved
    (``desired``, ``initial``) and arm, ``varied.CONFIG_offset_mm.ARM`` (the length of the patch's offset)
    and ``varied.CONFIG_turn_deg.ARM``; empty for a run without a draw (no ``[vary]``, or a crash before one).
    Then ``excursions.searches`` and ``excursions.refused`` (the predictive controller's; empty for
    Algorithm 2 or a run without a result).
    """
    runs = [(label, seed, d) for label, rs in records.items() for seed, d in rs]
    keys = list(dict.fromkeys(k for _, _, d in runs for k in d["sweep"]["assignments"]))
    moved = [
        (which, arm)
        for which in ("desired", "initial")
        for arm in dict.fromkeys(a for _, _, d in runs for a in (d.get("varied") or {}).get(f"{which}_offset_m", {}))
    ]
    drawn = ["varied.attempt", "varied.true_bending"]
    drawn += [f"varied.{which}_{what}.{arm}" for which, arm in moved for what in ("offset_mm", "turn_deg")]
    planned = ["excursions.searches", "excursions.refused"]
    header = [*_RUN_COLUMNS[:2], *(f"set.{k}" for k in keys), *_RUN_COLUMNS[2:], *drawn, *planned, "message", "folder"]
    rows = []
    for label, seed, d in runs:
        meta, v = d["sweep"], d.get("varied") or {}
        row = [label, seed, *(meta["assignments"].get(k, "") for k in keys), meta["status"], meta["reason"] or ""]
        row += [d.get(k, "") for k in _RUN_COLUMNS[4:8]] + [meta.get("cpu_s", "")]
        row += [v.get("attempt", ""), v.get("true_bending", "")]
        for which, arm in moved:
            offset = v.get(f"{which}_offset_m", {}).get(arm)
            row += [
                "" if offset is None else 1000.0 * math.hypot(*offset),
                v.get(f"{which}_turn_deg", {}).get(arm, ""),
            ]
        ex = d.get("excursions") or {}
        row += [ex.get("searches", ""), ex.get("refused", "")]
        rows.append([*row, meta["message"], folders[label, seed]])
    return header, rows


def write_runs_csv(out_dir: Path, records: Records, folders: Mapping[tuple[str, int], str]) -> None:
    """runs.csv in ``out_dir`` (replaced atomically): :func:`run_rows`."""
    header, rows = run_rows(records, folders)
    with atomic_file(out_dir / "runs.csv", overwrite=True) as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(["" if x is None else x for x in row] for row in rows)
