"""ShapeController (Algorithm 2: FSI, Procrustes targets, pose error, saturation) and the SE(3) helpers."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import (
    COLS,
    ROWS,
    apply,
    kabsch,
    make_pose,
    random_pose,
    random_rotation,
    rmse,
    rodrigues,
    rotation_angle,
)
from shapeservo import ControlStep, Patch, ShapeController, _core
from shapeservo import synthetic as syn


@pytest.fixture
def scene(sheet):
    """Two grippers, grasped at random poses on the sheet bent with curvature 5."""
    rng = np.random.default_rng(7)
    grasp = syn.cylinder_bend(sheet.rest, 5.0)
    poses = np.stack([random_pose(rng), random_pose(rng)])
    ids = [syn.grid_patch(ROWS, COLS, side="left"), syn.grid_patch(ROWS, COLS, side="right")]
    patches = [Patch.from_shape(i, grasp, g) for i, g in zip(ids, poses, strict=True)]
    return grasp, poses, patches


def _ee_from(camera_from_ee: np.ndarray, camera_from_x: np.ndarray) -> np.ndarray:
    return np.linalg.inv(camera_from_ee) @ camera_from_x


def test_patch_from_shape_records_gripper_coordinates(scene) -> None:
    grasp, poses, patches = scene
    for patch, pose in zip(patches, poses, strict=True):
        assert patch.points_ee.shape == (4, 3) and patch.ids.dtype == np.int64
        np.testing.assert_allclose(apply(pose, patch.points_ee), grasp[patch.ids], atol=1e-12)


def test_step_output_shapes(sheet, scene) -> None:
    grasp, poses, patches = scene
    controller = ShapeController(sheet, patches)
    out = controller.step(grasp, syn.cylinder_bend(sheet.rest, -5.0), poses)
    assert isinstance(out, ControlStep)
    assert out.predicted.shape == (sheet.n, 3)
    assert out.camera_from_target.shape == (2, 4, 4)
    assert out.camera_from_next.shape == (2, 4, 4)
    assert out.error.shape == (2, 6)
    assert isinstance(out.snapped, bool)
    for m in (*out.camera_from_target, *out.camera_from_next):
        np.testing.assert_allclose(m[3], [0, 0, 0, 1], atol=0)
        np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-12)
        assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0, abs=1e-12)


def test_patches_as_pairs_equal_patch_objects(sheet, scene) -> None:
    grasp, poses, patches = scene
    desired = syn.cylinder_bend(sheet.rest, 2.0)
    a = ShapeController(sheet, patches).step(grasp, desired, poses)
    b = ShapeController(sheet, [(p.ids, p.points_ee) for p in patches]).step(grasp, desired, poses)
    np.testing.assert_array_equal(a.camera_from_next, b.camera_from_next)
    np.testing.assert_array_equal(a.predicted, b.predicted)


def test_snap_when_tracked_equals_desired(sheet, scene) -> None:
    grasp, poses, patches = scene
    desired = grasp
    tracked = desired + np.random.default_rng(1).normal(0.0, 1e-3, desired.shape)  # RMS ~ 1.7 mm < eps_c
    rng = np.random.default_rng(2)
    current = np.stack([random_pose(rng), random_pose(rng)])  # anywhere
    out = ShapeController(sheet, patches, eps_c=0.02).step(tracked, desired, current)
    assert out.snapped
    np.testing.assert_array_equal(out.predicted, desired)
    for k, patch in enumerate(patches):
        # the pose that maps the gripper coordinates onto the desired shape: the grasp pose here
        np.testing.assert_allclose(out.camera_from_target[k], poses[k], atol=1e-9)
        np.testing.assert_allclose(out.camera_from_target[k], kabsch(patch.points_ee, desired[patch.ids]), atol=1e-9)
        np.testing.assert_allclose(apply(out.camera_from_target[k], patch.points_ee), desired[patch.ids], atol=1e-9)


def test_no_snap_above_eps_c(sheet, scene) -> None:
    grasp, poses, patches = scene
    desired = syn.cylinder_bend(sheet.rest, 4.0)
    gap = rmse(grasp, desired)
    assert 0.003 < gap < 0.02
    assert ShapeController(sheet, patches, eps_c=gap * 1.01).step(grasp, desired, poses).snapped
    assert not ShapeController(sheet, patches, eps_c=gap * 0.99).step(grasp, desired, poses).snapped


def test_targets_are_the_procrustes_fit_of_the_prediction(sheet, scene) -> None:
    grasp, poses, patches = scene
    desired = syn.cylinder_bend(sheet.rest, -5.0)
    out = ShapeController(sheet, patches).step(grasp, desired, poses)
    assert not out.snapped
    for k, patch in enumerate(patches):
        np.testing.assert_allclose(
            out.camera_from_target[k], kabsch(patch.points_ee, out.predicted[patch.ids]), atol=1e-9
        )


def test_error_is_the_pose_error_of_the_target(sheet, scene) -> None:
    grasp, poses, patches = scene
    out = ShapeController(sheet, patches).step(grasp, syn.cylinder_bend(sheet.rest, -5.0), poses)
    for k in range(2):
        ee_from_target = _ee_from(poses[k], out.camera_from_target[k])
        t, theta_u = out.error[k, :3], out.error[k, 3:]
        np.testing.assert_allclose(t, ee_from_target[:3, 3], atol=1e-12)
        assert np.linalg.norm(theta_u) <= np.pi + 1e-12
        np.testing.assert_allclose(rodrigues(theta_u), ee_from_target[:3, :3], atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_saturation_bounds_each_step(sheet, scene, seed: int) -> None:
    grasp, _, patches = scene
    rng = np.random.default_rng(100 + seed)
    current = np.stack([random_pose(rng, max_t=0.3), random_pose(rng, max_t=0.3)])  # far from the targets
    max_m, max_rad = 0.01, 0.05
    ctl = ShapeController(sheet, patches, max_step_m=max_m, max_step_rad=max_rad)
    out = ctl.step(grasp, syn.cylinder_bend(sheet.rest, -3.0), current)
    for k in range(2):
        ee_from_next = _ee_from(current[k], out.camera_from_next[k])
        t, angle = np.linalg.norm(ee_from_next[:3, 3]), rotation_angle(ee_from_next[:3, :3])
        assert t <= max_m + 1e-12
        assert angle <= max_rad + 1e-12
        # one of the two limits is reached, and the motion keeps the direction of the error
        e_t, e_r = out.error[k, :3], out.error[k, 3:]
        scale = min(1.0, max_m / np.linalg.norm(e_t), max_rad / np.linalg.norm(e_r))
        assert scale < 1.0
        assert max(t / max_m, angle / max_rad) == pytest.approx(1.0, abs=1e-9)
        np.testing.assert_allclose(ee_from_next[:3, 3], scale * e_t, atol=1e-12)
        np.testing.assert_allclose(ee_from_next[:3, :3], rodrigues(scale * e_r), atol=1e-12)


def test_small_error_moves_straight_to_the_target(sheet, scene) -> None:
    grasp, poses, patches = scene
    desired = syn.cylinder_bend(sheet.rest, 4.5)
    ctl = ShapeController(sheet, patches, max_step_m=0.01, max_step_rad=0.05)
    first = ctl.step(grasp, desired, poses)
    rng = np.random.default_rng(3)
    current = []
    for target in first.camera_from_target:  # a little off each target, within the limits
        nudge = make_pose(rodrigues(rng.normal(size=3) * 0.005), rng.normal(size=3) * 0.001)
        current.append(target @ nudge)
    out = ctl.step(grasp, desired, np.stack(current))
    np.testing.assert_allclose(out.camera_from_target, first.camera_from_target, atol=1e-12)
    np.testing.assert_allclose(out.camera_from_next, out.camera_from_target, atol=1e-12)


def test_zero_step_limits_keep_the_grippers_still(sheet, scene) -> None:
    grasp, poses, patches = scene
    out = ShapeController(sheet, patches, max_step_m=0.0, max_step_rad=0.0).step(
        grasp, syn.cylinder_bend(sheet.rest, -5.0), poses
    )
    np.testing.assert_allclose(out.camera_from_next, poses, atol=1e-12)


def _edge_strain(sheet, shape: np.ndarray) -> float:
    """RMS violation (m) of the template's A and B distance constraints."""
    a = np.vstack([sheet.edges_a, sheet.edges_b])
    rest = np.linalg.norm(sheet.rest[a[:, 0]] - sheet.rest[a[:, 1]], axis=1)
    return float(np.sqrt(np.mean((np.linalg.norm(shape[a[:, 0]] - shape[a[:, 1]], axis=1) - rest) ** 2)))


@pytest.mark.parametrize("lam", [0.1, 0.2, 0.5])
def test_fsi_moves_toward_the_desired_shape_and_stays_feasible(sheet, scene, lam: float) -> None:
    tracked, poses, patches = scene
    bent = syn.cylinder_bend(sheet.rest, -5.0)
    # the desired shape also turned by 0.6 rad and moved: a linear blend of the two shrinks the sheet
    centre = bent.mean(0)
    desired = (bent - centre) @ rodrigues(np.array([0.2, 0.5, -0.3]) / np.sqrt(0.38) * 0.6).T + centre + 0.03
    out = ShapeController(sheet, patches, lam=lam, solver_iters=2).step(tracked, desired, poses)
    assert not out.snapped
    assert rmse(out.predicted, desired) < rmse(tracked, desired)
    blend = tracked + lam * (desired - tracked)
    assert _edge_strain(sheet, out.predicted) < _edge_strain(sheet, blend)


def test_fsi_iterated_reaches_the_goal(sheet, scene) -> None:
    tracked, poses, patches = scene
    desired = syn.cylinder_bend(sheet.rest, -5.0)
    ctl = ShapeController(sheet, patches, lam=0.2, eps_c=0.002)
    gaps = [rmse(tracked, desired)]
    for _ in range(200):
        out = ctl.step(tracked, desired, poses)
        if out.snapped:
            break
        tracked = out.predicted
        gaps.append(rmse(tracked, desired))
    assert out.snapped
    assert np.all(np.diff(gaps) < 0)


# ------------------------------------------------------------ _core helpers


@pytest.mark.parametrize("seed", range(5))
def test_rigid_fit_recovers_a_random_motion(seed: int) -> None:
    rng = np.random.default_rng(seed)
    source = rng.normal(size=(12, 3))
    pose = random_pose(rng, max_t=2.0)
    fit = _core.rigid_fit(source, apply(pose, source))
    np.testing.assert_allclose(fit, pose, atol=1e-10)
    # with noise, it is the least-squares fit
    noisy = apply(pose, source) + rng.normal(0, 0.05, source.shape)
    np.testing.assert_allclose(_core.rigid_fit(source, noisy), kabsch(source, noisy), atol=1e-10)


@pytest.mark.parametrize("seed", range(5))
def test_rigid_fit_of_a_reflected_set_is_a_proper_rotation(seed: int) -> None:
    rng = np.random.default_rng(50 + seed)
    source = rng.normal(size=(10, 3)) * [3.0, 2.0, 1.0]
    mirror = np.diag([1.0, 1.0, -1.0]) @ random_rotation(rng)
    target = source @ mirror.T + rng.uniform(-1, 1, 3)
    fit = _core.rigid_fit(source, target)
    r = fit[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(fit, kabsch(source, target), atol=1e-9)
    # no proper rotation reproduces a reflection
    assert rmse(apply(fit, source), target) > 0.1


@pytest.mark.parametrize("seed", range(5))
def test_pose_error_round_trip(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    error = np.concatenate([rng.uniform(-1, 1, 3), axis * rng.uniform(0.0, np.pi - 1e-3)])
    m = _core.from_pose_error(error)
    np.testing.assert_allclose(m[:3, :3], rodrigues(error[3:]), atol=1e-12)
    np.testing.assert_allclose(m[:3, 3], error[:3], atol=0)
    np.testing.assert_allclose(m[3], [0, 0, 0, 1], atol=0)
    np.testing.assert_allclose(_core.pose_error(m), error, atol=1e-12)
    pose = random_pose(rng)
    np.testing.assert_allclose(_core.from_pose_error(_core.pose_error(pose)), pose, atol=1e-12)


def test_pose_error_of_identity_is_zero() -> None:
    np.testing.assert_array_equal(_core.pose_error(np.eye(4)), np.zeros(6))
    np.testing.assert_array_equal(_core.from_pose_error(np.zeros(6)), np.eye(4))
