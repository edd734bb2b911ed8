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


def _eval_tracking(args: argparse.Namespace) -> int:
    from shapeservo.evaluation import eval_tracking_matches

    counts = [int(v) for v in str(args.counts).split(",") if v.strip()]
    report = eval_tracking_matches(
        frames=args.frames, counts=counts, draws=args.draws, seed=args.seed, max_curvature=args.curvature
    )
    print(report.table())
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "eval_tracking.json").write_text(json.dumps(report.to_dict(), indent=2))
        report.plot(out / "eval_tracking.png")
        print(f"wrote {out / 'eval_tracking.json'} and {out / 'eval_tracking.png'}")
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
    result = simulate(
        scenario,
        seed=args.seed,
        iterations=args.iterations,
        out_dir=out,
        progress=not args.quiet,
        perception=args.perception,
        detection_jitter_px=args.detection_jitter,
    )
    print(
        f"{result.scenario} seed {result.seed}: {'converged' if result.converged else 'NOT converged'} after "
        f"{result.iterations} iterations; final max servo error {result.final_max_servo_error_mm:.3f} mm, "
        f"final max tracking error {result.final_max_tracking_error_mm:.3f} mm; median loop "
        f"{result.loop_ms_median:.2f} ms (tracking {result.tracking_ms_median:.2f}, control "
        f"{result.control_ms_median:.2f}, IK {result.ik_ms_median:.2f})"
    )
    if result.detected_per_iteration:
        det = sorted(result.detected_per_iteration)
        print(
            f"perception images: markers detected per frame median {det[len(det) // 2]}, min {det[0]} "
            f"of {scenario.template.n}; desired shape inferred within {result.desired_max_inference_error_mm:.2f} mm"
        )
    if result.tracking_diverged:
        print("shapeservo: warning: the shape tracker diverged", file=sys.stderr)
    if result.message:
        print(f"shapeservo: {result.message}", file=sys.stderr)
    print(f"wrote {out}/result.json, errors.png, shapes.png, trajectory.npz")
    return 0 if result.converged else 1


def _make_template(args: argparse.Namespace) -> int:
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
    )
    for what, path in out.items():
        print(f"wrote {what}: {path}")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from shapeservo.calibration import Board, calibrate, save_camera

    board = Board(args.board, args.cols, args.rows, args.square, args.marker or 0.0, args.dict)
    result = calibrate(args.images, board, names=args.images)
    for name in result.rejected:
        print(f"shapeservo: warning: board not found in {name}; view refused", file=sys.stderr)
    save_camera(result.camera, args.out, rms=result.rms)
    print(f"used {len(result.used)} of {len(args.images)} views; reprojection RMS {result.rms:.4f} px")
    print(result.camera)
    print(f"wrote {args.out}")
    return 0


def _track(args: argparse.Namespace) -> int:
    import logging

    import numpy as np

    from shapeservo.camera import Camera
    from shapeservo.perception import ArucoMatcher, KltMatcher, open_source, track_frames
    from shapeservo.printable import load_marker_template

    logging.basicConfig(level=logging.WARNING, format="shapeservo: warning: %(message)s")
    template, spec = load_marker_template(args.template)
    camera = Camera.load(args.camera)
    known_ids = known_points = None
    if args.patches:
        try:
            with np.load(args.patches, allow_pickle=False) as data:
                known_ids = np.asarray(data["ids"], dtype=np.int64).reshape(-1)
                known_points = np.asarray(data["points"], dtype=np.float64)
        except (OSError, ValueError, KeyError) as exc:
            raise ShapeServoError(f"cannot read patches file {args.patches} (NPZ with ids, points): {exc}") from exc
    aruco = ArucoMatcher(spec)
    matcher: ArucoMatcher | KltMatcher = aruco
    if args.matcher == "klt":
        matcher = KltMatcher(aruco, redetect_every=args.redetect_every)
    frames = open_source(args.source)
    run = track_frames(
        frames,
        template,
        camera,
        matcher,
        known_ids=known_ids,
        known_points=known_points,
        overlay=args.overlay,
        progress=not args.quiet,
    )
    run.save(args.out)
    bad = int((~run.ok).sum())
    print(
        f"{len(run.ok)} frames, {bad} flagged without a tracked shape; particles seen per frame: "
        f"median {int(np.median(run.n_seen))}, min {int(run.n_seen.min())}"
    )
    print(f"wrote {args.out}" + (f" and {args.overlay}" if args.overlay else ""))
    return 0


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

    p = sub.add_parser(
        "eval-tracking",
        help="tracking RMS error and time against the number of matches on a rendered sequence (Fig. 4)",
    )
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--counts", default="1,2,3,5,10,20,40,80", help="numbers of matches, comma separated")
    p.add_argument("--draws", type=int, default=5, help="random draws of the matches per count")
    p.add_argument("--curvature", type=float, default=8.0, help="final curvature, 1/m")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="directory: writes eval_tracking.json and eval_tracking.png")
    p.set_defaults(run=_eval_tracking)

    p = sub.add_parser("simulate", help="closed-loop shape servoing of a built-in scenario or a TOML file")
    p.add_argument("scenario", help="built-in name (a4-sheet, shoe-sole, panda-sheet) or FILE.toml")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--iterations", type=int, default=None, help="most loop iterations (default: the scenario's)")
    p.add_argument("--out", help="output directory (default runs/NAME-seedN)")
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
        help="images: Gaussian noise added to the detected marker centres, px (default: the scenario's sigma_px)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_simulate)

    p = sub.add_parser("make-template", help="printable ArUco marker sheet (PDF, PNG) and its template file")
    p.add_argument("--rows", type=int, required=True)
    p.add_argument("--cols", type=int, required=True)
    p.add_argument("--width", type=float, required=True, help="span of the particle columns, m")
    p.add_argument("--height", type=float, required=True, help="span of the particle rows, m")
    p.add_argument("--dict", default=None, help="ArUco dictionary (default: the smallest 4x4 one that fits)")
    p.add_argument("--marker-size", type=float, default=None, help="marker side, m (default 0.65 x spacing)")
    p.add_argument("--dpi", type=float, default=300.0, help="PNG resolution")
    p.add_argument("--beta", type=float, default=1.0, help="bending strength stored in the template")
    p.add_argument("--out", required=True, help="NAME: writes NAME.npz, NAME.json, NAME.png, NAME.pdf")
    p.set_defaults(run=_make_template)

    p = sub.add_parser("calibrate", help="camera calibration from chessboard or ChArUco views")
    p.add_argument("images", nargs="+")
    p.add_argument("--board", choices=["chessboard", "charuco"], default="chessboard")
    p.add_argument("--cols", type=int, default=10, help="squares across")
    p.add_argument("--rows", type=int, default=7, help="squares down")
    p.add_argument("--square", type=float, default=0.025, help="square side, m")
    p.add_argument("--marker", type=float, default=None, help="ChArUco marker side, m")
    p.add_argument("--dict", default="DICT_4X4_50", help="ChArUco dictionary")
    p.add_argument("--out", default="camera.yaml", help="camera file (.yaml or .json)")
    p.set_defaults(run=_calibrate)

    p = sub.add_parser("track", help="track a marker sheet in a video, an image folder or a camera")
    p.add_argument("source", help="video file, folder of images or camera index")
    p.add_argument("--template", required=True, help="template NPZ written by make-template (with NAME.json)")
    p.add_argument("--camera", required=True, help="camera file (.yaml or .json)")
    p.add_argument("--patches", help="NPZ with ids (k,) and points (k, 3) or (frames, k, 3) of gripped particles")
    p.add_argument("--matcher", choices=["aruco", "klt"], default="aruco")
    p.add_argument("--redetect-every", type=int, default=10, help="KLT: detect markers every N frames")
    p.add_argument("--out", default="shapes.npz")
    p.add_argument("--overlay", help="write an overlay video (mp4)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_track)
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
