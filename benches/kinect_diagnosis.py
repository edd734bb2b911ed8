"""Where the from-scratch error on the Kinect paper sequence comes from (issue 12).

    python benches/kinect_diagnosis.py [PATH]   # default ../shared/datasets/kinect_paper/kinect_paper.npz

Per frame 1-9 (template: frame 0's ground truth, as in ``eval-sft``):

* ``offset px``, ``GT px``: mean and RMS of (ground truth projected with K) - q_px, and the
  RMS left once 1 px is subtracted from q_px (``--pixel-origin 1``: MATLAB counts pixels from 1).
* ``strain %``: mean and RMS relative length change of the mesh edges of the frame's ground truth
  against the template: how far the ground truth itself is from an isometry of the template.
* ``PBD``, ``ref``: RMSE (mm) of Particle-SfT and of the refinement, pixel origin 0 / 1.
* ``depth/lat``: the refined error (origin 1) split into its part along the line of sight of the
  ground-truth point and the part across it; ``floor``: the RMSE of the ground truth to the
  nearest points of the (origin 1) lines of sight, the lateral error of a shape that reprojects exactly.
* ``scale``: the factor s minimising |s X - GT| for the refined shape X, and the RMSE after it.
* ``edge/inner``: refined RMSE on the boundary particles and the others.
* ``oracle``: the refinement without prior (b = 0) and with edge stiffness 1000 (nearly hard
  isometry) started at the ground
  truth itself, with the exact projections of the ground truth as matches: what an isometric
  maximum-likelihood fit of this template leaves even with perfect pixels and start.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np
from shapeservo import Camera, RefineParams, ShapeTracker, Template
from shapeservo.evaluation import load_sft_dataset

MM = 1e3
DEFAULT = "../shared/datasets/kinect_paper/kinect_paper.npz"


def _project(k: np.ndarray, x: np.ndarray) -> np.ndarray:
    p = x @ k.T
    return p[:, :2] / p[:, 2:]


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt((v**2).sum(axis=-1).mean()))


def _boundary(template: Template) -> np.ndarray:
    count = Counter(tuple(sorted((t[a], t[b]))) for t in template.triangles for a, b in ((0, 1), (1, 2), (2, 0)))
    mask = np.zeros(template.n, bool)
    for edge, c in count.items():
        if c == 1:
            mask[list(edge)] = True
    return mask


def _split(x: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """RMS of x - gt along the line of sight of gt and across it."""
    e, u = x - gt, gt / np.linalg.norm(gt, axis=1, keepdims=True)
    along = (e * u).sum(axis=1)
    return float(np.sqrt((along**2).mean())), _rms(e - along[:, None] * u)


def _lengths(template: Template, x: np.ndarray) -> np.ndarray:
    e = template.edges_a
    return np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)


def _row(k: int, data: dict, template: Template, trackers: tuple[ShapeTracker, ShapeTracker]) -> list[float]:
    gt, q, K = data["gt"][k], data["q"][k], data["K"]
    ids = np.arange(template.n)
    d = _project(K, gt) - q
    strain = _lengths(template, gt) / _lengths(template, template.rest) - 1.0
    rmse = {o: [_rms(trackers[0].initialize(q - o, ids, refine=r) - gt) for r in (False, True)] for o in (0, 1)}
    x = trackers[0].initialize(q - 1, ids, refine=True)
    rays = Camera(K).rays(q - 1)
    floor = _rms((gt * rays).sum(axis=1, keepdims=True) * rays - gt)
    s = float((x * gt).sum() / (x * x).sum())
    edge = data["boundary"]
    oracle = trackers[1]
    oracle.reset(gt)
    xo = oracle.track(_project(K, gt), ids, refine=True).shape
    return [
        *d.mean(axis=0), _rms(d), _rms(d + 1.0), strain.mean() * 100, np.sqrt((strain**2).mean()) * 100,
        rmse[0][0] * MM, rmse[0][1] * MM, rmse[1][0] * MM, rmse[1][1] * MM,
        *(v * MM for v in _split(x, gt)), floor * MM, s, _rms(s * x - gt) * MM,
        _rms((x - gt)[edge]) * MM, _rms((x - gt)[~edge]) * MM, _rms(xo - gt) * MM,
    ]  # fmt: skip


# (heading, number format) of each group of columns of a row of `_row`.
COLUMNS = [
    ("offset px", "{:+.2f} {:+.2f}"), ("GT px", "{:.2f} {:.2f}"), ("strain %", "{:+.2f} {:.2f}"),
    ("PBD 0/1", "{:.2f} {:.2f}"), ("ref 0/1", "{:.2f} {:.2f}"), ("depth/lat", "{:.2f} {:.2f}"),
    ("floor", "{:.2f}"), ("scale", "{:.4f}"), ("after", "{:.2f}"), ("edge/inner", "{:.2f} {:.2f}"),
    ("oracle", "{:.2f}"),
]  # fmt: skip


def _line(label: str, row: np.ndarray) -> str:
    cells, k = [f"{label:>5}"], 0
    for head, fmt in COLUMNS:
        width = fmt.count("{")
        cells.append(f"{fmt.format(*row[k : k + width]):>{max(len(head), 5 * width + 1)}}")
        k += width
    return "  ".join(cells)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", nargs="?", default=DEFAULT, help=f"the dataset (default {DEFAULT})")
    args = parser.parse_args()
    raw = load_sft_dataset(args.path)
    gt = np.transpose(raw["P_gt"], (0, 2, 1)) / MM
    template = Template(gt[raw["template_frame"]], bending=0.4)
    camera = Camera(raw["K"])
    trackers = (
        ShapeTracker(template, camera),
        ShapeTracker(template, camera, refine=RefineParams(stiffness=1000.0, bending=0.0, max_iters=2000)),
    )
    data = {"gt": gt, "q": np.transpose(raw["q_px"], (0, 2, 1)), "K": raw["K"], "boundary": _boundary(template)}
    frames = [k for k in range(len(gt)) if k != raw["template_frame"]]
    rows = np.array([_row(k, data, template, trackers) for k in frames])
    widths = [max(len(h), 5 * f.count("{") + 1) for h, f in COLUMNS]
    print("  ".join(["frame", *(f"{h:>{w}}" for (h, _), w in zip(COLUMNS, widths, strict=True))]))
    for k, r in zip(frames, rows, strict=True):
        print(_line(str(k), r))
    print(_line("mean", rows.mean(axis=0)))


if __name__ == "__main__":
    main()
