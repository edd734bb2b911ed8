"""Tests for shapeservo.robots: arm models, forward and inverse kinematics."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from shapeservo.errors import IkError, ShapeServoError
from shapeservo.robots import KUKA_LWR4_URDF, Arm, IkResult

KUKA_FLANGE_HEIGHT_M = 0.310 + 0.400 + 0.390 + 0.078
KUKA_JOINTS = tuple(f"lwr_joint_{i}" for i in range(1, 8))


def _pose(rpy: tuple[float, float, float], xyz: tuple[float, float, float]) -> np.ndarray:
    """Rigid transform from roll-pitch-yaw (rad) and translation (m)."""
    t = np.eye(4)
    t[:3, :3] = pin.rpy.rpyToMatrix(*rpy)
    t[:3, 3] = xyz
    return t


# A camera 1.5 m in front of the robot base, looking back at it.
CAMERA_FROM_BASE = _pose((np.pi / 2, 0.1, -np.pi / 2 + 0.2), (0.1, -0.3, 1.5))


@pytest.fixture(scope="module")
def kuka() -> Arm:
    return Arm.kuka_lwr()


@pytest.fixture(scope="module")
def panda() -> Arm:
    return Arm.panda()


def _rotation_angle(r: np.ndarray) -> float:
    return float(np.linalg.norm(pin.log3(r)))


# ---------------------------------------------------------------- KUKA model


def test_kuka_has_seven_revolute_joints(kuka: Arm) -> None:
    assert kuka.nq == 7
    assert kuka.joint_names == KUKA_JOINTS
    assert kuka.ee_frame == "lwr_ee"
    assert kuka.name == "kuka"


def test_kuka_zero_configuration_points_straight_up(kuka: Arm) -> None:
    t = kuka.fk(np.zeros(7))
    np.testing.assert_allclose(t[:3, 3], [0.0, 0.0, KUKA_FLANGE_HEIGHT_M], atol=1e-12)
    np.testing.assert_allclose(t[:3, :3], np.eye(3), atol=1e-12)
    assert pytest.approx(1.178) == KUKA_FLANGE_HEIGHT_M


def test_kuka_shoulder_at_90_deg_is_horizontal(kuka: Arm) -> None:
    q = np.zeros(7)
    q[1] = np.pi / 2
    p = kuka.fk(q)[:3, 3]
    assert np.hypot(p[0], p[1]) == pytest.approx(0.400 + 0.390 + 0.078, abs=1e-12)
    assert p[2] == pytest.approx(0.310, abs=1e-12)


def test_kuka_elbow_at_90_deg_is_horizontal_at_elbow_height(kuka: Arm) -> None:
    q = np.zeros(7)
    q[3] = np.pi / 2
    p = kuka.fk(q)[:3, 3]
    assert np.hypot(p[0], p[1]) == pytest.approx(0.390 + 0.078, abs=1e-12)
    assert p[2] == pytest.approx(0.310 + 0.400, abs=1e-12)


def test_kuka_first_joint_spins_about_vertical(kuka: Arm) -> None:
    q = np.zeros(7)
    q[1] = np.pi / 2
    p0 = kuka.fk(q)[:3, 3]
    q[0] = np.pi / 2
    p1 = kuka.fk(q)[:3, 3]
    np.testing.assert_allclose(p1, [-p0[1], p0[0], p0[2]], atol=1e-12)


def test_kuka_joint_limits_match_datasheet(kuka: Arm) -> None:
    expected = np.deg2rad([170, 120, 170, 120, 170, 120, 170])
    np.testing.assert_allclose(kuka.upper, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(kuka.lower, -expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(kuka.velocity_limit, [1.92, 1.92, 2.234, 2.234, 3.56, 3.211, 3.211])
    np.testing.assert_array_equal(kuka.q_neutral, np.zeros(7))


def test_limits_are_read_only(kuka: Arm) -> None:
    with pytest.raises(ValueError):
        kuka.lower[0] = 0.0


# ---------------------------------------------------------------- Panda model


def test_panda_is_reduced_to_seven_arm_joints(panda: Arm) -> None:
    assert panda.nq == 7
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert panda.ee_frame == "panda_hand"
    # Franka's published joint limits.
    np.testing.assert_allclose(panda.upper, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    np.testing.assert_allclose(panda.lower, [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    assert np.all(panda.q_neutral >= panda.lower) and np.all(panda.q_neutral <= panda.upper)


def test_panda_zero_configuration_height(panda: Arm) -> None:
    # All joints at 0 (Franka's DH zero): 0.333 + 0.316 + 0.384 up to the wrist,
    # then 0.088 m forward and the 0.107 m flange pointing down.
    t = panda.fk(np.zeros(7))
    np.testing.assert_allclose(t[:3, 3], [0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107], atol=1e-12)
    np.testing.assert_allclose(t[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)


# ---------------------------------------------------------------- forward kinematics


@pytest.mark.parametrize("make", [Arm.kuka_lwr, Arm.panda], ids=["kuka", "panda"])
def test_fk_applies_camera_from_base(make) -> None:
    plain, seen = make(), make(CAMERA_FROM_BASE)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = plain.random_q(rng)
        np.testing.assert_allclose(seen.fk(q), CAMERA_FROM_BASE @ plain.fk(q), atol=1e-12)


def test_camera_from_base_setter_validates_and_copies(kuka: Arm) -> None:
    arm = Arm.kuka_lwr()
    arm.camera_from_base = CAMERA_FROM_BASE
    got = arm.camera_from_base
    got[0, 3] = 99.0
    np.testing.assert_allclose(arm.camera_from_base, CAMERA_FROM_BASE)
    np.testing.assert_allclose(arm.fk(np.zeros(7)), CAMERA_FROM_BASE @ kuka.fk(np.zeros(7)), atol=1e-12)
    with pytest.raises(ShapeServoError, match=r"camera_from_base.*non-finite"):
        arm.camera_from_base = np.full((4, 4), np.nan)
    np.testing.assert_allclose(arm.camera_from_base, CAMERA_FROM_BASE)


# ---------------------------------------------------------------- inverse kinematics


@pytest.mark.parametrize("make", [Arm.kuka_lwr, Arm.panda], ids=["kuka", "panda"])
def test_ik_reaches_random_reachable_poses(make) -> None:
    arm = make(CAMERA_FROM_BASE)
    rng = np.random.default_rng(20240501)
    for _ in range(20):
        q_true = arm.random_q(rng)
        target = arm.fk(q_true)
        q0 = np.clip(q_true + rng.uniform(-0.3, 0.3, arm.nq), arm.lower, arm.upper)
        result = arm.ik(target, q0)
        assert isinstance(result, IkResult)
        assert result.success and result.reason == "converged"
        assert result.position_error_m <= 1e-6
        assert result.rotation_error_rad <= 1e-6
        assert np.all(result.q >= arm.lower) and np.all(result.q <= arm.upper)
        # Independent check of the reported pose and residuals.
        reached = arm.fk(result.q)
        np.testing.assert_allclose(result.camera_from_ee, reached, atol=1e-12)
        assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) <= 1e-6
        assert _rotation_angle(reached[:3, :3].T @ target[:3, :3]) <= 1e-6


def test_ik_from_solution_takes_no_step(kuka: Arm) -> None:
    q = np.linspace(-0.5, 0.5, 7)
    result = kuka.ik(kuka.fk(q), q)
    assert result.success and result.iterations == 0
    np.testing.assert_array_equal(result.q, q)


def test_ik_small_servo_step_converges_in_few_iterations(panda: Arm) -> None:
    q = panda.q_neutral
    target = panda.fk(q + 0.01)
    result = panda.ik(target, q)
    assert result.success
    assert result.iterations <= 5


def test_ik_clips_start_outside_limits(kuka: Arm) -> None:
    q_true = np.array([0.2, 1.9, 0.1, -1.0, 0.3, 0.5, 0.0])
    q0 = q_true.copy()
    q0[1] = 3.0  # beyond the 120 deg limit
    result = kuka.ik(kuka.fk(q_true), q0)
    assert result.success
    assert np.all(result.q >= kuka.lower) and np.all(result.q <= kuka.upper)


def test_ik_unreachable_target_fails_with_reason() -> None:
    arm = Arm.kuka_lwr(name="left_kuka")
    target = _pose((0.0, 0.0, 0.0), (3.0, 0.0, 0.5))
    result = arm.ik(target, arm.q_neutral + 0.1)
    assert not result.success
    assert result.reason in ("singular", "max_iters", "joint_limits")
    # The reach of the arm beyond its shoulder is 0.868 m: at least 3 - 0.9 m short.
    assert result.position_error_m > 2.0
    assert np.all(result.q >= arm.lower) and np.all(result.q <= arm.upper)
    np.testing.assert_allclose(result.camera_from_ee, arm.fk(result.q), atol=1e-12)

    with pytest.raises(IkError, match="left_kuka") as info:
        arm.ik(target, arm.q_neutral + 0.1, raise_on_failure=True)
    assert "m" in str(info.value) and result.reason in str(info.value)
    assert info.value.result.position_error_m == pytest.approx(result.position_error_m)


def test_ik_reports_joint_limits_when_target_needs_more_range() -> None:
    # Shoulder-only arm (joints 3..7 locked at 0): the target needs q2 = 150 deg,
    # beyond the 120 deg limit, and no other configuration reaches it.
    locked = KUKA_JOINTS[2:]
    arm = Arm.from_urdf(KUKA_LWR4_URDF, "lwr_ee", name="shoulder", locked_joints=locked)
    wide_model = pin.Model(arm.model)
    wide_model.lowerPositionLimit = np.full(2, -np.pi)
    wide_model.upperPositionLimit = np.full(2, np.pi)
    wide = Arm(wide_model, "lwr_ee", name="wide")
    target = wide.fk(np.array([0.0, np.deg2rad(150.0)]))

    result = arm.ik(target, np.array([0.0, np.deg2rad(100.0)]))
    assert not result.success
    assert result.reason == "joint_limits"
    assert result.q[1] == pytest.approx(np.deg2rad(120.0), abs=1e-12)
    assert result.q[0] == pytest.approx(0.0, abs=1e-6)
    # Chord between flange positions at 150 and 120 deg on a 0.868 m circle.
    assert result.position_error_m == pytest.approx(2 * 0.868 * np.sin(np.deg2rad(15.0)), rel=1e-6)
    assert result.rotation_error_rad == pytest.approx(np.deg2rad(30.0), rel=1e-6)


def test_ik_max_iters_is_reported(panda: Arm) -> None:
    q_true = panda.q_neutral + 0.4
    result = panda.ik(panda.fk(q_true), panda.q_neutral - 0.4, max_iters=1)
    assert not result.success
    assert result.reason == "max_iters"
    assert result.iterations == 1


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("matrix", "problem"),
    [
        (np.diag([1.1, 1.0, 1.0, 1.0]), "orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "det"),
        (np.full((4, 4), np.nan), "non-finite"),
        (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]], float), "last row"),
        (np.eye(3), "shape"),
        ("not a matrix", "numeric"),
    ],
    ids=["scaled", "reflection", "nan", "last-row", "3x3", "string"],
)
def test_bad_camera_from_base_is_rejected(matrix, problem: str) -> None:
    with pytest.raises(ShapeServoError, match=f"camera_from_base.*{problem}"):
        Arm.kuka_lwr(matrix)


@pytest.mark.parametrize(
    ("matrix", "problem"),
    [
        (np.full((4, 4), np.nan), "non-finite"),
        (np.diag([1.0, -1.0, 1.0, 1.0]), "det"),
        (np.diag([1.0, 1.0, 0.5, 1.0]), "orthonormal"),
    ],
    ids=["nan", "reflection", "scaled"],
)
def test_bad_ik_target_is_rejected(kuka: Arm, matrix, problem: str) -> None:
    with pytest.raises(ShapeServoError, match=f"camera_from_target.*{problem}"):
        kuka.ik(matrix, np.zeros(7))


def test_nearly_orthonormal_target_is_accepted_and_reached(kuka: Arm) -> None:
    q = np.full(7, 0.2)
    target = kuka.fk(q)
    target[:3, :3] *= 1.0 + 2e-7
    result = kuka.ik(target, q + 0.05)
    assert result.success


@pytest.mark.parametrize(
    ("q", "problem"),
    [
        (np.zeros(6), r"shape \(7,\)"),
        (np.zeros((7, 1)), r"shape \(7,\)"),
        (np.array([0, 0, np.nan, 0, 0, 0, 0]), "non-finite"),
        (np.array([0, 0, np.inf, 0, 0, 0, 0]), "non-finite"),
    ],
    ids=["short", "column", "nan", "inf"],
)
def test_bad_q_is_rejected(kuka: Arm, q: np.ndarray, problem: str) -> None:
    with pytest.raises(ShapeServoError, match=f"kuka.*q .*{problem}"):
        kuka.fk(q)
    with pytest.raises(ShapeServoError, match=f"kuka.*q0 .*{problem}"):
        kuka.ik(np.eye(4), q)


@pytest.mark.parametrize(
    ("options", "problem"),
    [
        ({"tol_m": 0.0}, "tol_m"),
        ({"tol_rad": float("nan")}, "tol_rad"),
        ({"damping": -1.0}, "damping"),
        ({"max_iters": 0}, "max_iters"),
        ({"max_iters": 2.5}, "max_iters"),
        ({"max_step_rad": float("inf")}, "max_step_rad"),
    ],
)
def test_bad_ik_options_are_rejected(kuka: Arm, options: dict, problem: str) -> None:
    with pytest.raises(ShapeServoError, match=problem):
        kuka.ik(kuka.fk(np.zeros(7)), np.zeros(7), **options)


def test_from_urdf_reports_bad_inputs(tmp_path) -> None:
    with pytest.raises(ShapeServoError, match="not found"):
        Arm.from_urdf(tmp_path / "missing.urdf", "lwr_ee", name="x")
    with pytest.raises(ShapeServoError, match="no frame named 'tool0'"):
        Arm.from_urdf(KUKA_LWR4_URDF, "tool0", name="x")
    with pytest.raises(ShapeServoError, match="unknown joints"):
        Arm.from_urdf(KUKA_LWR4_URDF, "lwr_ee", name="x", locked_joints=["elbow"])
    with pytest.raises(ShapeServoError, match="name"):
        Arm.from_urdf(KUKA_LWR4_URDF, "lwr_ee", name="")


def test_locked_joints_reduce_the_model() -> None:
    arm = Arm.from_urdf(KUKA_LWR4_URDF, "lwr_ee", name="k5", locked_joints=KUKA_JOINTS[5:])
    assert arm.nq == 5
    assert arm.joint_names == KUKA_JOINTS[:5]
    np.testing.assert_allclose(arm.fk(np.zeros(5))[:3, 3], [0.0, 0.0, KUKA_FLANGE_HEIGHT_M], atol=1e-12)
