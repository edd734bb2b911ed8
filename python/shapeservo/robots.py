"""Robot arms for closed-loop simulation: forward and inverse kinematics.

An :class:`Arm` wraps a Pinocchio model of a fixed-base serial arm, names its
end-effector frame and knows where its base sits in the camera frame. Poses
cross this module's boundary as 4x4 homogeneous matrices in metres, named
``a_from_b`` for the matrix that maps points given in frame ``b`` into frame
``a`` (so ``camera_from_ee = camera_from_base @ base_from_ee``). Joint
vectors are in radians (metres for prismatic joints).

The inverse kinematics is Pinocchio's closed-loop recipe (error
``log6(current^-1 * target)`` in the end-effector frame, LOCAL frame Jacobian
corrected by ``Jlog6``) solved as damped least squares with adaptive
Levenberg-Marquardt damping, a step-size cap and an active set for joints
resting on a limit. Self-collisions and velocity limits are not considered.

An ``Arm`` reuses one ``pinocchio.Data`` for speed, so one instance must not be
used from several threads at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from shapeservo._io import as_path
from shapeservo.errors import IkError, InputError

__all__ = ["KUKA_LWR4_URDF", "Arm", "IkReason", "IkResult"]

KUKA_LWR4_URDF: Path = Path(__file__).resolve().parent / "data" / "kuka_lwr4.urdf"
"""The URDF shipped with shapeservo for the KUKA LWR 4+ (flange frame ``lwr_ee``)."""

IkReason = Literal["converged", "max_iters", "joint_limits", "singular"]
"""Why :meth:`Arm.ik` stopped.

``converged``: both tolerances met. ``max_iters``: still improving when the
iteration budget ran out. ``joint_limits``: no step reduces the error any more
and joints resting on their limits block the descent. ``singular``: no step
reduces the error any more with no limit in the way, i.e. the error-Jacobian
is rank deficient there (a stretched-out arm reaching for a point it cannot
reach ends here).
"""

_SE3_TOL = 1e-6
_MAX_DAMPING = 1e6
_EYE6 = np.eye(6)
_PANDA_FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")


@dataclass(frozen=True, eq=False)
class IkResult:
    """Outcome of :meth:`Arm.ik`.

    Attributes:
        q: Joint configuration reached, shape ``(nq,)``, inside the joint limits.
        camera_from_ee: End-effector pose reached at ``q``, 4x4, camera frame.
        position_error_m: Distance between the reached and the target origin (m).
        rotation_error_rad: Angle of the rotation from reached to target (rad).
        iterations: Linearised steps taken (accepted or rejected).
        success: True when both tolerances were met.
        reason: Why the solver stopped, see :data:`IkReason`.
    """

    q: NDArray[np.float64]
    camera_from_ee: NDArray[np.float64]
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    success: bool
    reason: IkReason


def _check_se3(matrix: ArrayLike, what: str) -> NDArray[np.float64]:
    """Return ``matrix`` as a float (4, 4) array after checking that it is a rigid transform.

    Raises:
        ShapeServoError: naming ``what`` and the problem (shape, non-finite
            entries, last row, non-orthonormal rotation, reflection).
    """
    try:
        t = np.array(matrix, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be a 4x4 numeric matrix: {exc}") from None
    if t.shape != (4, 4):
        raise InputError(f"{what} must have shape (4, 4), got {t.shape}")
    if not np.isfinite(t).all():
        raise InputError(f"{what} contains non-finite values (NaN or inf)")
    if np.abs(t[3] - (0.0, 0.0, 0.0, 1.0)).max() > _SE3_TOL:
        raise InputError(f"{what} last row must be [0, 0, 0, 1], got {t[3].tolist()}")
    rot = t[:3, :3]
    ortho = float(np.abs(rot.T @ rot - np.eye(3)).max())
    if ortho > _SE3_TOL:
        raise InputError(f"{what} rotation is not orthonormal: max |R^T R - I| = {ortho:.3g} > {_SE3_TOL:g}")
    det = _det3(rot)
    if abs(det - 1.0) > _SE3_TOL:
        raise InputError(f"{what} rotation has det {det:.6g}, need +1 (not a reflection)")
    if ortho > 1e-12:  # within tolerance but not exact: project onto SO(3)
        u, _, vt = np.linalg.svd(rot)
        t[:3, :3] = u @ vt
    t[3] = (0.0, 0.0, 0.0, 1.0)
    return t


def _det3(m: NDArray[np.float64]) -> float:
    """Determinant of a 3x3 matrix (scalar formula; avoids LAPACK call overhead)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    return float(a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g))


def _frozen(array: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return a read-only copy of ``array``."""
    out = np.array(array, dtype=np.float64)
    out.flags.writeable = False
    return out


class Arm:
    """A fixed-base robot arm: Pinocchio model, end-effector frame and base pose in the camera.

    Args:
        model: Pinocchio model of the arm (copied). Only models whose joints
            have ``nq == nv`` (revolute, prismatic) are supported.
        ee_frame: Name of the end-effector frame in ``model``.
        camera_from_base: 4x4 pose of the robot base in the camera frame;
            identity when omitted.
        name: Name used in messages, e.g. ``"left_arm"``.
        q_neutral: Home configuration inside the limits; defaults to
            Pinocchio's neutral configuration clipped into the limits.
    """

    def __init__(
        self,
        model: pin.Model,
        ee_frame: str,
        camera_from_base: ArrayLike | None = None,
        *,
        name: str,
        q_neutral: ArrayLike | None = None,
    ) -> None:
        if not isinstance(name, str) or not name:
            raise InputError(f"arm name must be a non-empty string, got {name!r}")
        self._name = name
        if model.nq != model.nv:
            raise InputError(
                f"arm {name!r}: only joints with nq == nv (revolute, prismatic) are supported, "
                f"got nq={model.nq}, nv={model.nv}"
            )
        if not isinstance(ee_frame, str) or not model.existFrame(ee_frame):
            raise InputError(f"arm {name!r}: model has no frame named {ee_frame!r}")
        self._model = pin.Model(model)
        self._data = self._model.createData()
        self._ee_frame = ee_frame
        self._frame_id = self._model.getFrameId(ee_frame)
        self._lower = _frozen(self._model.lowerPositionLimit)
        self._upper = _frozen(self._model.upperPositionLimit)
        if np.isnan(self._lower).any() or np.isnan(self._upper).any() or (self._lower > self._upper).any():
            raise InputError(f"arm {name!r}: joint limits must satisfy lower <= upper")
        neutral = pin.neutral(self._model) if q_neutral is None else q_neutral
        q_home = self._check_q(neutral, "q_neutral")
        if q_neutral is None:
            q_home = np.clip(q_home, self._lower, self._upper)
        elif ((q_home < self._lower) | (q_home > self._upper)).any():
            raise InputError(f"arm {name!r}: q_neutral is outside the joint limits")
        self._q_neutral = _frozen(q_home)
        self.camera_from_base = np.eye(4) if camera_from_base is None else camera_from_base

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        ee_frame: str,
        camera_from_base: ArrayLike | None = None,
        *,
        name: str,
        locked_joints: Sequence[str] = (),
    ) -> Arm:
        """Load a fixed-base arm from a URDF file.

        Args:
            path: URDF file (meshes are not loaded).
            ee_frame: End-effector frame name (a link or joint name of the URDF).
            camera_from_base: 4x4 base pose in the camera frame; identity when omitted.
            name: Arm name for messages.
            locked_joints: Joint names removed from the model, frozen at their
                neutral value clipped into their limits (e.g. gripper fingers).
        """
        urdf = as_path(path, f"arm {name!r}: URDF file")
        if not urdf.is_file():
            raise InputError(f"arm {name!r}: URDF file not found: {urdf}")
        try:
            model = pin.buildModelFromUrdf(str(urdf))
        except (RuntimeError, ValueError) as exc:
            raise InputError(f"arm {name!r}: cannot parse URDF {urdf}: {exc}") from exc
        model = _lock_joints(model, locked_joints, name)
        return cls(model, ee_frame, camera_from_base, name=name)

    @classmethod
    def kuka_lwr(cls, camera_from_base: ArrayLike | None = None, *, name: str = "kuka") -> Arm:
        """KUKA LWR 4+ (7 DoF) from the URDF shipped in ``shapeservo/data``; flange frame ``lwr_ee``."""
        return cls.from_urdf(KUKA_LWR4_URDF, "lwr_ee", camera_from_base, name=name)

    @classmethod
    def panda(
        cls,
        camera_from_base: ArrayLike | None = None,
        *,
        name: str = "panda",
        ee_frame: str = "panda_hand",
    ) -> Arm:
        """Franka Emika Panda (7 DoF) from ``example_robot_data``, fingers locked.

        The end effector defaults to ``panda_hand``: the flange (``panda_link8``,
        0.107 m beyond joint 7) turned -45 deg about its z axis to the hand's
        mounting. ``panda_hand_tcp`` is the point between the fingertips,
        0.1034 m further. ``q_neutral`` is the model's "ready" pose.
        """
        import example_robot_data  # deferred: only this constructor needs it

        robot = example_robot_data.load("panda")
        model = _lock_joints(robot.model, _PANDA_FINGER_JOINTS, name)
        finger_ids = {robot.model.getJointId(j) for j in _PANDA_FINGER_JOINTS}
        arm_idx = [robot.model.idx_qs[j] for j in range(1, robot.model.njoints) if j not in finger_ids]
        return cls(model, ee_frame, camera_from_base, name=name, q_neutral=robot.q0[arm_idx])

    # ------------------------------------------------------------------ properties

    @property
    def name(self) -> str:
        """Arm name used in messages."""
        return self._name

    @property
    def model(self) -> pin.Model:
        """The arm's Pinocchio model (do not modify; build a new Arm instead)."""
        return self._model

    @property
    def ee_frame(self) -> str:
        """Name of the end-effector frame."""
        return self._ee_frame

    @property
    def nq(self) -> int:
        """Number of joint coordinates."""
        return int(self._model.nq)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the actuated joints, in configuration order."""
        return tuple(self._model.names[1:])

    @property
    def lower(self) -> NDArray[np.float64]:
        """Lower joint position limits, shape ``(nq,)`` (read-only)."""
        return self._lower

    @property
    def upper(self) -> NDArray[np.float64]:
        """Upper joint position limits, shape ``(nq,)`` (read-only)."""
        return self._upper

    @property
    def velocity_limit(self) -> NDArray[np.float64]:
        """Joint velocity limits from the model, shape ``(nq,)`` (rad/s or m/s)."""
        return _frozen(self._model.velocityLimit)

    @property
    def q_neutral(self) -> NDArray[np.float64]:
        """Home configuration inside the joint limits, shape ``(nq,)`` (read-only)."""
        return self._q_neutral

    @property
    def camera_from_base(self) -> NDArray[np.float64]:
        """4x4 pose of the robot base in the camera frame (a copy)."""
        out: NDArray[np.float64] = self._camera_from_base.copy()
        return out

    @camera_from_base.setter
    def camera_from_base(self, value: ArrayLike) -> None:
        t = _check_se3(value, f"arm {self._name!r}: camera_from_base")
        self._camera_from_base = t
        self._base_from_camera = pin.SE3(t).inverse()

    def __repr__(self) -> str:
        return f"Arm(name={self._name!r}, nq={self.nq}, ee_frame={self._ee_frame!r})"

    # ------------------------------------------------------------------ kinematics

    def random_q(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """Uniformly random configuration inside the joint limits."""
        return rng.uniform(self._lower, self._upper)

    def fk(self, q: ArrayLike) -> NDArray[np.float64]:
        """Forward kinematics: ``camera_from_ee`` (4, 4) at configuration ``q`` (shape ``(nq,)``).

        ``q`` is not checked against the joint limits.
        """
        qv = self._check_q(q, "q")
        pin.forwardKinematics(self._model, self._data, qv)
        base_from_ee = pin.updateFramePlacement(self._model, self._data, self._frame_id)
        camera_from_ee: NDArray[np.float64] = self._camera_from_base @ base_from_ee.homogeneous
        return camera_from_ee

    def ik(
        self,
        camera_from_target: ArrayLike,
        q0: ArrayLike,
        *,
        tol_m: float = 1e-7,
        tol_rad: float = 1e-7,
        max_iters: int = 200,
        damping: float = 1e-6,
        max_step_rad: float = 0.5,
        raise_on_failure: bool = False,
    ) -> IkResult:
        """Inverse kinematics: joint configuration placing the end effector at a target pose.

        Args:
            camera_from_target: 4x4 target pose of the end-effector frame, camera frame.
            q0: Start configuration, shape ``(nq,)``; clipped into the joint limits.
            tol_m: Position tolerance (m).
            tol_rad: Rotation tolerance (rad).
            max_iters: Most linearised steps.
            damping: Smallest Levenberg-Marquardt damping (> 0); it grows
                tenfold after each rejected step and shrinks tenfold (down to
                this value) after each accepted one.
            max_step_rad: Largest joint change in one step (rad or m).
            raise_on_failure: Raise :class:`IkError` instead of returning an
                unsuccessful result.

        Returns:
            The result; ``result.q`` always lies inside the joint limits.

        Raises:
            ShapeServoError: bad target, ``q0`` or options.
            IkError: ``raise_on_failure`` and the tolerances were not met; the
                exception's ``result`` attribute holds the :class:`IkResult`.
        """
        _check_ik_options(tol_m, tol_rad, max_iters, damping, max_step_rad)
        target = self._base_from_camera * pin.SE3(
            _check_se3(camera_from_target, f"arm {self._name!r}: camera_from_target")
        )
        q = np.clip(self._check_q(q0, "q0"), self._lower, self._upper)
        q, base_from_ee, pos, rot, iters, reason = self._solve(
            target, q, tol_m, tol_rad, max_iters, damping, max_step_rad
        )
        result = IkResult(
            q=q,
            camera_from_ee=self._camera_from_base @ base_from_ee.homogeneous,
            position_error_m=pos,
            rotation_error_rad=rot,
            iterations=iters,
            success=reason == "converged",
            reason=reason,
        )
        if raise_on_failure and not result.success:
            error = IkError(
                f"IK failed for arm {self._name!r} ({reason} after {iters} iterations): residual "
                f"{pos:.3g} m, {rot:.3g} rad (tolerance {tol_m:g} m, {tol_rad:g} rad)"
            )
            error.result = result  # type: ignore[attr-defined]
            raise error
        return result

    # ------------------------------------------------------------------ internals

    def _check_q(self, q: ArrayLike, what: str) -> NDArray[np.float64]:
        """Return ``q`` as a fresh float (nq,) array, or raise ShapeServoError."""
        try:
            qv = np.array(q, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"arm {self._name!r}: {what} must be numeric: {exc}") from None
        if qv.shape != (self._model.nq,):
            raise InputError(f"arm {self._name!r}: {what} must have shape ({self._model.nq},), got {qv.shape}")
        if not np.isfinite(qv).all():
            raise InputError(f"arm {self._name!r}: {what} contains non-finite values (NaN or inf)")
        return qv

    def _residual(self, q: NDArray[np.float64], target: pin.SE3) -> tuple[pin.SE3, pin.SE3, NDArray[np.float64]]:
        """Return ``(base_from_ee, ee_from_target, log6(ee_from_target))`` at ``q``."""
        pin.forwardKinematics(self._model, self._data, q)
        base_from_ee = pin.updateFramePlacement(self._model, self._data, self._frame_id)
        ee_from_target = base_from_ee.actInv(target)
        return base_from_ee, ee_from_target, pin.log6(ee_from_target).vector

    def _error_jacobian(self, q: NDArray[np.float64], ee_from_target: pin.SE3) -> NDArray[np.float64]:
        """Jacobian of ``log6(ee_from_target)`` with respect to ``q`` (6, nv)."""
        jac = pin.computeFrameJacobian(self._model, self._data, q, self._frame_id, pin.LOCAL)
        out: NDArray[np.float64] = -pin.Jlog6(ee_from_target.inverse()) @ jac
        return out

    def _step(
        self, jac: NDArray[np.float64], err: NDArray[np.float64], q: NDArray[np.float64], lam: float
    ) -> tuple[NDArray[np.float64], bool]:
        """Damped least-squares step with joints pushing into a limit removed (active set).

        Returns the step and whether some joint on a limit was held back.
        """
        dq = -jac.T @ np.linalg.solve(jac @ jac.T + lam * _EYE6, err)
        blocked = ((q <= self._lower) & (dq < 0.0)) | ((q >= self._upper) & (dq > 0.0))
        if not blocked.any():
            return dq, False
        for _ in range(self._model.nq):
            free_jac = jac * ~blocked
            dq = -free_jac.T @ np.linalg.solve(free_jac @ free_jac.T + lam * _EYE6, err)
            more = ((q <= self._lower) & (dq < 0.0)) | ((q >= self._upper) & (dq > 0.0))
            if not (more & ~blocked).any():
                break
            blocked |= more
        return dq, True

    def _solve(
        self,
        target: pin.SE3,
        q: NDArray[np.float64],
        tol_m: float,
        tol_rad: float,
        max_iters: int,
        damping: float,
        max_step: float,
    ) -> tuple[NDArray[np.float64], pin.SE3, float, float, int, IkReason]:
        """Levenberg-Marquardt loop; returns ``(q, base_from_ee, pos_err, rot_err, iterations, reason)``."""
        model, lower, upper = self._model, self._lower, self._upper
        base_from_ee, ee_from_target, err = self._residual(q, target)
        cost = float(err @ err)
        lam, iters = damping, 0
        jac: NDArray[np.float64] | None = None
        reason: IkReason = "max_iters"
        while True:
            pos = float(np.linalg.norm(ee_from_target.translation))
            rot = float(np.linalg.norm(err[3:]))
            if pos <= tol_m and rot <= tol_rad:
                reason = "converged"
                break
            if iters >= max_iters:
                break
            iters += 1
            if jac is None:
                jac = self._error_jacobian(q, ee_from_target)
            dq, blocked = self._step(jac, err, q, lam)
            biggest = float(np.abs(dq).max())
            if biggest > max_step:
                dq *= max_step / biggest
            q_try = np.clip(pin.integrate(model, q, dq), lower, upper)
            trial = self._residual(q_try, target)
            cost_try = float(trial[2] @ trial[2])
            if cost_try < cost:
                q, cost, jac = q_try, cost_try, None
                base_from_ee, ee_from_target, err = trial
                lam = max(lam * 0.1, damping)
            else:
                lam *= 10.0
                if lam > _MAX_DAMPING:
                    reason = "joint_limits" if blocked else "singular"
                    break
        return q, base_from_ee, pos, rot, iters, reason


def _lock_joints(model: pin.Model, joints: Sequence[str], arm_name: str) -> pin.Model:
    """Return ``model`` with ``joints`` frozen at their neutral value clipped into the limits."""
    if isinstance(joints, str):
        raise InputError(f"arm {arm_name!r}: locked_joints must be a sequence of names, not a string")
    if not joints:
        return model
    missing = [j for j in joints if not model.existJointName(j)]
    if missing:
        raise InputError(f"arm {arm_name!r}: cannot lock unknown joints {missing}")
    q_ref = np.clip(pin.neutral(model), model.lowerPositionLimit, model.upperPositionLimit)
    return pin.buildReducedModel(model, [model.getJointId(j) for j in joints], q_ref)


def _check_ik_options(tol_m: float, tol_rad: float, max_iters: int, damping: float, max_step_rad: float) -> None:
    """Raise ShapeServoError unless the IK options are usable."""
    for label, value in (
        ("tol_m", tol_m),
        ("tol_rad", tol_rad),
        ("damping", damping),
        ("max_step_rad", max_step_rad),
    ):
        if not (isinstance(value, (int, float, np.floating, np.integer)) and 0.0 < value < math.inf):
            raise InputError(f"{label} must be a finite number > 0, got {value!r}")
    if isinstance(max_iters, bool) or not isinstance(max_iters, (int, np.integer)) or max_iters < 1:
        raise InputError(f"max_iters must be an integer >= 1, got {max_iters!r}")
