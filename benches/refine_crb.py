"""The Cramer-Rao bound of Shape-from-Template under isometry, and the chord bias.

    python benches/refine_crb.py [--sigma-px 1.0]

For the A4 10 x 8 sheet rolled on a cylinder 0.5 m from the default camera, with
every particle seen and Gaussian pixel noise sigma: A is the Jacobian of the
pixels, C that of the mesh-edge lengths, N a basis of C's null space (the
first-order isometric motions). An unbiased estimator has at best the covariance
sigma^2 N (N^T A^T A N)^-1 N^T (linearised at the truth). Printed: its RMSE, the
share of it that is rigid motion, the median and 90th percentile of the worst of
10 draws (2,000 draws), and the bias that holding the flat rest lengths instead
of the bent chords causes (the hard-constrained fit to exact pixels).
"""

from __future__ import annotations

import argparse

import numpy as np
from shapeservo import synthetic as syn

MM = 1e-3


def jacobians(truth: np.ndarray, edges: np.ndarray, focal_px: float) -> tuple[np.ndarray, np.ndarray]:
    """A (pixels, 2n x 3n) and C (edge lengths, m x 3n) at the shape."""
    n = len(truth)
    a = np.zeros((2 * n, 3 * n))
    for i, (x, y, z) in enumerate(truth):
        a[2 * i, 3 * i : 3 * i + 3] = focal_px * np.array([1 / z, 0, -x / z**2])
        a[2 * i + 1, 3 * i : 3 * i + 3] = focal_px * np.array([0, 1 / z, -y / z**2])
    c = np.zeros((len(edges), 3 * n))
    for e, (i, j) in enumerate(edges):
        u = (truth[i] - truth[j]) / np.linalg.norm(truth[i] - truth[j])
        c[e, 3 * i : 3 * i + 3], c[e, 3 * j : 3 * j + 3] = u, -u
    return a, c


def rigid_basis(truth: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the 6 rigid motions of the shape (3n x 6)."""
    centre, vectors = truth.mean(axis=0), []
    for axis in np.eye(3):
        vectors.append(np.tile(axis, (len(truth), 1)).ravel())
        vectors.append(np.cross(axis, truth - centre).ravel())
    return np.linalg.qr(np.array(vectors).T)[0]


def report(curvature: float, sigma_px: float, rng: np.random.Generator) -> str:
    sheet = syn.a4_sheet()
    edges, truth = np.array(sheet.edges_a), syn.cylinder_bend(sheet.rest, curvature)
    a, c = jacobians(truth, edges, 600.0)
    _, s, vt = np.linalg.svd(c)
    null = vt[(s > 1e-9 * s[0]).sum() :].T
    inverse = sigma_px**2 * np.linalg.inv(null.T @ a.T @ a @ null)
    cov = null @ inverse @ null.T
    n = len(truth)
    rigid = np.trace(rigid_basis(truth).T @ cov @ rigid_basis(truth)) / np.trace(cov)
    root = null @ np.linalg.cholesky(inverse)
    draws = np.sqrt(np.sum((root @ rng.normal(size=(root.shape[1], 2000))) ** 2, axis=0) / n)
    worst = draws.reshape(-1, 10).max(axis=1)
    rest = sheet.rest
    excess = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1) - np.linalg.norm(
        truth[edges[:, 0]] - truth[edges[:, 1]], axis=1
    )
    kkt = np.block([[a.T @ a, c.T], [c, np.zeros((len(edges), len(edges)))]])
    step = np.linalg.lstsq(kkt, np.concatenate([np.zeros(3 * n), excess]), rcond=None)[0][: 3 * n]
    bias = np.sqrt(np.mean(np.sum(step.reshape(-1, 3) ** 2, axis=1)))
    return (
        f"{curvature:>5.0f}  {np.sqrt(np.trace(cov) / n) / MM:9.2f}  {rigid:6.0%}  "
        f"{np.median(worst) / MM:10.2f}  {np.quantile(worst, 0.9) / MM:8.2f}  {bias / MM:10.3f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sigma-px", type=float, default=1.0, help="pixel noise (default: 1.0)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print("  1/r  CRB RMSE mm  rigid  worst-of-10  (90 %)  chord bias mm")
    for curvature in (5.0, -5.0, 12.0, -12.0):
        print(report(curvature, args.sigma_px, rng))


if __name__ == "__main__":
    main()
