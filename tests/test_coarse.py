"""The coarse-to-fine start of from-scratch refinement on large templates (shapeservo.coarse).

Seeds 101-102 and the occlusion pattern below were not used to choose anything (the threshold
COARSE_ABOVE was set on seed 100 at 400 / 625 / 900 particles). The synthetic truth is an exact
isometric roll of the sheet, on which the curvature-variation prior vanishes.
"""

from __future__ import annotations

import numpy as np
import pytest
from shapeservo import InputError, ShapeTracker, Template, coarse
from shapeservo import synthetic as syn

MM = 1e-3


def test_farthest_points_start_with_the_given_ones_and_spread_evenly() -> None:
    flat = coarse.flatten(Template.grid(30, 30, 0.297, 0.210).rest)
    pick = coarse.farthest_points(flat, 144, np.array([5, 7, 5]))
    assert pick[:2].tolist() == [5, 7] and len(set(pick.tolist())) == 144
    # every particle lies within about one coarse spacing of a picked one (0.3 m / 12 = 25 mm)
    gap = np.min(np.linalg.norm(flat[:, None] - flat[pick][None], axis=2), axis=1)
    assert gap.max() < 0.025, gap.max()
    assert coarse.farthest_points(flat, 10**6, np.array([], dtype=np.int64)).size == 900


def test_interpolation_reproduces_a_linear_field_inside_and_outside_the_coarse_mesh() -> None:
    sheet = Template.grid(25, 31, 0.297, 0.210)
    flat = coarse.flatten(sheet.rest)
    inner = np.array([r * 31 + c for r in range(2, 23) for c in range(2, 29)])  # the border rows left out
    pick = inner[coarse.farthest_points(flat[inner], 60, np.array([], dtype=np.int64))]
    sub = Template(sheet.rest[pick])
    field = flat @ np.array([[0.3, -1.0, 2.0], [0.5, 0.2, -0.7]]) + np.array([0.1, -0.2, 0.5])
    where = coarse.barycentric_weights(flat, flat[pick], sub.triangles)
    assert np.allclose(coarse.interpolate(field[pick], sub.triangles, where), field, atol=1e-12)
    assert (where[1].min(axis=1) < -1e-9).any(), "some particles lie outside the coarse mesh (extrapolated)"


@pytest.mark.parametrize("curvature", [5.0, -5.0])
def test_a_2025_particle_sheet_from_scratch_refines_within_0_5mm(camera, curvature: float) -> None:
    # 45 x 45 sheet, 1 px: measured 0.27-0.38 mm in 14-30 LM steps (0.4-0.8 s). From the full
    # Particle-SfT start (COARSE_ABOVE raised) seed 100 at +5 /m kept its 18.5 mm start after 200 steps.
    sheet = Template.grid(45, 45, 0.297, 0.210)
    truth = syn.cylinder_bend(sheet.rest, curvature)
    for seed in (101, 102):
        px = syn.observe(camera, truth, np.arange(sheet.n), sigma_px=1.0, rng=np.random.default_rng(seed))
        result = ShapeTracker(sheet, camera).initialize_result(px, np.arange(sheet.n), refine=True)
        assert result.refinement is not None and result.refinement.converged, seed
        assert syn.rmse(result.shape, truth) <= 0.5 * MM, (seed, syn.rmse(result.shape, truth))


def test_an_occluded_sheet_with_known_corners(camera) -> None:
    # 30 x 30 sheet, a quarter hidden and 30 % of the rest dropped (549 seen), two known corners, 1 px:
    # measured 0.85 mm (+5 /m) in 52 steps; from the full Particle-SfT start also 0.85 mm, in 94 steps.
    sheet = Template.grid(30, 30, 0.297, 0.210)
    rest = sheet.rest
    truth = syn.cylinder_bend(rest, 5.0)
    rng = np.random.default_rng(7)
    vis = np.flatnonzero(~((rest[:, 0] > 0.05) & (rest[:, 1] > 0.03)) & (rng.random(sheet.n) > 0.3))
    known = np.array([0, 29])
    px = syn.observe(camera, truth, vis, sigma_px=1.0, rng=rng)
    tracker = ShapeTracker(sheet, camera)
    result = tracker.initialize_result(px, vis, known_ids=known, known_points=truth[known], refine=True)
    assert result.refinement is not None and result.refinement.converged
    assert syn.rmse(result.shape, truth) <= 1.0 * MM
    assert np.allclose(result.shape[known], truth[known], atol=1e-12), "known particles stay where they are"


@pytest.mark.parametrize("curvature", [5.0, -5.0])
def test_a_2025_particle_sheet_a_quarter_unseen_and_nothing_known_refines(camera, curvature: float) -> None:
    # 45 x 45 sheet, the last quarter of its length unseen, no known particle, 1 px, seed 101: measured
    # 0.69 / 0.77 mm (+5 / -5 /m) in 139 / 75 steps. The coarse template needs more than 200 steps here
    # (seed 100: 211); with 200 it stopped, the full refinement started from the crumpled Particle-SfT shape,
    # ran out of steps too, and that shape came back (seed 100, +5 /m: 48.5 mm, 9.7 s).
    sheet = Template.grid(45, 45, 0.297, 0.210)
    x = sheet.rest[:, 0]
    seen = np.flatnonzero(x <= x.max() - 0.25 * (x.max() - x.min()))
    truth = syn.cylinder_bend(sheet.rest, curvature)
    px = syn.observe(camera, truth, seen, sigma_px=1.0, rng=np.random.default_rng(101))
    result = ShapeTracker(sheet, camera).initialize_result(px, seen, refine=True)
    assert result.refinement is not None and result.refinement.converged
    assert syn.rmse(result.shape, truth) <= 2.0 * MM, syn.rmse(result.shape, truth)
    assert syn.rmse(result.shape[seen], truth[seen]) <= 0.6 * MM


def test_wrong_matches_stay_out_of_a_large_template_s_refinement(camera) -> None:
    # 30 x 30 sheet, 1 px, 5 % random matches (45), seed 101: the full refinement after the coarse
    # start leaves out what the screen flags, as from scratch: measured 0.50 mm (0.47 clean) in 0.16 s.
    # With them kept it ran 200 steps without converging and kept a 7.4 mm start.
    sheet = Template.grid(30, 30, 0.297, 0.210)
    truth = syn.cylinder_bend(sheet.rest, 5.0)
    rng = np.random.default_rng(101)
    px = syn.observe(camera, truth, np.arange(sheet.n), sigma_px=1.0, rng=rng)
    dirty = syn.with_random_matches(px, fraction=0.05, size=(640, 480), rng=rng)
    result = ShapeTracker(sheet, camera).initialize_result(dirty, np.arange(sheet.n), refine=True)
    assert result.refinement is not None and result.refinement.converged
    assert result.refinement.screened_out >= 40
    assert syn.rmse(result.shape, truth) <= 0.7 * MM, syn.rmse(result.shape, truth)


def test_bad_input_on_a_large_template_is_refused_as_before(camera) -> None:
    sheet = Template.grid(30, 30, 0.297, 0.210)
    with pytest.raises(InputError, match="ids"):
        ShapeTracker(sheet, camera).initialize_result(np.zeros((2, 2)), np.array([0, 900]), refine=True)


def test_a_subset_that_sees_too_little_falls_back_to_the_full_start(camera, monkeypatch) -> None:
    sheet = Template.grid(30, 30, 0.297, 0.210)
    truth = syn.cylinder_bend(sheet.rest, 5.0)
    pick = coarse.farthest_points(coarse.flatten(sheet.rest), coarse.COARSE_PARTICLES, np.array([], dtype=np.int64))
    vis = np.setdiff1d(np.arange(sheet.n), pick)[::7]  # none of the subset seen: its fit is refused
    px = syn.observe(camera, truth, vis, sigma_px=1.0, rng=np.random.default_rng(3))
    via = ShapeTracker(sheet, camera).initialize_result(px, vis, refine=True)
    monkeypatch.setattr(coarse, "COARSE_ABOVE", 10**9)
    full = ShapeTracker(sheet, camera).initialize_result(px, vis, refine=True)
    assert via.refinement is not None and full.refinement is not None
    assert np.array_equal(via.shape, full.shape) and via.iterations == full.iterations
