"""Issue 12's synthetic checks, Particle-SfT alone against Particle-SfT + refinement.

    python benches/refine_accuracy.py [--seeds 100-109] [--outliers 0.05]

A4 10 x 8 sheet rolled on a cylinder 0.5 m from a 640 x 480, f = 600 px camera,
every particle seen. Rows: noise-free (1/r = +-5 /m), 1 px noise worst and mean
over the seeds, tight bend (1/r = +-12 /m, noise-free), and the mean error with
5 % (``--outliers``) of the matches replaced by uniform random pixels over the mean without them.
The refinement's parameters were chosen on seeds 0-9; report on others.

``--minima`` prints instead, for the 1 px fits, each seed's error and objective E from scratch
beside those of the same refinement started at the truth (a tracking frame from the noise-free
shape): equal E means the fit from scratch found the minimum the truth's basin holds (its error is
the estimator's, not the solver's); a higher E, a worse local minimum.
"""

from __future__ import annotations

import argparse

import numpy as np
from shapeservo import ShapeTracker
from shapeservo import synthetic as syn

MM = 1e-3


def _pixels(camera, truth, *, sigma_px: float, seed: int, outliers: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    px = syn.observe(camera, truth, np.arange(len(truth)), sigma_px=sigma_px, rng=rng)
    return syn.with_random_matches(px, fraction=outliers, size=(640, 480), rng=rng) if outliers else px


def _errors(curvature: float, seeds: list[int], *, sigma_px: float, outliers: float = 0.0) -> np.ndarray:
    """RMSE (mm) per seed, columns: Particle-SfT alone, with refinement."""
    sheet, camera = syn.a4_sheet(), syn.default_camera()
    truth = syn.cylinder_bend(sheet.rest, curvature)
    tracker, out = ShapeTracker(sheet, camera), []
    for s in seeds:
        px = _pixels(camera, truth, sigma_px=sigma_px, seed=s, outliers=outliers)
        row = [tracker.initialize(px, np.arange(sheet.n), refine=r) for r in (False, True)]
        out.append([syn.rmse(shape, truth) / MM for shape in row])
    return np.array(out)


def minima(curvature: float, seeds: list[int]) -> None:
    """Per seed: RMSE (mm) and E of the fit from scratch and of the refinement started at the truth."""
    sheet, camera = syn.a4_sheet(), syn.default_camera()
    truth = syn.cylinder_bend(sheet.rest, curvature)
    ids = np.arange(sheet.n)
    print(f"1/r = {curvature:+g} /m, 1 px: seed, from scratch (mm, E), started at the truth (mm, E)")
    for s in seeds:
        px = _pixels(camera, truth, sigma_px=1.0, seed=s)
        scratch = ShapeTracker(sheet, camera).initialize_result(px, ids, refine=True)
        warm = ShapeTracker(sheet, camera)
        warm.initialize(camera.project(truth), ids, refine=False)
        at_truth = warm.track(px, ids, refine=True)
        assert scratch.refinement is not None and at_truth.refinement is not None
        a, b = scratch.refinement.cost_after, at_truth.refinement.cost_after
        if abs(a - b) <= 1e-3 * b:
            note = "same minimum"
        else:
            note = "worse local minimum" if a > b else "lower E than the truth's basin"
        print(
            f"  {s}: {syn.rmse(scratch.shape, truth) / MM:6.3f} mm  E {a:9.4f}  |  "
            f"{syn.rmse(at_truth.shape, truth) / MM:6.3f} mm  E {b:9.4f}  {note}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="100-109", help="first-last noise seeds (default: 100-109)")
    parser.add_argument("--outliers", type=float, default=0.05, help="fraction of random matches (default: 0.05)")
    parser.add_argument("--minima", action="store_true", help="per seed: from scratch against started at the truth")
    args = parser.parse_args()
    if not 0.0 < args.outliers < 1.0:
        parser.error(f"--outliers {args.outliers} is not a fraction in (0, 1)")
    lo, hi = (int(v) for v in args.seeds.split("-"))
    seeds = list(range(lo, hi + 1))
    if args.minima:
        for k in (5.0, -5.0):
            minima(k, seeds)
        return
    print(f"{'check':<34} {'1/r':>5}  {'PBD':>8}  {'refined':>8}")
    for k in (5.0, -5.0):
        e = _errors(k, [0], sigma_px=0.0)[0]
        print(f"{'noise-free, mm':<34} {k:>5.0f}  {e[0]:8.3f}  {e[1]:8.3f}")
    for k in (5.0, -5.0):
        e = _errors(k, seeds, sigma_px=1.0)
        print(f"{f'1 px, worst of seeds {args.seeds}, mm':<34} {k:>5.0f}  {e[:, 0].max():8.3f}  {e[:, 1].max():8.3f}")
        print(f"{f'1 px, mean of seeds {args.seeds}, mm':<34} {k:>5.0f}  {e[:, 0].mean():8.3f}  {e[:, 1].mean():8.3f}")
        dirty = _errors(k, seeds, sigma_px=1.0, outliers=args.outliers)
        ratio = dirty.mean(axis=0) / e.mean(axis=0)
        label = f"1 px + {args.outliers * 100:g} % random matches / clean"
        print(f"{label:<34} {k:>5.0f}  {ratio[0]:8.2f}  {ratio[1]:8.2f}")
        print(f"{'  worst seed with them, mm':<34} {k:>5.0f}  {dirty[:, 0].max():8.3f}  {dirty[:, 1].max():8.3f}")
    for k in (12.0, -12.0):
        e = _errors(k, [0], sigma_px=0.0)[0]
        print(f"{'tight bend, noise-free, mm':<34} {k:>5.0f}  {e[0]:8.3f}  {e[1]:8.3f}")


if __name__ == "__main__":
    main()
