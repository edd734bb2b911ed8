"""``shapeservo servo`` on the simulated cell over 127.0.0.1: convergence, faults, safety stops, bad cell files.

Every robot server is started by the test (the built-in cell starts its own) on 127.0.0.1 and closed by
it; every loop is bounded. Apart from the end-to-end run on the built-in cell, the cells use a copy of
the a4-sheet scenario with 2 start frames instead of 10 (a faster set-up).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import shapeservo
from shapeservo.cell.build import Cell, build_cell, simulated_robot
from shapeservo.cell.cell_config import BUILTIN_CELLS, load_cell_file
from shapeservo.cell.keys import ServerKeys, make_keys
from shapeservo.cell.run import CellRun, servo_cell
from shapeservo.cell.safety import READ_TOLERANCE, ArmLimits, GuardedRobot
from shapeservo.cell.server import RobotServer
from shapeservo.cli import main
from shapeservo.errors import InputError, SafetyStopError
from shapeservo.perception import MatchResult
from shapeservo.scenario import load_scenario
from shapeservo.sim.rendered import RenderedView
from shapeservo.sim.run import simulate
from shapeservo.sim.setup import build_setup

CELL_TEXT = BUILTIN_CELLS["sim-a4-sheet"].read_text()
SCENARIO_TEXT = (Path(shapeservo.__file__).parent / "scenarios" / "a4-sheet.toml").read_text()


def write_cell(folder: Path, changes: dict[str, str] | None = None) -> Path:
    """The built-in cell on a 2-start-frame copy of a4-sheet, at 5 Hz with a 0.2 s deadline (a loaded test
    machine keeps up), with text replacements (each must apply)."""
    (folder / "a4.toml").write_text(SCENARIO_TEXT.replace("init_frames = 10", "init_frames = 2"))
    text = CELL_TEXT.replace('scenario = "a4-sheet"', 'scenario = "a4.toml"')
    text = text.replace("loop_rate_hz = 10.0", "loop_rate_hz = 5.0").replace("deadline_s = 0.1", "deadline_s = 0.2")
    for old, new in (changes or {}).items():
        assert old in text, old
        text = text.replace(old, new, 1)
    path = folder / "cell.toml"
    path.write_text(text)
    return path


@pytest.fixture
def cells() -> Iterator[list[Cell]]:
    made: list[Cell] = []
    yield made
    for c in made:
        c.close()


def run_cell(
    path: Path,
    cells: list[Cell],
    *,
    during: Callable[[Cell], None] | None = None,
    iterations: int = 40,
    dry_run: bool = False,
) -> tuple[CellRun, Cell]:
    spec, base = load_cell_file(path)
    cell = build_cell(spec, base, dry_run=dry_run)
    cells.append(cell)
    if during is not None:
        threading.Thread(target=during, args=(cell,), daemon=True).start()
    return servo_cell(cell, iterations=iterations), cell


def after_targets(n: int, action: Callable[[Cell], None]) -> Callable[[Cell], None]:
    """A fault injected once the server has accepted ``n`` targets."""

    def inject(cell: Cell) -> None:
        while len(cell.servers[0].stats.accepted) < n:
            time.sleep(0.001)
        action(cell)

    return inject


def test_simulated_camera_noise_beyond_the_image_is_refused(tmp_path: Path) -> None:
    spec, base = load_cell_file(write_cell(tmp_path, {"jitter_px = 0.0": "jitter_px = 1e308"}))
    with pytest.raises(InputError, match=r"camera\.jitter_px = 1e\+308 exceeds the image's diagonal \(800 px\)"):
        build_cell(spec, base).close()


def test_a_missing_keys_folder_is_named_as_the_cell_file_names_it(tmp_path: Path) -> None:
    # it was named by the file inside it: "client_secret = '.../nokeys/client.key_secret': no such key file"
    changes = {'address = "sim"': 'address = "tcp://127.0.0.1:5555"\nkeys = "nokeys"'}
    spec, base = load_cell_file(write_cell(tmp_path, changes))
    with pytest.raises(InputError, match=r"^links\[0\]\.keys = '.*/nokeys': no such folder \(make keys with"):
        build_cell(spec, base).close()
    with pytest.raises(InputError, match=r"^--keys = 'nokeys': no such folder"):
        ServerKeys.from_folder("nokeys", key="--keys")


# ------------------------------------------------------------------ the whole path


def test_sim_cell_converges_over_the_link_and_every_command_arrives(tmp_path: Path, cells: list[Cell]) -> None:
    # the built-in cell at half its rate (deadline one period), so that a loaded test machine keeps up
    text = CELL_TEXT.replace("loop_rate_hz = 10.0", "loop_rate_hz = 5.0")
    text = text.replace("deadline_s = 0.1", "deadline_s = 0.2")
    (tmp_path / "cell.toml").write_text(text)
    spec, base = load_cell_file(tmp_path / "cell.toml")
    cell = build_cell(spec, base)
    cells.append(cell)
    run = servo_cell(cell, iterations=200)
    r = run.result
    assert r.converged and r.stopped is None, r.message
    assert r.final_max_servo_error_mm <= 0.5  # simulate a4-sheet's bound (tolerance_mm)
    sent = [c["q"] for c in run.commands]
    received = [m.q for m in cell.servers[0].stats.accepted]
    assert len(sent) == r.iterations == len(received) and received == sent  # none lost, none reordered
    stats = cell.servers[0].stats
    assert (stats.stale, stats.malformed, stats.refused, cell.links[0].stale_replies) == (0, 0, 0, 0)
    assert set(r.to_dict()) == set(simulate("a4-sheet", iterations=1).to_dict())  # result.json: simulate's keys


def test_a_recorder_gets_the_scene_and_one_frame_per_commanded_iteration(tmp_path: Path, cells: list[Cell]) -> None:
    class Collect:
        def __init__(self) -> None:
            self.scenes: list[Any] = []
            self.frames: list[Any] = []

        def start(self, scene: Any) -> None:
            self.scenes.append(scene)

        def record(self, frame: Any) -> None:
            self.frames.append(frame)

        def close(self) -> None:
            pass

    spec, base = load_cell_file(write_cell(tmp_path))
    cell = build_cell(spec, base)
    cells.append(cell)
    rec = Collect()
    run = servo_cell(cell, iterations=4, recorder=rec)
    assert len(rec.scenes) == 1 and len(rec.frames) == run.result.iterations == 4
    assert [f.index for f in rec.frames] == [0, 1, 2, 3]
    np.testing.assert_allclose(rec.frames[0].qs[0], cell.setup.q_initial[0])  # tracked with the start pose


def test_dry_run_computes_and_logs_commands_but_sends_none(tmp_path: Path, cells: list[Cell]) -> None:
    run, cell = run_cell(write_cell(tmp_path), cells, iterations=3, dry_run=True)
    assert len(run.commands) == 3 and not any(c["sent"] for c in run.commands)
    assert len(cell.servers[0].stats.accepted) == 0
    assert cell.sim is not None and cell.sim.commands == 0
    for arm, q0 in zip(cell.setup.arms, cell.setup.q_initial, strict=True):
        np.testing.assert_array_equal(cell.sim.read()[arm.name], q0)
    assert not np.allclose(run.commands[0]["q"]["left"], cell.setup.q_initial[0])  # a real command was computed


# ------------------------------------------------------------------ faults


def test_a_server_that_stops_answering_stops_the_loop_within_two_periods(tmp_path: Path, cells: list[Cell]) -> None:
    muted: list[float] = []

    def mute(cell: Cell) -> None:
        cell.servers[0].mute = True
        muted.append(time.monotonic())

    # 2 Hz: the bound holds when an iteration fits in its period, which a loaded test machine keeps at this rate
    path = write_cell(tmp_path, {"loop_rate_hz = 5.0": "loop_rate_hz = 2.0"})
    run, cell = run_cell(path, cells, during=after_targets(3, mute))
    assert run.result.stopped == "link" and "no reply" in run.result.message, run.result.message
    assert run.stopped_at is not None and run.stopped_at - muted[0] <= 2 * cell.period_s
    assert 3 <= len(cell.servers[0].stats.accepted) <= 4


def test_a_killed_server_stops_the_loop_and_its_watchdog_stops_the_arm(tmp_path: Path, cells: list[Cell]) -> None:
    before: list[int] = []

    def kill(cell: Cell) -> None:  # the link thread dies without a word; the arm was moving (not stopped)
        assert cell.sim is not None and not cell.sim.stopped
        before.append(cell.servers[0].stats.watchdog_stops)
        cell.servers[0].kill()

    path = write_cell(tmp_path, {"heartbeat_s = 2.0": "heartbeat_s = 1.0"})
    run, cell = run_cell(path, cells, during=after_targets(3, kill))
    assert run.result.stopped == "link" and "no reply" in run.result.message, run.result.message
    time.sleep(1.3)
    assert cell.sim is not None and cell.sim.stopped and "heartbeat" in cell.sim.faults()[-1]
    assert cell.servers[0].stats.watchdog_stops == before[0] + 1


def test_malformed_replies_stop_the_loop_and_the_arm(tmp_path: Path, cells: list[Cell]) -> None:
    def corrupt(cell: Cell) -> None:
        cell.servers[0].corrupt = True

    run, cell = run_cell(write_cell(tmp_path), cells, during=after_targets(3, corrupt))
    assert run.result.stopped == "link" and "malformed reply refused" in run.result.message
    assert cell.sim is not None and cell.sim.stopped  # the stop request itself arrived; only its reply was bad


@pytest.mark.parametrize(("value", "shown"), [(1e308, "1e+308"), (2.1, "2.1")])
def test_a_joint_reading_outside_the_limits_stops_the_loop_before_any_command_from_it(
    tmp_path: Path, cells: list[Cell], value: float, shown: str
) -> None:
    # The loop checked readings only at the start: a server reporting 1e308 gave a misleading "cannot reach" stop,
    # and one beyond a limit went on. (A NaN never crosses the link: the server's messages refuse it.)
    sent_before: list[int] = []

    def faulty(cell: Cell) -> None:
        assert cell.sim is not None
        read = cell.sim.read

        def reading() -> dict[str, np.ndarray]:
            q = read()
            q["left"][3] = value
            return q

        sent_before.append(len(cell.servers[0].stats.accepted))
        cell.sim.read = reading  # type: ignore[method-assign]

    run, cell = run_cell(write_cell(tmp_path), cells, during=after_targets(3, faulty))
    assert run.result.stopped == "safety", run.result.message
    assert f"arm 'left' joint 3: the robot reported {shown}, outside its position limits [-2.0944, 2.0944]" in (
        run.result.message
    )
    assert len(cell.servers[0].stats.accepted) <= sent_before[0] + 1  # at most the command already under way
    assert len(cell.servers[0].stats.accepted) == sum(c["sent"] for c in run.commands)
    assert cell.sim is not None and cell.sim.stopped


def test_a_reading_within_the_tolerance_is_kept_as_read_and_others_are_refused() -> None:
    class Reading:
        def __init__(self) -> None:
            self.q: dict[str, list[float]] = {}

        def read(self) -> dict[str, list[float]]:
            return dict(self.q)

    backend = Reading()
    limits = {"a": ArmLimits(np.array([-1.0, 0.0]), np.array([1.0, 0.5]), np.array([1.0, 1.0]))}
    guard = GuardedRobot(backend, limits, {}, {}, period_s=0.1)  # type: ignore[arg-type]
    backend.q = {"a": [1.0 + 0.9 * READ_TOLERANCE, -0.5 * READ_TOLERANCE]}
    np.testing.assert_array_equal(guard.read()["a"], backend.q["a"])  # not clamped
    for q, message in (
        (
            {"a": [1.0 + 1.1 * READ_TOLERANCE, 0.0]},
            r"arm 'a' joint 0: the robot reported 1\.0011, outside its position limits \[-1\.0000, 1\.0000\]",
        ),
        ({"a": [0.0, float("-inf")]}, r"arm 'a' joint 1: the robot reported -inf"),
        ({"a": [0.0]}, r"arm 'a': the robot reported 1 joints, the arm has 2"),
        ({"b": [0.0, 0.0]}, r"the robot's reading has no arm 'a' \(it has b\)"),
    ):
        backend.q = q
        with pytest.raises(SafetyStopError, match=message):
            guard.read()


def test_a_camera_that_stops_delivering_stops_the_robots(tmp_path: Path, cells: list[Cell]) -> None:
    def stall(cell: Cell) -> None:
        cell.perception.source.stalled = True  # type: ignore[attr-defined]

    run, cell = run_cell(write_cell(tmp_path), cells, during=after_targets(3, stall))
    assert run.result.stopped == "camera" and "no frame within 500 ms" in run.result.message
    assert cell.sim is not None and cell.sim.stopped and cell.sim.faults()[0].startswith("stopped: client: ")


def test_ctrl_c_stops_the_loop_and_the_robots(tmp_path: Path, cells: list[Cell]) -> None:
    def interrupt(cell: Cell) -> None:
        def read(timeout_s: float) -> object:
            raise KeyboardInterrupt  # as if Ctrl-C arrived while the loop waited for a frame

        cell.perception.source.read = read  # type: ignore[method-assign]

    run, cell = run_cell(write_cell(tmp_path), cells, during=after_targets(3, interrupt))
    assert run.result.stopped == "interrupted"
    assert cell.sim is not None and cell.sim.stopped and "interrupted by Ctrl-C" in cell.sim.faults()[0]


def test_a_stop_on_lost_tracking_says_why_the_last_frame_was_lost(tmp_path: Path, cells: list[Cell]) -> None:
    class Wrong:  # detections at random pixels: the fit cannot explain them (the reprojection RMS rule)
        def __init__(self) -> None:
            self.rng = np.random.default_rng(0)

        def match(self, image: object) -> MatchResult:
            return MatchResult(np.arange(10), self.rng.uniform([0.0, 0.0], [640.0, 480.0], (10, 2)))

    def wrong(cell: Cell) -> None:
        cell.perception.matcher = Wrong()

    run, _ = run_cell(write_cell(tmp_path), cells, during=after_targets(3, wrong))
    assert run.result.stopped == "tracking_lost", run.result.message
    assert "frames in a row" in run.result.message and "; the last: " in run.result.message
    assert "px >" in run.result.message.split("; the last: ")[1], run.result.message


def test_lost_tracking_holds_the_robots_then_stops_them(tmp_path: Path, cells: list[Cell]) -> None:
    class Blind:
        def match(self, image: object) -> MatchResult:
            return MatchResult(np.zeros(0, np.int64), np.zeros((0, 2)))

    sent_before: list[int] = []

    def blind(cell: Cell) -> None:  # the sheet leaves the view, or the light goes out
        sent_before.append(len(cell.servers[0].stats.accepted))
        cell.perception.matcher = Blind()

    run, cell = run_cell(write_cell(tmp_path), cells, during=after_targets(3, blind))
    assert run.result.stopped == "tracking_lost" and "tracking lost on 6 frames in a row" in run.result.message
    assert run.result.message.endswith("the last: no match detected"), run.result.message
    assert len(cell.servers[0].stats.accepted) <= sent_before[0] + 1  # at most the command already under way
    assert cell.sim is not None and cell.sim.stopped
    assert len(cell.servers[0].stats.accepted) == sum(c["sent"] for c in run.commands)


def test_a_step_beyond_a_velocity_limit_is_never_sent(tmp_path: Path, cells: list[Cell]) -> None:
    fast = "velocity = [0.96, 0.96, 1.117, 1.117, 1.78, 1.6055, 1.6055]"
    path = write_cell(tmp_path, {fast: "velocity = [0.96, 0.96, 1.117, 1.117, 1.78, 0.05, 1.6055]"})
    run, cell = run_cell(path, cells)
    assert run.result.stopped == "safety" and "arm 'left' joint 5" in run.result.message
    assert [c["sent"] for c in run.commands][-1] is False and run.commands[-1]["refused"]
    q_prev = cell.setup.q_initial[0]
    for msg in cell.servers[0].stats.accepted:  # everything the server received respects the limit
        q = np.array(msg.q["left"])
        assert abs(q[5] - q_prev[5]) / cell.period_s <= 0.05
        q_prev = q
    assert len(cell.servers[0].stats.accepted) == sum(c["sent"] for c in run.commands)


def test_a_move_out_of_the_workspace_box_is_never_sent(tmp_path: Path, cells: list[Cell]) -> None:
    box = "lower = [-0.25, -0.15, 0.30]\nupper = [0.0, 0.15, 0.60]"
    path = write_cell(tmp_path, {box: "lower = [-0.1005, -0.15, 0.30]\nupper = [-0.0995, 0.15, 0.60]"})
    run, cell = run_cell(path, cells)
    assert run.result.stopped == "safety" and "arm 'left': the gripper would leave its workspace box" in (
        run.result.message
    )
    w_from_ee = cell.robot.world_from_ee["left"]
    for msg in cell.servers[0].stats.accepted:
        x = w_from_ee(np.array(msg.q["left"]))[0, 3]
        assert -0.1005 <= x <= -0.0995


# ------------------------------------------------------------------ a cell with its own server and camera files


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """keys/, a4.toml, frames/ (40 renders of the start configuration) and desired.png."""
    folder = tmp_path_factory.mktemp("scene")
    make_keys(folder / "keys")
    (folder / "a4.toml").write_text(SCENARIO_TEXT.replace("init_frames = 10", "init_frames = 2"))
    st = build_setup(load_scenario(str(folder / "a4.toml")))
    view = RenderedView(st.true_template, st.camera, st.patch_groups, reference_shape=st.initial_shape)
    rng = np.random.default_rng(5)
    (folder / "frames").mkdir()
    for k in range(40):
        cv2.imwrite(str(folder / "frames" / f"f{k:03d}.png"), view.image(st.initial_shape, rng))
    cv2.imwrite(str(folder / "desired.png"), view.image(st.desired_shape, rng))
    return folder


def real_cell(scene: Path, address: str, changes: dict[str, str] | None = None) -> Path:
    text = CELL_TEXT.replace('scenario = "a4-sheet"', 'scenario = "a4.toml"').replace(
        'source = "sim"', 'source = "frames"'
    )
    text = text.replace("jitter_px = 3.0", "").replace('address = "sim"', f'address = "{address}"\nkeys = "keys"')
    text = text.replace("[[links]]", '[desired]\nimage = "desired.png"\n\n[[links]]')
    for old, new in (changes or {}).items():
        assert old in text, old
        text = text.replace(old, new, 1)
    path = scene / f"cell-{abs(hash(str(changes)))}.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def server(scene: Path) -> Iterator[RobotServer]:
    robot = simulated_robot(build_setup(load_scenario(str(scene / "a4.toml"))))
    with RobotServer(robot, keys=ServerKeys.from_folder(scene / "keys"), heartbeat_timeout_s=5.0) as srv:
        yield srv


ARM_LIMITS = "velocity = [0.96, 0.96, 1.117, 1.117, 1.78, 1.6055, 1.6055]"


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"ADDRESS": "tcp://127.0.0.1:9"}, r"links\[0\]\.address = 'tcp://127\.0\.0\.1:9': .*no reply to hello"),
        ({'source = "frames"': 'source = "no/such/camera"'}, r"camera\.source = 'no/such/camera'"),
        (
            {ARM_LIMITS: "velocity = [0.96, 0.96, 1.117, 1.117, 1.78, 1.6055]"},
            r"safety\.arms\.left\.velocity has 6 values; arm 'left' has 7 joints",
        ),
        ({"[safety.arms.right]\n": "[safety.arms.other]\n"}, r"safety\.arms\.right: missing"),
        (
            {"upper = [0.0, 0.15, 0.60]": "upper = [-0.2, 0.15, 0.60]"},
            r"safety\.workspace\.left excludes the gripper's start pose \(x = -0\.1000 m outside",
        ),
        (
            {"frame_timeout_s = 0.5": 'frame_timeout_s = 0.5\nhandeye = "eye-in-hand.json"'},
            r"camera\.handeye = .*'eye-in-hand' calibration, this cell needs 'eye-to-hand'",
        ),
        ({"frame_timeout_s = 0.5": 'frame_timeout_s = 0.5\nhandeye = "a4.toml"'}, r"camera\.handeye = .*a4\.toml"),
        ({"loop_rate_hz = 10.0": "loop_rate_hz = 10.0\nspeed = 3"}, r"unknown key speed = 3"),
        ({"deadline_s = 0.1": "deadline_s = 0.5"}, r"links\[0\]\.deadline_s = 0\.5 must be <= the loop period"),
        (  # a ValueError traceback from the loop's random draw
            {"matches = [1, 10]": "matches = [10, 1]"},
            r"camera\.matches = \[10, 1\].*must be \[min, max\] with min <= max",
        ),
        (  # cut to the particle count without a word
            {"matches = [1, 10]": "matches = [1, 100000]"},
            r"camera\.matches = \[1, 100000\]: at most 64 matches per frame",
        ),
        ({"loop_rate_hz = 10.0": "loop_rate_hz = 1e-300"}, r"loop_rate_hz = 1e-300"),  # overflowed time.sleep
        (  # a safety layer that checks nothing
            {"upper = [0.0, 0.15, 0.60]": "upper = [0.0, 0.15, 1e300]"},
            r"safety\.workspace\.left\.upper\[2\] = 1e\+300 is out of range: must be <= 100\.0",
        ),
    ],
)
def test_bad_cell_files_are_refused_before_any_robot_moves(
    scene: Path, server: RobotServer, changes: dict[str, str], match: str
) -> None:
    (scene / "eye-in-hand.json").write_text('{"kind": "shapeservo-handeye", "mode": "eye-in-hand"}')
    changes = dict(changes)
    address = changes.pop("ADDRESS", server.address)
    path = real_cell(scene, address, changes)
    with pytest.raises(InputError, match=match):
        spec, base = load_cell_file(path)
        build_cell(spec, base).close()
    assert len(server.stats.accepted) == 0 and server.robot.read()["left"].tolist() == (
        build_setup(load_scenario(str(scene / "a4.toml"))).q_initial[0].tolist()
    )
    assert main(["servo", str(path), "--out", str(scene / "out-never"), "-q"]) == 2
    assert not (scene / "out-never").exists()


def test_a_server_process_killed_mid_run_makes_the_client_exit_non_zero(scene: Path, tmp_path: Path) -> None:
    cli = [sys.executable, "-m", "shapeservo"]
    srv = subprocess.Popen(
        [
            *cli,
            "cell-server",
            str(scene / "a4.toml"),
            "--keys",
            str(scene / "keys"),
            "--bind",
            "tcp://127.0.0.1:0",
            "--heartbeat",
            "0.5",
            "--log-every",
            "5",
            "--seconds",
            "60",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert srv.stdout is not None
        address = srv.stdout.readline().split(" on ")[-1].strip()
        client = subprocess.Popen(
            [*cli, "servo", str(real_cell(scene, address)), "--out", str(tmp_path / "out"), "-q"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert srv.stdout.readline().startswith("accepted 5 targets")
        os.kill(srv.pid, signal.SIGKILL)
        _, err = client.communicate(timeout=30)
    finally:
        srv.kill()
        srv.wait()
    assert client.returncode == 1 and "no reply to" in err, err
    assert (tmp_path / "out" / "cell.json").is_file()


def test_a_desired_image_without_markers_is_refused_before_any_command(scene: Path, server: RobotServer) -> None:
    # a grey desired.png gave a "desired shape" from the grippers alone and a servo error of 0.000 mm
    cv2.imwrite(str(scene / "blank.png"), np.full((480, 640), 128, np.uint8))
    path = real_cell(scene, server.address, {'image = "desired.png"': 'image = "blank.png"'})
    sent = len(server.stats.accepted)
    assert main(["servo", str(path), "--out", str(scene / "out-blank"), "-q"]) == 2
    assert len(server.stats.accepted) == sent and not (scene / "out-blank").exists()


def test_a_desired_image_with_the_simulated_camera_is_refused(tmp_path: Path) -> None:
    path = write_cell(tmp_path, {"[[links]]": '[desired]\nimage = "nope.png"\n\n[[links]]'})  # was ignored
    with pytest.raises(InputError, match=r"desired\.image = 'nope\.png': camera\.source = 'sim' renders"):
        spec, base = load_cell_file(path)
        build_cell(spec, base).close()


def test_a_cell_whose_scenario_file_is_missing_names_it_once(tmp_path: Path) -> None:
    path = write_cell(tmp_path, {'scenario = "a4.toml"': 'scenario = "nonexistent.toml"'})
    with pytest.raises(InputError) as info:
        spec, base = load_cell_file(path)
        build_cell(spec, base).close()
    assert str(info.value).count("scenario = 'nonexistent.toml'") == 1, info.value  # the prefix came twice


def test_sigterm_ends_servo_with_exit_143(tmp_path: Path) -> None:
    # servo caught SIGTERM as Ctrl-C: "interrupted by Ctrl-C" and exit 130, where every command exits 143
    import signal
    import subprocess
    import sys

    path = write_cell(tmp_path)
    a4 = tmp_path / "a4.toml"
    a4.write_text(a4.read_text().replace("tolerance_mm = 0.5", "tolerance_mm = 1e-9", 1))  # never converges
    cmd = [sys.executable, "-m", "shapeservo", "servo", str(path), "--out", str(tmp_path / "out"), "-q"]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(5.0)  # the cell is built and the loop runs (5 Hz)
    assert child.poll() is None
    child.send_signal(signal.SIGTERM)
    _, err = child.communicate(timeout=60)
    assert child.returncode == 143, err
    assert err.strip().splitlines()[-1] == "shapeservo: terminated (SIGTERM)", err
    result = json.loads((tmp_path / "out" / "result.json").read_text())  # servo keeps a stopped run's outputs
    assert result["stopped"] == "interrupted" and result["message"] == "terminated by SIGTERM"


def test_cell_server_checks_log_every_before_it_serves(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["cell-server", "a4-sheet", "--keys", str(make_keys(tmp_path / "keys")), "--bind", "tcp://127.0.0.1:0"]
    assert main([*argv, "--log-every", "-1", "--seconds", "1"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == "shapeservo: error: --log-every = -1 is out of range: >= 0\n"  # after "serving arms"


def test_servo_set_changes_a_scenario_key_and_result_json_records_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # servo had no --set: a key of the cell's scenario took an edited copy of the scenario file
    path, out = write_cell(tmp_path), tmp_path / "run"
    argv = ["servo", str(path), "--out", str(out), "--dry-run", "--iterations", "2", "-q"]
    assert main([*argv, "--set", 'control.method="fsi"']) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["overrides"] == {"control.method": "fsi"}
    assert result["excursions"] is None  # the predictive controller (the scenario's) plans excursions; FSI none


@pytest.mark.parametrize(
    ("assignment", "message"),
    [
        ("control.nope=1", r"--set control\.nope: unknown scenario key; valid keys: arms, camera\.K, "),
        ("seed=3", r"--set seed: a cell's run takes the cell file's seed"),
        ("control.lam=0.2,0.3", r"--set control\.lam: one value per key in servo"),
        ("control.lam=7", r"--set control\.lam=7: "),
    ],
)
def test_servo_refuses_a_bad_set_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], assignment: str, message: str
) -> None:
    path, out = write_cell(tmp_path), tmp_path / "run"
    assert main(["servo", str(path), "--out", str(out), "--dry-run", "--set", assignment]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0]), err
    assert not out.exists()
