"""Builds the recorders' :class:`Scene` from a servo set-up (and from ``track``'s template and camera)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from shapeservo._validate import FloatArray
from shapeservo.viz.records import ArmView, Frame, Scene

if TYPE_CHECKING:
    from shapeservo.camera import Camera
    from shapeservo.perception import MatchResult
    from shapeservo.robots import Arm
    from shapeservo.sim.perception import Observation, Perception
    from shapeservo.sim.records import IterationRecord
    from shapeservo.sim.setup import ServoSetup
    from shapeservo.template import Template
    from shapeservo.tracker import TrackResult

__all__ = ["arm_urdf", "record_frame", "scene_for_tracking", "scene_from_setup", "track_frame"]


def arm_urdf(robot: str) -> Path:
    """The URDF file of a built-in robot (``kuka_lwr`` or ``panda``)."""
    if robot == "kuka_lwr":
        from shapeservo.robots import KUKA_LWR4_URDF

        return KUKA_LWR4_URDF
    import pinocchio  # noqa: F401  (puts example_robot_data on the path)
    from example_robot_data.robots_loader import getModelPath

    sub = "panda_description/urdf/panda.urdf"
    return Path(getModelPath(sub)) / sub


def _joint_origins(arm: Arm) -> Callable[[FloatArray], FloatArray]:
    """A function from joint angles to every joint origin (base frame) then the end effector."""
    import pinocchio as pin

    model = arm.model
    data = model.createData()
    camera_from_base = arm.camera_from_base
    base_from_camera = np.linalg.inv(camera_from_base)

    def origins(q: FloatArray) -> FloatArray:
        pin.forwardKinematics(model, data, np.asarray(q, dtype=np.float64))
        pts = [np.array(data.oMi[j].translation) for j in range(model.njoints)]
        ee = base_from_camera @ arm.fk(q)
        return np.array([*pts, ee[:3, 3]])

    return origins


def scene_from_setup(setup: ServoSetup, *, desired_inferred: FloatArray | None = None, period_s: float = 0.1) -> Scene:
    """The static scene of a servo run: template triangles, camera, arms with their URDFs, goal shapes."""
    s = setup.scenario
    w_from_c = s.world_from_camera
    arms = tuple(
        ArmView(
            name=arm.name,
            urdf=arm_urdf(spec.robot),
            joint_names=tuple(arm.joint_names),
            world_from_base=w_from_c @ arm.camera_from_base,
            points_ee=np.asarray(patch.points_ee),
            joint_origins=_joint_origins(arm),
        )
        for arm, spec, patch in zip(setup.arms, s.arms, setup.patches, strict=True)
    )
    return Scene(
        name=s.name,
        triangles=setup.model_template.triangles,
        camera_K=np.asarray(setup.camera.K, dtype=np.float64),
        image_size=tuple(s.image_size),  # type: ignore[arg-type]
        world_from_camera=w_from_c,
        arms=arms,
        desired=setup.desired_shape,
        desired_inferred=desired_inferred,
        tolerance_mm=s.tolerance_mm,
        period_s=period_s,
    )


#: ``track``'s world: the camera at the origin, z up (the camera's -y), y its viewing direction.
WORLD_FROM_TRACKING_CAMERA = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])


def scene_for_tracking(template: Template, camera: Camera, *, fps: float, image_size: Sequence[int]) -> Scene:
    """The scene of ``track``: no robots, no truth; the camera at the world's origin."""
    return Scene(
        name="track",
        triangles=template.triangles,
        camera_K=np.asarray(camera.K, dtype=np.float64),
        image_size=(int(image_size[0]), int(image_size[1])),
        world_from_camera=WORLD_FROM_TRACKING_CAMERA,
        timeline="frame",
        period_s=1.0 / fps,
        time_name="video_time",
    )


def record_frame(
    rec: IterationRecord,
    setup: ServoSetup,
    *,
    seen: FloatArray,
    obs: Observation,
    qs: Sequence[FloatArray],
    view: Perception | None = None,
) -> Frame:
    """One servo iteration as a :class:`Frame`: what the camera saw (``seen``, the true shape before the
    step), the matches, the tracked and predicted shapes, the joint angles it was tracked with, and the
    record's numbers (the servo error is the one after the step, as in result.json). In images mode the
    camera image is rendered again as the perception did but without sensor noise, so that recording
    does not touch the run's random stream."""
    scalars = {
        "errors/servo_max_mm": rec.servo_error_mm,
        "errors/tracking_max_mm": rec.tracking_error_mm,
        "timing/tracking_ms": rec.tracking_ms,
        "timing/control_ms": rec.control_ms,
        "timing/ik_ms": rec.ik_ms,
        "timing/loop_ms": rec.loop_ms,
        "timing/world_ms": rec.world_ms,
        "perception/matches": float(rec.matches),
        "control/snapped": float(rec.snapped),
    }
    if rec.detected is not None:
        scalars["perception/detected_markers"] = float(rec.detected)
    image = None
    if view is not None and view.name == "images":
        v: Any = view  # a RenderedView
        image = v.renderer.render(seen, occluders=v.occluders(seen), blur_sigma=v.blur_sigma)
    return Frame(
        index=rec.iteration,
        tracked=rec.tracked,
        true=seen,
        predicted=rec.predicted,
        image=image,
        pixels=obs.pixels,
        ids=obs.ids,
        qs=list(qs),
        camera_from_ee=np.stack([arm.fk(q) for arm, q in zip(setup.arms, qs, strict=True)]),
        scalars=scalars,
    )


def track_frame(
    k: int, image: ArrayLike | None, shape: FloatArray | None, match: MatchResult | None, result: TrackResult | None
) -> Frame:
    """One frame of ``track`` as a :class:`Frame`: the source image, the matches, the tracked shape."""
    pixels = None if match is None else np.asarray(match.pixels)
    scalars = {"tracking/matches": 0.0 if pixels is None else float(len(pixels))}
    if result is not None:
        scalars["tracking/iterations"] = float(result.iterations)
        scalars["tracking/residual_mm"] = float(result.residual) * 1e3
    return Frame(
        index=k,
        tracked=shape,
        image=None if image is None else np.asarray(image),
        pixels=pixels,
        ids=None if match is None else np.asarray(match.ids),
        scalars=scalars,
    )
