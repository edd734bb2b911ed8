"""Perception speed and accuracy on rendered 640 x 480 frames of the 10 x 8 A4 marker sheet.

Measures (medians, ``time.perf_counter``, after a warm-up): ArucoMatcher detection
time per frame (target <= 5 ms), detection rate and centre error; KltMatcher time
per frame on 80 points (target <= 3 ms) and its drift after 100 frames without
re-detection (target <= 1 px); renderer time per frame.

Usage::

    python benches/bench_perception.py [--frames 100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from shapeservo import synthetic as syn
from shapeservo.perception import ArucoMatcher, KltMatcher
from shapeservo.printable import MarkerSpec, default_marker_size, smallest_dictionary
from shapeservo.render import Renderer


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100)
    args = ap.parse_args()
    sheet, cam = syn.a4_sheet(), syn.default_camera()
    spec = MarkerSpec(smallest_dictionary(sheet.n), default_marker_size(sheet), np.arange(sheet.n))
    r = Renderer(sheet, spec, cam)
    n = args.frames
    shapes = []
    for i, k in enumerate(np.linspace(0.0, 5.0, n)):
        s = syn.cylinder_bend(sheet.rest, k, depth=0.5)
        a = 0.15 * np.sin(2 * np.pi * i / n)
        R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        c = np.array([0.0, 0.0, 0.5])
        shapes.append((s - c) @ R.T + c + [0.02 * np.sin(2 * np.pi * i / n), 0, 0])
    rng = np.random.default_rng(1)
    t_render, images = [], []
    for s in shapes:
        t0 = time.perf_counter()
        images.append(r.render(s, noise_sigma=2.0, rng=rng))
        t_render.append(time.perf_counter() - t0)
    aruco = ArucoMatcher(spec)
    aruco.match(images[0])
    t_det, seen, total, errs = [], 0, 0, []
    for s, img in zip(shapes, images, strict=True):
        t0 = time.perf_counter()
        res = aruco.match(img)
        t_det.append(time.perf_counter() - t0)
        seen += res.n_seen
        total += int(r.marker_visible(s).sum())
        errs.append(np.linalg.norm(res.pixels - cam.project(s)[res.ids], axis=1))
    err = np.concatenate(errs)
    klt = KltMatcher(aruco, reseed_fraction=0.0)
    t_klt = []
    final = None
    for img in images:
        t0 = time.perf_counter()
        final = klt.match(img)
        t_klt.append(time.perf_counter() - t0)
    drift = np.linalg.norm(final.pixels - cam.project(shapes[-1])[final.ids], axis=1)
    smooth = Renderer(sheet, spec, cam, interpolation="smooth")
    t_smooth = []
    for s in shapes[:20]:
        t0 = time.perf_counter()
        smooth.render(s, noise_sigma=2.0, rng=rng)
        t_smooth.append(time.perf_counter() - t0)
    print(
        f"render: median {np.median(t_render) * 1e3:.1f} ms/frame (linear), "
        f"{np.median(t_smooth) * 1e3:.1f} ms/frame (smooth, thin-plate spline)"
    )
    print(
        f"aruco: median {np.median(t_det) * 1e3:.2f} ms/frame (target <= 5), detected {seen / total:.1%} "
        f"of visible markers (>= 95 %), centre error median {np.median(err):.3f} px (<= 0.5), "
        f"p95 {np.percentile(err, 95):.3f} px"
    )
    print(
        f"klt: median {np.median(t_klt[1:]) * 1e3:.2f} ms/frame on {final.n_seen} points (target <= 3), "
        f"drift after {n} frames median {np.median(drift):.3f} px (<= 1), max {drift.max():.3f} px; "
        f"{klt.detections} detection(s)"
    )


if __name__ == "__main__":
    main()
