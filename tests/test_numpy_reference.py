"""The NumPy reference of Algorithm 1 (benches/numpy_reference.py) agrees with the Rust tracker."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import load_bench
from shapeservo import ShapeTracker
from shapeservo.synthetic import a4_sheet

ref = load_bench("numpy_reference")


def test_groups_are_vertex_disjoint_and_cover_all_constraints() -> None:
    template = a4_sheet()
    groups = ref.constraint_groups(template)
    total = sum(len(g.i) for g in groups)
    assert total == len(template.edges_a) + len(template.edges_b)
    for g in groups:
        assert len(np.unique(np.concatenate([g.i, g.j]))) == 2 * len(g.i)


def test_sequence_agrees_with_rust_after_50_iterations() -> None:
    worst = ref.compare_with_rust(iters=50, frames=100)
    assert worst <= ref.TOLERANCE_M


@pytest.mark.parametrize("solver_iters", [1, 3])
def test_agrees_for_other_solver_iters(solver_iters: int) -> None:
    assert ref.compare_with_rust(iters=20, frames=10, solver_iters=solver_iters) <= ref.TOLERANCE_M


def test_converged_frame_agrees_in_iterations_and_shape() -> None:
    seq, camera, frames = ref.tracking_frames(frames=10)
    rust = ShapeTracker(seq.template, camera)
    numpy_tracker = ref.NumpyTracker(seq.template)
    rust.reset(seq.shapes[4])
    numpy_tracker.reset(seq.shapes[4])
    f = frames[5]
    r = rust.track(f.pixels, f.ids, known_ids=f.known_ids, known_points=f.known_points)
    o = numpy_tracker.track(f.ids, f.rays, f.known_ids, f.known_points)
    assert r.iterations == o.iterations
    assert r.converged == o.converged
    # RMS(v) ~ 1e-5 m: the kernels' 1/|d| (numpy_reference's docs) moves it by ~3e-12 m
    assert r.residual == pytest.approx(o.residual, rel=1e-5, abs=1e-15)
    np.testing.assert_allclose(r.shape, numpy_tracker.shape, rtol=0, atol=ref.TOLERANCE_M)


def test_projection_pass_reduces_violation() -> None:
    template = a4_sheet()
    groups = ref.constraint_groups(template)
    rng = np.random.default_rng(1)
    x = template.rest + rng.normal(0.0, 0.002, template.rest.shape)

    def violation(y: np.ndarray) -> float:
        gap = np.concatenate([ref._norm(y[g.i] - y[g.j]) - g.rest for g in groups])
        return float(np.sqrt(np.mean(gap**2)))

    before = violation(x)
    ref.project(groups, x)
    assert violation(x) < before
