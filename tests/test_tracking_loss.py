"""Tracking loss: the fit quality on every TrackResult and the ``lost`` verdict (benches/bench_tracking_loss.py)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import kinect_path_or_skip, load_bench
from shapeservo import Camera, InputError, LossThresholds, ShapeTracker, Template
from shapeservo import synthetic as syn
from shapeservo.evaluation import load_sft_dataset
from shapeservo.quality import loss_reason

bench = load_bench("bench_tracking_loss")


@pytest.mark.parametrize("kind", bench.KINDS)
def test_lost_fires_on_the_first_bad_frame_and_never_on_good_ones(kind: str) -> None:
    # seeds 200-202: neither the tuning seeds (0-9) nor the benchmark's (100-199)
    for seed in (200, 201, 202):
        episode = bench.run_episode(kind, seed)
        assert episode.false_alarms == 0, episode
        assert episode.delay == 1, episode  # the benchmark: 100 of 100 episodes on the first bad frame


def test_quality_of_a_good_fit_and_of_random_matches(sheet, camera, bent) -> None:
    tracker = ShapeTracker(sheet, camera)
    ids = np.arange(sheet.n)
    good = tracker.initialize_result(camera.project(bent), ids)
    q = good.quality
    assert (q.matches, q.known, q.behind_camera) == (sheet.n, 0, 0)
    assert q.reprojection_rms_px < 0.2 and q.reprojection_max_px < 0.5  # exact pixels; measured 0.08, 0.16 px
    assert q.strain_rms < 0.01 and not good.lost and good.converged
    rng = np.random.default_rng(3)
    some = np.sort(rng.choice(sheet.n, 10, replace=False))
    bad = tracker.track(rng.uniform([0, 0], [640, 480], (10, 2)), some)
    assert bad.converged and bad.lost  # converged keeps its meaning: the loop came to rest
    assert bad.quality.reprojection_rms_px > 50 or bad.quality.behind_camera > 0


def test_nothing_holds_the_shape_without_matches_or_known_points(sheet, camera, bent) -> None:
    tracker = ShapeTracker(sheet, camera)
    tracker.reset(bent)
    empty = tracker.track(np.zeros((0, 2)), np.zeros(0, np.int64))
    assert empty.lost and empty.quality.matches == 0
    patch = syn.grid_patch(8, 10, side="left")
    held = tracker.track(np.zeros((0, 2)), np.zeros(0, np.int64), known_ids=patch, known_points=bent[patch])
    assert not held.lost and held.quality.known == len(patch)


def test_the_thresholds_are_the_trackers_and_checked(sheet, camera, bent) -> None:
    strict = ShapeTracker(sheet, camera, loss=LossThresholds(reprojection_rms_px=1e-6))
    ids = np.arange(10)
    noisy = camera.project(bent[ids]) + np.random.default_rng(0).normal(0, 1.0, (10, 2))
    strict.reset(bent)
    assert strict.track(noisy, ids).lost
    for bad in (
        {"reprojection_rms_px": 0.0},
        {"strain_rms": float("nan")},
        {"min_matches": 2.5},
        {"known_reprojection_px": -1},
    ):
        with pytest.raises(InputError):
            LossThresholds(**bad)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="loss must be"):
        ShapeTracker(sheet, camera, loss=0.5)  # type: ignore[arg-type]


def test_no_false_alarm_on_the_kinect_sequence() -> None:
    data = load_sft_dataset(kinect_path_or_skip())
    gt = np.transpose(data["P_gt"], (0, 2, 1)) * 1e-3
    t0 = data["template_frame"]
    tracker = ShapeTracker(Template(gt[t0], bending=0.4), Camera(data["K"]), init_bending=0.4)
    for k in (k for k in range(len(gt)) if k != t0):
        ids = np.flatnonzero(data["vis"][k])
        result = tracker.initialize_result(data["q_px"][k].T[ids], ids)
        assert not result.lost and result.quality.reprojection_rms_px < 1.0  # measured: at most 0.50 px


def test_a_gripped_particle_whose_known_point_disagrees_with_its_match_is_a_loss() -> None:
    # The 9 x 10 sheet on its 5 /m cylinder, its four corners gripped and every particle matched (1 px noise):
    # one corner's known point moved across its line of sight, as a slipped grasp or a wrong camera pose
    # would. The other 89 matches keep the RMS low (5.9 px at 5 cm), so only the known particle's own
    # disagreement shows it.
    sheet = Template.grid(9, 10, 0.297, 0.210, bending=1.0)
    camera = syn.default_camera()
    truth = syn.cylinder_bend(sheet.rest, 5.0)
    ids = np.arange(sheet.n)
    pixels = syn.observe(camera, truth, ids, sigma_px=1.0, rng=np.random.default_rng(0))
    corners = np.array([0, 9, 80, 89])
    verdicts = {}
    for offset_m in (0.0, 0.01, 0.05):
        tracker = ShapeTracker(sheet, camera)
        tracker.initialize(pixels, ids, known_ids=corners, known_points=truth[corners])
        known = truth[corners].copy()
        known[0, 0] += offset_m
        result = tracker.track(pixels, ids, known_ids=corners, known_points=known)
        q = result.quality
        assert q.known_matched == 4
        # the known point's own pixel error: offset_m * f / z (600 px, 0.5 m: 12 px per cm) plus the noise
        assert abs(q.known_reprojection_max_px - offset_m * 1200.0) < 4.0 + 0.1 * offset_m * 1200.0, q
        assert q.reprojection_rms_px < 10.0  # the RMS alone would not say it
        verdicts[offset_m] = (result.lost, loss_reason(q, tracker.loss))
        if offset_m > 0:
            assert q.known_worst == 0
    assert verdicts[0.0] == (False, None) and verdicts[0.01] == (False, None)
    lost, reason = verdicts[0.05]
    assert lost and reason is not None and "known particle 0's match is 5" in reason and "> 40 px" in reason
    # a looser bound keeps it; with no known particle matched the measure is empty
    loose = ShapeTracker(sheet, camera, loss=LossThresholds(known_reprojection_px=100.0))
    loose.initialize(pixels, ids, known_ids=corners, known_points=known)
    assert not loose.track(pixels, ids, known_ids=corners, known_points=known).lost
    unmatched = loose.track(pixels[4:], ids[4:], known_ids=np.array([0, 1]), known_points=truth[[0, 1]])
    assert (unmatched.quality.known_matched, unmatched.quality.known_reprojection_max_px) == (0, 0.0)
    assert unmatched.quality.known_worst == -1
