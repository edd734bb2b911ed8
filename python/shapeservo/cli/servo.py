"""``shapeservo servo``: the closed loop on a cell (a camera and robots behind links), or the built-in sim cell."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shapeservo.cli._common import add_set_argument, scenario_with_sets
from shapeservo.cli._recording import add_recording_arguments, recorder_from_args

NAME = "servo"
HELP = "closed-loop shape servoing on a cell: camera source, robot links, safety limits (CELL.toml or sim-a4-sheet)"
EXAMPLE = "shapeservo servo sim-a4-sheet --out runs/cell --dry-run --set control.lam=0.2"

#: Scenario keys that ``--set`` does not take: the cell file gives them.
_RESERVED = {"seed": "a cell's run takes the cell file's seed", "name": "a run keeps the scenario's name"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("cell", help="built-in cell (sim-a4-sheet) or CELL.toml")
    p.add_argument("--out", required=True, help="output folder (result.json, cell.json, trajectory.npz, figures)")
    p.add_argument("--iterations", type=int, default=None, help="most loop iterations (default: the cell's)")
    p.add_argument("--dry-run", action="store_true", help="compute and log every command, send none")
    add_set_argument(p)
    p.add_argument(
        "--overwrite", action="store_true", help="replace an earlier run's --out folder (one of a run's files only)"
    )
    add_recording_arguments(p, video=False, overwrite=False)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from shapeservo.cell import require_cell_extra

    require_cell_extra()
    from shapeservo._io import check_output
    from shapeservo._validate import integer
    from shapeservo.cell.build import build_cell, scenario_source
    from shapeservo.cell.cell_config import load_cell_file
    from shapeservo.cell.run import servo_cell
    from shapeservo.errors import Terminated
    from shapeservo.sim.outputs import RUN_FILES, write_outputs

    check_output(args.out, overwrite=args.overwrite, outputs=(*RUN_FILES, "cell.json"))
    iterations = None if args.iterations is None else integer("--iterations", args.iterations, 1)
    spec, base = load_cell_file(args.cell)
    overrides = None
    if args.sets:  # checked before anything is started, as simulate checks them
        source = scenario_source(spec, base)
        overrides = scenario_with_sets(source, args.sets, command="servo", reserved=_RESERVED)[1].overrides()
    recorder = recorder_from_args(args, fps=spec.loop_rate_hz)  # --record checked before any robot moves
    try:
        cell = build_cell(spec, base, dry_run=args.dry_run, overrides=overrides)
    except BaseException:
        recorder.close()
        raise
    try:
        run_ = servo_cell(cell, iterations=iterations, progress=not args.quiet, recorder=recorder)
        r = run_.result
        write_outputs(r, cell.setup, args.out, overwrite=args.overwrite, extra_json={"cell.json": run_.cell_dict(cell)})
    finally:
        recorder.close()
        cell.close()
    cd = run_.cell_dict(cell)
    print(
        f"{spec.name}: {'converged' if r.converged else 'NOT converged'} after {r.iterations} iterations at "
        f"{spec.loop_rate_hz:g} Hz; final max servo error {r.final_max_servo_error_mm:.3f} mm ({run_.errors_from}); "
        f"{cd['commands_sent']} commands sent{' (dry run: none)' if args.dry_run else ''}, "
        f"link round trip median {cd['link_round_trip_ms_median'] or float('nan'):.2f} ms, "
        f"{run_.late_iterations} late iterations, {run_.lost_frames} lost frames held"
    )
    if r.message:
        print(f"shapeservo: {r.message}", file=sys.stderr)
    print(f"wrote {Path(args.out)}/result.json, cell.json, errors.png, shapes.png, trajectory.npz")
    if args.record:
        print(f"wrote {args.record}")
    if r.stopped == "interrupted":  # the command line's own exit: 130, or 143 / 129 for SIGTERM / SIGHUP
        raise KeyboardInterrupt if run_.signal is None else Terminated(run_.signal)
    return 0 if r.converged or (args.dry_run and r.stopped is None) else 1
