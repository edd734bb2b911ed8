"""A cell built from its file and checked before any robot moves: scenario, calibration, camera, links, limits.

Refused with an :class:`~shapeservo.errors.InputError` naming the key: a scenario or calibration file
that does not load (or a hand-eye file of the wrong kind), an unknown camera source, a link that does
not answer (unreachable address, server down, wrong keys), arms served by no link or by two, limits
missing for an arm or a joint, and a workspace box or position limits that exclude the arm's current pose.
"""

from __future__ import annotations

import contextlib
import dataclasses
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shapeservo._validate import FloatArray, noise_within_image
from shapeservo.cell.camera import CameraPerception, FrameSource, RenderedSource, open_camera
from shapeservo.cell.cell_config import CellFile
from shapeservo.cell.keys import ClientKeys, ServerKeys, make_keys
from shapeservo.cell.link import LinkRobot
from shapeservo.cell.robot import MultiRobot, RobotBackend
from shapeservo.cell.safety import ArmLimits, GuardedRobot, WorkspaceBox
from shapeservo.cell.server import RobotServer
from shapeservo.cell.sim_robot import SimulatedRobot
from shapeservo.errors import InputError, RobotLinkError, ShapeServoError
from shapeservo.robots import Arm
from shapeservo.scenario import Scenario, load_scenario
from shapeservo.sim.rendered import RenderedView
from shapeservo.sim.setup import ServoSetup, build_setup

__all__ = ["Cell", "build_cell", "simulated_robot"]


@dataclass
class Cell:
    """A checked cell, ready to run: close it (robots stopped, links and servers shut) when done."""

    spec: CellFile
    setup: ServoSetup
    robot: GuardedRobot
    perception: CameraPerception
    desired: CameraPerception
    sim: SimulatedRobot | None = None
    links: list[LinkRobot] = field(default_factory=list)
    servers: list[RobotServer] = field(default_factory=list)
    _keys_dir: tempfile.TemporaryDirectory[str] | None = None

    @property
    def period_s(self) -> float:
        return 1.0 / self.spec.loop_rate_hz

    def close(self) -> None:
        for link in self.links:
            link.close()
        for server in self.servers:
            server.close()
        self.perception.source.close()
        self.desired.source.close()
        if self._keys_dir is not None:
            self._keys_dir.cleanup()


def _path(base: Path, value: str) -> Path:
    p = Path(value).expanduser()
    return p if p.is_absolute() else base / p


def scenario_source(spec: CellFile, base: Path) -> str:
    """The cell's scenario as ``load_scenario`` takes it: a built-in name, or the file relative to the cell file."""
    return spec.scenario if not spec.scenario.endswith(".toml") else str(_path(base, spec.scenario))


def _scenario(spec: CellFile, base: Path, overrides: Mapping[str, Any] | None) -> Scenario:
    try:
        s = load_scenario(scenario_source(spec, base), overrides=overrides)
    except InputError as exc:
        raise InputError(f"scenario = {spec.scenario!r}: {exc}") from None
    cam = spec.camera
    if cam.handeye is not None:
        from shapeservo.cell.handeye import load_handeye

        s = dataclasses.replace(
            s, world_from_camera=load_handeye(_path(base, cam.handeye), mode="eye-to-hand", key="camera.handeye")
        )
    if cam.intrinsics is not None:
        from shapeservo.calibration import load_camera

        try:
            c = load_camera(_path(base, cam.intrinsics))
        except InputError as exc:
            raise InputError(f"camera.intrinsics = {cam.intrinsics!r}: {exc}") from None
        s = dataclasses.replace(s, camera_K=np.asarray(c.K), image_size=c.size or s.image_size)
    return s


def _limits(spec: CellFile, setup: ServoSetup) -> tuple[dict[str, ArmLimits], dict[str, WorkspaceBox]]:
    limits, boxes = {}, {}
    for arm in setup.arms:
        table = spec.safety.arms.get(arm.name)
        if table is None:
            raise InputError(f"safety.arms.{arm.name}: missing (every arm needs position and velocity limits)")
        for key in ("lower", "upper", "velocity"):
            n = len(getattr(table, key))
            if n != arm.nq:
                raise InputError(f"safety.arms.{arm.name}.{key} has {n} values; arm {arm.name!r} has {arm.nq} joints")
        try:
            limits[arm.name] = ArmLimits(np.array(table.lower), np.array(table.upper), np.array(table.velocity))
        except InputError as exc:
            raise InputError(f"safety.arms.{arm.name}: {exc}") from None
        box = spec.safety.workspace.get(arm.name)
        if box is None:
            raise InputError(f"safety.workspace.{arm.name}: missing (every gripper needs a workspace box)")
        try:
            boxes[arm.name] = WorkspaceBox(np.array(box.lower), np.array(box.upper))
        except InputError as exc:
            raise InputError(f"safety.workspace.{arm.name}: {exc}") from None
    extra = sorted((set(spec.safety.arms) | set(spec.safety.workspace)) - {a.name for a in setup.arms})
    if extra:
        raise InputError(
            f"safety: limits for unknown arm(s) {extra} (the scenario's arms: {[a.name for a in setup.arms]})"
        )
    return limits, boxes


def simulated_robot(setup: ServoSetup) -> SimulatedRobot:
    """The scenario's arms at the initial configuration, holding the simulated object (asynchronous motion)."""
    grasps = [p.points_ee for p in setup.patches]
    # the robot's own arm models: Pinocchio's data is not shared with the loop's thread
    arms = [Arm(a.model, a.ee_frame, a.camera_from_base, name=a.name, q_neutral=a.q_neutral) for a in setup.arms]
    return SimulatedRobot(arms, setup.make_world(), grasps, setup.fixed_points, setup.q_initial, asynchronous=True)


def _connect(spec: CellFile, base: Path, setup: ServoSetup, cell: dict[str, Any]) -> list[RobotBackend]:
    backends: list[RobotBackend] = []
    served: dict[str, int] = {}
    for i, link in enumerate(spec.links):
        if link.deadline_s > 1.0 / spec.loop_rate_hz:
            raise InputError(
                f"links[{i}].deadline_s = {link.deadline_s} must be <= the loop period "
                f"{1.0 / spec.loop_rate_hz:g} s (so a dead link shows within 2 periods)"
            )
        for arm in link.arms:
            if arm not in {a.name for a in setup.arms}:
                raise InputError(f"links[{i}].arms: {arm!r} is not an arm of the scenario")
            if arm in served:
                raise InputError(f"links[{i}].arms: {arm!r} is already served by links[{served[arm]}]")
            served[arm] = i
        if link.address == "sim":
            keys = _sim_server(setup, link.arms, link.heartbeat_s, cell, key=f"links[{i}]")
        elif link.keys is None:
            raise InputError(f"links[{i}].keys: missing (a `shapeservo cell-keys` folder; the link is authenticated)")
        else:
            keys = ClientKeys.from_folder(_path(base, link.keys), key=f"links[{i}].keys")
        address = cell["servers"][-1].address if link.address == "sim" else link.address
        try:
            robot = LinkRobot(address, keys=keys, deadline_s=link.deadline_s)
        except (RobotLinkError, InputError) as exc:
            raise InputError(f"links[{i}].address = {link.address!r}: {exc}") from None
        cell["links"].append(robot)
        if sorted(robot.arm_names) != sorted(link.arms):
            raise InputError(f"links[{i}].arms = {link.arms}: the server at {address} serves {list(robot.arm_names)}")
        backends.append(robot)
    missing = [a.name for a in setup.arms if a.name not in served]
    if missing:
        raise InputError(f"links: no link serves the arm(s) {missing}")
    return backends


def _sim_server(
    setup: ServoSetup, arms: list[str], heartbeat_s: float, cell: dict[str, Any], *, key: str
) -> ClientKeys:
    if sorted(arms) != sorted(a.name for a in setup.arms):
        raise InputError(f"{key}.arms: the simulated server serves every arm of the scenario")
    sim = cell["sim"] = simulated_robot(setup)
    tmp = cell["keys_dir"] = tempfile.TemporaryDirectory(prefix="shapeservo-keys-")
    folder = make_keys(Path(tmp.name) / "keys")
    server = RobotServer(sim, keys=ServerKeys.from_folder(folder), heartbeat_timeout_s=heartbeat_s).start()
    cell["servers"].append(server)
    return ClientKeys.from_folder(folder)


class _Still:
    """A simulated scene that does not move (the desired configuration, photographed before the run)."""

    def __init__(self, shape: FloatArray) -> None:
        self._shape = shape

    def shape(self) -> FloatArray:
        out: FloatArray = self._shape.copy()
        return out


def _cameras(
    spec: CellFile, base: Path, setup: ServoSetup, sim: SimulatedRobot | None
) -> tuple[CameraPerception, CameraPerception]:
    """The loop's camera and the desired configuration's view (a rendered still, or ``desired.image``)."""
    cam = spec.camera
    rng = np.random.default_rng(spec.seed)
    matches = None if cam.matches is None else (cam.matches[0], cam.matches[1])
    if matches is not None and matches[1] > setup.model_template.n:  # was cut to the particle count without a word
        raise InputError(
            f"camera.matches = {list(matches)}: at most {setup.model_template.n} matches per frame (the particles)"
        )
    if cam.source == "sim":
        if sim is None:
            raise InputError("camera.source = 'sim' needs the simulated robot: a link with address = 'sim'")
        if spec.desired.image is not None:  # was ignored without a word
            raise InputError(
                f"desired.image = {spec.desired.image!r}: camera.source = 'sim' renders the desired configuration "
                "itself; leave desired.image out"
            )
        noise_within_image(f"camera.jitter_px = {cam.jitter_px:g}", cam.jitter_px, setup.camera.size)
        view = RenderedView(setup.true_template, setup.camera, setup.patch_groups, reference_shape=setup.initial_shape)
        live = CameraPerception(
            RenderedSource(view, sim, rng), view.matcher, rng, matches=matches, jitter_px=cam.jitter_px
        )
        still = RenderedSource(view, _Still(setup.desired_shape), rng)
        return live, CameraPerception(still, view.matcher, rng, jitter_px=cam.jitter_px)
    if cam.jitter_px > 0:
        raise InputError(f"camera.jitter_px = {cam.jitter_px}: simulated noise is for camera.source = 'sim' only")
    if spec.desired.image is None:
        raise InputError(
            "desired.image: missing (an image or a folder of the desired configuration seen by the camera)"
        )
    matcher = _matcher(setup)
    live = CameraPerception(_open(cam.source, base, "camera.source"), matcher, rng, matches=matches)
    return live, CameraPerception(_open(spec.desired.image, base, "desired.image"), matcher, rng)


def _matcher(setup: ServoSetup) -> Any:
    from shapeservo.perception import ArucoMatcher
    from shapeservo.printable import MarkerSpec, default_marker_size, smallest_dictionary

    t = setup.model_template
    return ArucoMatcher(MarkerSpec(smallest_dictionary(t.n), default_marker_size(t), np.arange(t.n)))


def _open(source: str | int, base: Path, key: str) -> FrameSource:
    src = source if isinstance(source, int) or "://" in source or source.isdigit() else str(_path(base, source))
    try:
        return open_camera(src)
    except InputError as exc:
        raise InputError(f"{key} = {source!r}: {exc}") from None


def build_cell(
    spec: CellFile, base: Path, *, dry_run: bool = False, overrides: Mapping[str, Any] | None = None
) -> Cell:
    """Builds and checks the cell (see the module docs); nothing is commanded. ``overrides`` set keys of its
    scenario (dotted, as ``load_scenario`` takes them: ``servo --set``)."""
    scenario = _scenario(spec, base, overrides)  # its errors name the key already
    try:
        setup = build_setup(scenario)
    except InputError as exc:
        raise InputError(f"scenario = {spec.scenario!r}: {exc}") from None
    limits, boxes = _limits(spec, setup)
    parts: dict[str, Any] = {"servers": [], "links": [], "sim": None, "keys_dir": None}
    try:
        robots = MultiRobot(_connect(spec, base, setup, parts))
        perception, desired = _cameras(spec, base, setup, parts["sim"])
        w_from_c = setup.scenario.world_from_camera
        fk = {a.name: (lambda q, a=a: w_from_c @ a.fk(q)) for a in setup.arms}
        guard = GuardedRobot(robots, limits, boxes, fk, 1.0 / spec.loop_rate_hz, dry_run=dry_run)
        _check_start(guard, robots.read())
    except BaseException:
        _close_parts(parts)
        raise
    return Cell(
        spec, setup, guard, perception, desired, parts["sim"], parts["links"], parts["servers"], parts["keys_dir"]
    )


def _check_start(guard: GuardedRobot, q: dict[str, FloatArray]) -> None:
    for arm, qa in q.items():
        lim = guard.limits[arm]
        bad = np.flatnonzero((qa < lim.lower) | (qa > lim.upper))
        if bad.size:
            j = int(bad[0])
            raise InputError(
                f"safety.arms.{arm}: the arm's current joint {j} = {qa[j]:.4f} is outside "
                f"[{lim.lower[j]:.4f}, {lim.upper[j]:.4f}]"
            )
        where = guard.boxes[arm].violation(guard.world_from_ee[arm](qa)[:3, 3])
        if where is not None:
            raise InputError(f"safety.workspace.{arm} excludes the gripper's start pose ({where})")


def _close_parts(parts: dict[str, Any]) -> None:
    for link in parts["links"]:
        link.close()
    for server in parts["servers"]:
        with contextlib.suppress(ShapeServoError):
            server.close()
    if parts["keys_dir"] is not None:
        parts["keys_dir"].cleanup()
