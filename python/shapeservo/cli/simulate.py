"""``shapeservo simulate``: closed-loop shape servoing of a built-in scenario or a TOML file."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from shapeservo.cli._common import add_set_argument, scenario_with_sets
from shapeservo.cli._recording import add_recording_arguments, recorder_from_args, recording_fps

NAME = "simulate"
HELP = "closed-loop shape servoing of a built-in scenario or a TOML file"
EXAMPLE = "shapeservo simulate a4-sheet --seed 3 --set noise.sigma_px=0 --out runs/a4 --record runs/a4.rrd"

#: Keys that have their own option, or that name the run.
_RESERVED = {"seed": "use --seed", "name": "a run keeps the scenario's name"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "scenario", help="a built-in name (a4-sheet, shoe-sole, panda-sheet, a4-sheet-mujoco, ...) or FILE.toml"
    )
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--iterations", type=int, default=None, help="most loop iterations (default: the scenario's)")
    add_set_argument(p)
    p.add_argument(
        "--out",
        help="output directory (default runs/NAME-seedN; runs/NAME-images-seedN with --perception images; "
        "the --set keys and values before -seedN)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an earlier run's --out folder (one of a run's files only), --record, --video",
    )
    p.add_argument(
        "--perception",
        choices=["synthetic", "images"],
        default="synthetic",
        help="synthetic: noisy projections of random particles; images: ArUco detections in rendered frames",
    )
    p.add_argument(
        "--detection-jitter",
        type=float,
        default=None,
        metavar="PX",
        help="images: Gaussian noise added to the detected marker centres, px (default 0: the detections as they are)",
    )
    add_recording_arguments(p, video=True, overwrite=False)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from shapeservo._io import check_output
    from shapeservo._validate import noise_within_image
    from shapeservo.errors import InputError
    from shapeservo.servo import simulate
    from shapeservo.sim.outputs import RUN_FILES
    from shapeservo.viz.records import publishing

    if args.seed is not None and args.seed < 0:
        raise InputError(f"--seed {args.seed} must be an integer >= 0")
    if args.out == "":
        raise InputError("--out is empty: give a folder, or no --out for the default (runs/NAME-seedN)")
    if args.detection_jitter is not None and args.perception != "images":
        raise InputError("--detection-jitter is for --perception images (the synthetic matches take noise.sigma_px)")
    if args.detection_jitter is not None and not args.detection_jitter >= 0:
        raise InputError(f"--detection-jitter {args.detection_jitter} must be a number of pixels >= 0")
    scenario, combo = scenario_with_sets(args.scenario, args.sets, command="simulate", reserved=_RESERVED)
    if args.detection_jitter is not None:
        noise_within_image(f"--detection-jitter {args.detection_jitter:g}", args.detection_jitter, scenario.image_size)
    seed = args.seed if args.seed is not None else scenario.seed
    mode = "" if args.perception == "synthetic" else f"-{args.perception}"
    sets = f"-{combo.name}" if combo.assignments else ""
    out = Path(args.out) if args.out is not None else Path("runs") / f"{scenario.name}{mode}{sets}-seed{seed}"
    check_output(out, overwrite=args.overwrite, outputs=RUN_FILES)
    recorder = recorder_from_args(args, fps=recording_fps(args))  # --record / --video checked before the run too
    with publishing(recorder):  # written with the run's folder, or not at all
        result = simulate(
            scenario,
            seed=args.seed,
            iterations=args.iterations,
            out_dir=out,
            overwrite=args.overwrite,
            progress=not args.quiet,
            perception=args.perception,
            detection_jitter_px=args.detection_jitter,
            recorder=recorder,
        )
    label = f" ({combo.label})" if combo.assignments else ""
    print(
        f"{result.scenario}{label} seed {result.seed}: {'converged' if result.converged else 'NOT converged'} after "
        f"{result.iterations} iterations; final max servo error {result.final_max_servo_error_mm:.3f} mm, "
        f"final max tracking error {result.final_max_tracking_error_mm:.3f} mm; median loop "
        f"{result.loop_ms_median:.2f} ms (tracking {result.tracking_ms_median:.2f}, control "
        f"{result.control_ms_median:.2f}, IK {result.ik_ms_median:.2f})"
    )
    if result.varied is not None:
        v = result.varied
        moves = [
            f"{which} patches: "
            + ", ".join(
                f"{name} moved {math.hypot(*v[f'{which}_offset_m'][name]) * 1000:.1f} mm and turned "
                f"{v[f'{which}_turn_deg'][name]:.1f} deg"
                for name in v[f"{which}_offset_m"]
            )
            for which in ("desired", "initial")
            if f"{which}_offset_m" in v
        ]
        print(f"[vary] drew (draw {v['attempt']}): world beta {v['true_bending']:.3f}; " + "; ".join(moves))
    if result.excursions is not None and result.excursions["refused"]:
        ex = result.excursions
        print(
            f"excursions: {ex['searches']} searches; {ex['refused']} planned excursions not started because an "
            "arm's IK could not follow them"
        )
    if result.detected_per_iteration:
        det = sorted(result.detected_per_iteration)
        print(
            f"perception images: markers detected per frame median {det[len(det) // 2]}, min {det[0]} "
            f"of {scenario.template.n}; desired shape inferred within {result.desired_max_inference_error_mm:.2f} mm"
        )
    if result.desired_doubtful or result.initial_doubtful:
        which = " and ".join(
            w for w, f in (("desired", result.desired_doubtful), ("initial", result.initial_doubtful)) if f
        )
        print(f"shapeservo: warning: the {which} shape may be the mirrored buckle (see result.json)", file=sys.stderr)
    if result.tracking_diverged:
        print("shapeservo: warning: the shape tracker diverged", file=sys.stderr)
    if result.message:
        print(f"shapeservo: {result.message}", file=sys.stderr)
    print(f"wrote {out}/result.json, errors.png, shapes.png, trajectory.npz")
    for path in (args.record, args.video):
        if path:
            print(f"wrote {path}")
    return 0 if result.converged else 1
