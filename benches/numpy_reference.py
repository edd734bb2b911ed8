"""Pure-NumPy reference implementation of Algorithm 1 (improved Particle-SfT).

The constraint arrays come from the Rust core (``template._core.constraint_arrays()``:
pairs (K, 2) in colour order, rest lengths, strengths, group boundaries (G + 1,)),
so the reference projects exactly the same constraints in exactly the same order
as ``pbd_core::Constraints::project``. The constraints of one colour touch
disjoint particles, so a whole group is one vectorised update of eq. (2):

    Δx_i = -s α (|x_i - x_j| - l) (x_i - x_j) / |x_i - x_j|,   Δx_j = -Δx_i,   α = 0.5.

The floating-point operations follow the Rust kernel's order. The portable and
AVX2 kernels compute 1/|d| to a few ulp (an estimate and Newton steps, fused
multiply-adds): they agree with this reference to rounding (1.3e-14 m after 100
frames of 50 iterations, ``PBD_CORE_KERNEL=avx2``). The AVX-512 kernel takes one
Newton step after ``vrsqrt14pd``, which holds each constraint up to 5.6e-9 of its
length short (``pbd_core::packed``): the shapes part by up to 8e-9 m here,
bounded over frames (4.3e-9 after 25 frames, 8.1e-9 after 200). TOLERANCE_M
(1e-7 m) covers both with a margin of 12 and is 100 times below the tracker's ε.

Run as a script to check the agreement with the Rust tracker on the 10 x 8
tracking sequence (asserts max |x_rust - x_numpy| <= TOLERANCE_M)::

    python benches/numpy_reference.py [--iters 50] [--frames 100]
"""

from __future__ import annotations

import argparse
import itertools
from dataclasses import dataclass

import numpy as np

ALPHA = 0.5
#: Largest coordinate difference (m) between this reference and the Rust tracker that the
#: checks accept (the module docs say why).
TOLERANCE_M = 1e-7


@dataclass(frozen=True)
class Group:
    """One colour group: particle indices, rest lengths and gains s·α."""

    i: np.ndarray
    j: np.ndarray
    rest: np.ndarray
    gain: np.ndarray


@dataclass(frozen=True)
class Outcome:
    """What one call of :meth:`NumpyTracker.track` did (mirrors ``TrackOutcome``)."""

    iterations: int
    residual: float
    converged: bool
    flipped: bool


def constraint_groups(template: object) -> list[Group]:
    """The colour groups of a ``shapeservo.Template`` (or its ``_core``), from the Rust core."""
    core = getattr(template, "_core", template)
    pairs, rest, strength, bounds = core.constraint_arrays()
    pairs = np.asarray(pairs, dtype=np.int64)
    rest = np.asarray(rest, dtype=np.float64)
    gain = np.asarray(strength, dtype=np.float64) * ALPHA
    groups = []
    for a, b in itertools.pairwise(bounds):
        i, j = pairs[a:b, 0], pairs[a:b, 1]
        if len(np.unique(np.concatenate([i, j]))) != 2 * (b - a):
            raise ValueError(f"colour group {a}:{b} is not vertex-disjoint")
        groups.append(Group(i.copy(), j.copy(), rest[a:b].copy(), gain[a:b].copy()))
    return groups


def _norm(d: np.ndarray) -> np.ndarray:
    """Row norms, summed x² + y² + z² left to right as nalgebra does."""
    return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])


def project(groups: list[Group], x: np.ndarray) -> None:
    """One pass of eq. (2) over every constraint, group by group, in place on x (n, 3)."""
    tiny = np.finfo(np.float64).tiny
    for g in groups:
        d = x[g.i] - x[g.j]
        dd = d * d
        length = np.sqrt(dd[:, 0] + dd[:, 1] + dd[:, 2])  # x² + y² + z², left to right
        # Same operation order as the kernel: d * (gain * (len - rest) / len).
        if length.min() > tiny:
            scale = g.gain * (length - g.rest) / length
        else:  # coincident particles are left alone, as in the kernel
            ok = length > tiny
            scale = np.where(ok, g.gain * (length - g.rest) / np.where(ok, length, 1.0), 0.0)
        step = d * scale[:, None]
        x[g.i] -= step
        x[g.j] += step


class NumpyTracker:
    """Algorithm 1 in NumPy with the same interface shape as ``pbd_core::Tracker``.

    Args:
        template: a ``shapeservo.Template``; its constraints are taken from the Rust core.
        max_iters, solver_iters, eps, damping: maxIters, solverIters, ε (m) and μ.
    """

    def __init__(
        self,
        template: object,
        *,
        max_iters: int = 2000,
        solver_iters: int = 2,
        eps: float = 1e-5,
        damping: float = 0.2,
    ) -> None:
        self.groups = constraint_groups(template)
        self.max_iters = int(max_iters)
        self.solver_iters = int(solver_iters)
        self.eps = float(eps)
        self.damping = float(damping)
        self.shape = np.array(template.rest, dtype=np.float64)

    def reset(self, shape: np.ndarray) -> None:
        """Replaces the stored shape (the warm start of the next frame)."""
        self.shape = np.array(shape, dtype=np.float64, copy=True)

    def track(self, ids: np.ndarray, rays: np.ndarray, known_ids: np.ndarray, known_points: np.ndarray) -> Outcome:
        """Algorithm 1, warm-started from the stored shape.

        Args:
            ids: (k,) visible particle ids.
            rays: (k, 3) their lines of sight (normalised here, as the core does).
            known_ids, known_points: gripped particles and their positions.
        """
        ids = np.asarray(ids, dtype=np.int64)
        rays = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
        rays = rays / _norm(rays)[:, None]
        known_ids = np.asarray(known_ids, dtype=np.int64)
        known_points = np.asarray(known_points, dtype=np.float64).reshape(-1, 3)
        keep = 1.0 - self.damping
        x = self.shape
        v = np.zeros_like(x)  # l.1
        iterations, residual, converged = 0, float("inf"), False
        n = len(x)
        while iterations < self.max_iters:
            p = x + v * keep  # l.3
            if len(ids):
                q = p[ids]
                dot = rays[:, 0] * q[:, 0] + rays[:, 1] * q[:, 1] + rays[:, 2] * q[:, 2]
                p[ids] = rays * dot[:, None]  # l.4, eq. (3)
            for _ in range(self.solver_iters):
                project(self.groups, p)  # l.6, eq. (2)
                p[known_ids] = known_points  # l.7
            v = p - x  # l.9
            # Sequential sum as in the Rust loop (cumsum accumulates in order; np.sum is pairwise).
            sum_sq = float(np.cumsum(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])[-1])
            x = p  # l.10
            iterations += 1
            residual = float(np.sqrt(sum_sq / n))
            if residual <= self.eps:
                converged = True
                break
        flipped = False
        if len(known_ids) == 0:
            mean_z = float(np.mean(x[:, 2]))
            if mean_z < 0.0:  # l.13-14
                x = -x
                flipped = True
        self.shape = x
        return Outcome(iterations, residual, converged, flipped)


@dataclass(frozen=True)
class Frame:
    """Inputs of one frame of the tracking sequence."""

    ids: np.ndarray
    pixels: np.ndarray
    rays: np.ndarray
    known_ids: np.ndarray
    known_points: np.ndarray
    truth: np.ndarray


def tracking_frames(*, frames: int = 100, visible: int = 3, seed: int = 0) -> tuple[object, object, list[Frame]]:
    """The inputs of ``shapeservo.evaluation.eval_tracking`` (noise-free), frame by frame.

    Returns (sequence, camera, frames).
    """
    from shapeservo.synthetic import bend_sequence, default_camera, observe

    seq = bend_sequence(frames=frames)
    camera = default_camera()
    rng = np.random.default_rng(seed)
    known = seq.patches.ravel()
    out = []
    for truth in seq.shapes:
        ids = np.sort(rng.choice(seq.template.n, size=visible, replace=False))
        pixels = observe(camera, truth, ids, sigma_px=0.0, rng=rng)
        out.append(Frame(ids, pixels, camera.rays(pixels), known, truth[known], truth))
    return seq, camera, out


def compare_with_rust(*, iters: int = 50, frames: int = 100, solver_iters: int = 2) -> float:
    """Runs the Rust tracker (``shapeservo.ShapeTracker``) and the NumPy reference on
    the same sequence with ε = 0 and a fixed number of iterations per frame, each
    warm-started from its own previous shape (the first frame from the true flat
    shape). Returns the largest coordinate difference over all frames, metres.
    """
    from shapeservo import ShapeTracker

    seq, camera, inputs = tracking_frames(frames=frames)
    rust = ShapeTracker(seq.template, camera, max_iters=iters, solver_iters=solver_iters, eps=0.0)
    ref = NumpyTracker(seq.template, max_iters=iters, solver_iters=solver_iters, eps=0.0)
    rust.reset(seq.shapes[0])
    ref.reset(seq.shapes[0])
    worst = 0.0
    for f in inputs:
        r = rust.track(f.pixels, f.ids, known_ids=f.known_ids, known_points=f.known_points)
        o = ref.track(f.ids, f.rays, f.known_ids, f.known_points)
        if r.iterations != o.iterations:
            raise AssertionError(f"iterations differ: rust {r.iterations}, numpy {o.iterations}")
        worst = max(worst, float(np.max(np.abs(r.shape - ref.shape))))
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iters", type=int, default=50, help="iterations per frame (eps = 0)")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--tol", type=float, default=TOLERANCE_M, help="tolerance, metres")
    args = parser.parse_args()
    worst = compare_with_rust(iters=args.iters, frames=args.frames)
    print(
        f"NumPy reference vs Rust tracker, {args.frames} frames x {args.iters} iterations: "
        f"max |dx| = {worst:.3e} m (tolerance {args.tol:g} m)"
    )
    assert worst <= args.tol, f"NumPy reference disagrees with the Rust tracker: {worst:.3e} m"


if __name__ == "__main__":
    main()
