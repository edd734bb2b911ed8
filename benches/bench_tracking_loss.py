"""Tracking-loss detection: does ``TrackResult.lost`` fire when the matches go bad, and only then?

An episode tracks the 10 x 8 A4 sheet (640 x 480 camera, f = 600 px) while it bends from flat to
curvature 8 1/m over ``GOOD + BAD`` frames. The first shape is inferred from scratch from all 80
particles (1 px noise); then ``GOOD`` good frames, then ``BAD`` loss frames of one of three kinds:

* ``random``: 10 matches at uniformly random pixels of the image, nothing known (the good frames:
  20 random true matches, 1 px noise);
* ``random-known``: the same 10 random pixels while the two gripped 2 x 2 patches are known (the good
  frames: 3 true matches and the patches, the paper's regime);
* ``none``: no match and nothing known (the good frames as in ``random``) while the sheet keeps bending;
* ``slip``: the good frames as in ``random-known`` with the patches' own particles matched too (their
  markers in view); on the loss frames the matches stay true but one patch's known points are 5 cm off
  along the sheet's x axis, as after a slipped grasp or with a wrong grasp offset in the forward kinematics.

Per episode it records whether ``lost`` fired on any good frame (a false alarm) and the first loss frame
on which it fired. The thresholds (``shapeservo.quality.LossThresholds``) were tuned once on seeds 0-9
and frozen; the table reports seeds 100 onwards. A simulated truth with the model's own camera proves
consistency, not validity on real images.

Usage::

    python benches/bench_tracking_loss.py [--episodes 100] [--first-seed 100]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np
from shapeservo import ShapeTracker
from shapeservo import synthetic as syn

GOOD, BAD = 10, 10
KINDS = ("random", "random-known", "none", "slip")
#: How far the slipped patch's known points are off on the ``slip`` loss frames (metres).
SLIP_M = 0.05


@dataclass(frozen=True)
class Episode:
    """One episode: the kind, its seed, false alarms on good frames, and the loss frames until ``lost`` fired."""

    kind: str
    seed: int
    false_alarms: int
    delay: int | None  # 1: fired on the first loss frame; None: never fired
    lost_error_mm: float  # the tracking error on the last loss frame


def run_episode(kind: str, seed: int, slip_m: float = SLIP_M) -> Episode:
    """Runs one episode of ``kind`` with ``seed`` (``slip``: the known points ``slip_m`` off)."""
    rng = np.random.default_rng(seed)
    seq = syn.bend_sequence(frames=GOOD + BAD + 1, max_curvature=8.0)
    camera = syn.default_camera()
    tracker = ShapeTracker(seq.template, camera)
    n, known = seq.template.n, seq.patches.ravel()
    all_ids = np.arange(n)
    tracker.initialize(syn.observe(camera, seq.shapes[0], all_ids, sigma_px=1.0, rng=rng), all_ids)
    false_alarms, delay, error = 0, None, float("nan")
    for k, truth in enumerate(seq.shapes[1:]):
        bad = k >= GOOD
        kid, kpt = (known, truth[known]) if kind in ("random-known", "slip") else (None, None)
        if kind == "slip" and bad:
            kpt = kpt.copy()
            kpt[: seq.patches.shape[1]] += np.array([slip_m, 0.0, 0.0])  # the first patch
        ids, pixels = _matches(kind, bad, truth, camera, rng, n, known)
        result = tracker.track(pixels, ids, known_ids=kid, known_points=kpt)
        if not bad:
            false_alarms += int(result.lost)
        elif result.lost and delay is None:
            delay = k - GOOD + 1
        error = syn.rmse(result.shape, truth) * 1e3
    return Episode(kind, seed, false_alarms, delay, error)


def _matches(
    kind: str, bad: bool, truth: np.ndarray, camera: object, rng: np.random.Generator, n: int, known: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    if bad and kind == "none":
        return np.zeros(0, np.int64), np.zeros((0, 2))
    if kind == "slip":  # 3 random true matches and the patches, good frames and loss frames alike
        free = np.setdiff1d(np.arange(n), known)
        ids = np.union1d(rng.choice(free, size=3, replace=False), known)
        return ids, syn.observe(camera, truth, ids, sigma_px=1.0, rng=rng)  # type: ignore[arg-type]
    if bad:
        ids = np.sort(rng.choice(n, size=10, replace=False))
        return ids, rng.uniform([0.0, 0.0], [640.0, 480.0], (10, 2))
    count = 3 if kind == "random-known" else 20
    ids = np.sort(rng.choice(n, size=count, replace=False))
    return ids, syn.observe(camera, truth, ids, sigma_px=1.0, rng=rng)  # type: ignore[arg-type]


def run(episodes: int, first_seed: int) -> list[Episode]:
    """``episodes`` episodes, the kinds in turn, seeds ``first_seed``, ``first_seed + 1``, ..."""
    return [run_episode(KINDS[e % len(KINDS)], first_seed + e) for e in range(episodes)]


def table(results: list[Episode]) -> str:
    """Per kind: episodes, detected within 1 and 2 frames, never, false alarms, error on the last loss frame."""
    rows = ["| kind | episodes | lost within 1 frame | within 2 frames | never | false alarms (good frames) |"]
    rows.append("|---|---|---|---|---|---|")
    for kind in (*KINDS, "all"):
        sel = [r for r in results if kind in ("all", r.kind)]
        within = [sum(r.delay is not None and r.delay <= d for r in sel) for d in (1, 2)]
        never = sum(r.delay is None for r in sel)
        alarms = sum(r.false_alarms for r in sel)
        rows.append(
            f"| {kind} | {len(sel)} | {within[0]} ({100 * within[0] / len(sel):.0f} %) | "
            f"{within[1]} ({100 * within[1] / len(sel):.0f} %) | {never} | {alarms} of {len(sel) * GOOD} |"
        )
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--first-seed", type=int, default=100, help="tuned on 0-9; report on seeds not tuned on")
    args = parser.parse_args()
    results = run(args.episodes, args.first_seed)
    print(table(results))
    errors = [r.lost_error_mm for r in results if r.kind in ("random", "random-known")]
    print(f"tracking error on the last loss frame (random kinds): median {np.median(errors):.0f} mm")
    count = max(1, args.episodes // len(KINDS))
    print(
        f"\nslips smaller than {100 * SLIP_M:.0f} cm ({count} episodes each, the seeds of the slip episodes above):\n"
    )
    print("| slip | lost within 1 loss frame | ever (10 loss frames) | false alarms (good frames) |")
    print("|---|---|---|---|")
    for cm in (1, 2, 3, 4):
        sel = [run_episode("slip", args.first_seed + 3 + len(KINDS) * e, cm / 100) for e in range(count)]
        first, ever = sum(r.delay == 1 for r in sel), sum(r.delay is not None for r in sel)
        print(f"| {cm} cm | {first} of {count} | {ever} of {count} | {sum(r.false_alarms for r in sel)} |")


if __name__ == "__main__":
    main()
