"""Recordings (.rrd read back with Rerun's own reader), videos (read back by OpenCV) and their bad input."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from shapeservo.cli import main

ITERS = 6
ARM_JOINTS = [f"world/arms/{arm}/joints/lwr_joint_{j}" for arm in ("left", "right") for j in range(1, 8)]
PER_ITERATION = [
    "world/camera/true",
    "world/camera/tracked",
    "world/camera/predicted",
    "world/camera/image/detected",
    "world/camera/image/tracked",
    "world/camera/grippers/left",
    "world/camera/grippers/right",
    *ARM_JOINTS,
    "errors/servo_max_mm",
    "errors/tracking_max_mm",
    "perception/matches",
    *(f"timing/{n}_ms" for n in ("tracking", "control", "ik", "world", "loop")),
    "control/snapped",
]
STATIC = [
    "world",
    "world/camera",
    "world/camera/image",
    "world/camera/desired",
    "world/camera/desired_inferred",
    "world/arms/left/base",
    "world/arms/left/kuka_lwr4",
    "world/camera/grippers/left/patch",
]


def _simulate(tmp_path: Path, *extra: str) -> tuple[int, dict]:
    out = tmp_path / "run"
    code = main(["simulate", "a4-sheet", "--iterations", str(ITERS), "--out", str(out), "-q", *extra])
    return code, json.loads((out / "result.json").read_text())


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    tmp = tmp_path_factory.mktemp("rec")
    code, result = _simulate(tmp, "--record", str(tmp / "run.rrd"), "--video", str(tmp / "run.mp4"), "--fps", "12")
    assert code == 1  # 6 iterations do not converge: the exit code says so
    return tmp, result


def _chunks(path: Path) -> tuple[dict[str, int], set[str], dict[str, list]]:
    from rerun.chunk import RrdReader

    rows: dict[str, int] = defaultdict(int)
    static: set[str] = set()
    servo: dict[str, list] = defaultdict(list)
    for c in RrdReader(path).stream().to_chunks():
        entity = c.entity_path.lstrip("/")
        if c.is_static:
            static.add(entity)
            continue
        if "iteration" in c.timeline_names or "frame" in c.timeline_names:
            rows[entity] += c.num_rows
            batch = c.to_record_batch()
            if "Scalars:scalars" in batch.schema.names:
                servo[entity] += [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
                index = "iteration" if "iteration" in c.timeline_names else "frame"
                servo[entity + "#it"] += batch.column(index).to_pylist()
    return rows, static, servo


def test_recording_has_every_entity_once_per_iteration(recorded: tuple[Path, dict]) -> None:
    tmp, result = recorded
    rows, static, scalars = _chunks(tmp / "run.rrd")
    assert result["iterations"] == ITERS
    for entity in PER_ITERATION:
        assert rows.get(entity) == ITERS, f"{entity}: {rows.get(entity)} rows, expected {ITERS}"
    for entity in STATIC:
        assert entity in static, f"{entity} is not in the recording"
    # the recorded numbers are the run's numbers, in iteration order
    order = np.argsort(scalars["errors/servo_max_mm#it"])
    assert np.array(scalars["errors/servo_max_mm#it"])[order].tolist() == list(range(ITERS))
    np.testing.assert_allclose(np.array(scalars["errors/servo_max_mm"])[order], result["max_servo_error_mm"])
    np.testing.assert_allclose(np.array(scalars["errors/tracking_max_mm"])[order], result["max_tracking_error_mm"])
    assert not list(tmp.glob(".run.rrd.tmp-*")), "the temporary recording was left behind"


def test_video_has_one_frame_per_iteration_at_the_stated_rate(recorded: tuple[Path, dict]) -> None:
    tmp, _ = recorded
    cap = cv2.VideoCapture(str(tmp / "run.mp4"))
    assert cap.isOpened()
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(12.0)
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    assert len(frames) == ITERS
    assert frames[0].shape == (480, 1280, 3)  # camera view | 3D view, 640 x 480 each
    # the tracked mesh (orange, BGR 0,140,255) is drawn in the camera view of every frame
    for f in frames:
        left = f[:, :640].astype(int)
        orange = (abs(left[..., 2] - 255) < 60) & (abs(left[..., 1] - 140) < 60) & (left[..., 0] < 80)
        assert orange.sum() > 500
    # the frames change: the sheet moves and the counter advances
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 0.5


def test_unwritable_outputs_are_refused_before_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    for option, name in (("--record", "run.rrd"), ("--video", "run.mp4")):
        out = tmp_path / f"out{option}"
        code = main(["simulate", "a4-sheet", "--iterations", "2", "--out", str(out), "-q", option, str(blocker / name)])
        assert code == 2
        assert "not a writable folder" in capsys.readouterr().err
        assert not out.exists(), "the run started before the output path was checked"
    existing = tmp_path / "old.rrd"
    existing.write_bytes(b"keep")
    code = main(
        ["simulate", "a4-sheet", "--iterations", "2", "--out", str(tmp_path / "o"), "-q", "--record", str(existing)]
    )
    assert code == 2
    assert "--overwrite" in capsys.readouterr().err
    assert existing.read_bytes() == b"keep"


def test_a_recording_that_does_not_read_back_is_an_output_error(recorded: tuple[Path, dict], tmp_path: Path) -> None:
    """Rerun's file sink logs a failed write (a full disk) and raises nothing: the file is read back first."""
    from shapeservo.errors import OutputError
    from shapeservo.viz.rerun_recorder import RerunRecorder

    good = (recorded[0] / "run.rrd").read_bytes()
    tmp, final = tmp_path / ".x.rrd.tmp-1", tmp_path / "x.rrd"
    tmp.write_bytes(good[: len(good) // 2])
    with pytest.raises(OutputError, match=r"cannot write recording .*x\.rrd: the file written is truncated"):
        RerunRecorder._check_written(tmp, final)
    assert list(tmp_path.iterdir()) == []
    tmp.write_bytes(good)
    RerunRecorder._check_written(tmp, final)  # a whole recording passes
    assert tmp.is_file()


def test_a_video_whose_frames_were_lost_is_an_output_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """OpenCV's writer reports no failed write (a full disk): the video is read back before it is published."""
    real = cv2.VideoWriter

    class Lossy:  # loses every other frame, as a writer on a full disk does all of them
        fourcc = staticmethod(cv2.VideoWriter_fourcc)

        def __init__(self, *args: object) -> None:
            self._writer, self._n = real(*args), 0

        def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
            return bool(self._writer.isOpened())

        def write(self, image: np.ndarray) -> None:
            if self._n % 2 == 0:
                self._writer.write(image)
            self._n += 1

        def release(self) -> None:
            self._writer.release()

    monkeypatch.setattr(cv2, "VideoWriter", Lossy)
    video = tmp_path / "run.mp4"
    argv = ["simulate", "a4-sheet", "--iterations", "4", "--out", str(tmp_path / "o"), "-q", "--video", str(video)]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1, err
    assert f"cannot write video {video}: 2 of its 4 frames read back" in err, err
    assert not video.exists() and not list(tmp_path.glob(".run.tmp-*"))


@pytest.mark.parametrize("command", ["simulate", "track"])
def test_an_interrupted_run_publishes_no_recording_or_video(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sheet, spec, camera, renderer
) -> None:
    """Ctrl-C in the third frame: the recording and the video go with the run's other outputs (none were
    published: recorder.close renamed them into place while the interrupt unwound)."""
    from shapeservo.viz.video import VideoRecorder

    real = VideoRecorder.record

    def record(self: VideoRecorder, frame: object) -> None:
        if self._frames == 2:
            raise KeyboardInterrupt
        real(self, frame)  # type: ignore[arg-type]

    monkeypatch.setattr(VideoRecorder, "record", record)
    rec, video = tmp_path / "out" / "run.rrd", tmp_path / "out" / "run.mp4"
    if command == "simulate":
        argv = ["simulate", "a4-sheet", "--iterations", "6", "--out", str(tmp_path / "out" / "run"), "-q"]
        argv += ["--record", str(rec), "--video", str(video)]
    else:
        argv = [*_track_argv(tmp_path, sheet, spec, camera, renderer), "--record", str(rec), "--overlay", str(video)]
    assert main(argv) == 130
    assert list((tmp_path / "out").iterdir()) == [], "nothing published, no temporary left"


def test_connect_to_no_viewer_is_refused_before_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:  # a port nothing listens at
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "o"
    code = main(["simulate", "a4-sheet", "--out", str(out), "-q", "--connect", f"rerun+http://127.0.0.1:{port}/proxy"])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1, err
    assert f"no Rerun viewer answers at 127.0.0.1:{port}" in err
    assert not out.exists()


def test_record_without_rerun_names_the_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun now raises ImportError
    code = main(["simulate", "a4-sheet", "--iterations", "2", "--out", str(tmp_path / "o"), "-q", "--record", "x.rrd"])
    assert code == 2
    assert 'pip install "shapeservo[viz]"' in capsys.readouterr().err


def test_view_refuses_what_is_not_a_complete_recording(
    recorded: tuple[Path, dict], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = (recorded[0] / "run.rrd").read_bytes()
    cases = {
        "text.rrd": (b"not a recording\n", "is not a Rerun recording"),
        "truncated.rrd": (good[: len(good) // 2], "is truncated"),
    }
    for name, (data, message) in cases.items():
        (tmp_path / name).write_bytes(data)
        assert main(["view", str(tmp_path / name), "--web"]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert main(["view", str(tmp_path / "missing.rrd")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_view_web_on_a_port_in_use_suggests_another(
    recorded: tuple[Path, dict], capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        assert main(["view", str(recorded[0] / "run.rrd"), "--web", "--port", str(busy)]) == 2
    err = capsys.readouterr().err
    assert f"--port = {busy} is in use on 127.0.0.1; try --port " in err
    suggested = int(err.rsplit("--port ", 1)[1].split()[0])
    assert suggested > busy


def _track_argv(tmp_path: Path, sheet, spec, camera, renderer, frames: int = 12) -> list[str]:
    """`shapeservo track` of a 20 fps video of the sheet bending, written in tmp_path (--out in tmp_path/out)."""
    from shapeservo import synthetic as syn
    from shapeservo.printable import save_marker_template

    video = tmp_path / "source.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"mp4v"), 20.0, camera.size)
    for k in np.linspace(0.0, 4.0, frames):
        img = renderer.render(syn.cylinder_bend(sheet.rest, k, depth=0.5))
        writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    writer.release()
    save_marker_template(tmp_path / "sheet.npz", sheet, spec)
    camera.save(tmp_path / "camera.yaml")
    args = ["--template", str(tmp_path / "sheet.npz"), "--camera", str(tmp_path / "camera.yaml")]
    return ["track", str(video), *args, "--out", str(tmp_path / "out" / "shapes.npz"), "-q"]


def test_track_overlay_and_recording_at_the_source_frame_rate(tmp_path: Path, sheet, spec, camera, renderer) -> None:
    frames = 12
    overlay, rrd = tmp_path / "overlay.mp4", tmp_path / "track.rrd"
    argv = _track_argv(tmp_path, sheet, spec, camera, renderer, frames)
    assert main([*argv, "--overlay", str(overlay), "--record", str(rrd)]) == 0
    cap = cv2.VideoCapture(str(overlay))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(20.0)  # the source's rate, not a fixed 30
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == frames
    assert int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == 2 * camera.size[0]
    rows, static, scalars = _chunks(rrd)
    for entity in ("world/camera/image", "world/camera/tracked", "world/camera/image/detected", "tracking/matches"):
        assert rows.get(entity) == frames, f"{entity}: {rows.get(entity)}"
    assert min(scalars["tracking/matches"]) >= 60  # the markers were matched in every frame
    assert "world/camera/image" in static  # the pinhole


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


# the server is stopped by a signal, so its --save file has no footer; Rerun's reader then says so and scans it
@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_connect_streams_the_run_to_a_running_viewer(tmp_path: Path) -> None:
    import signal
    import subprocess
    import time

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    got = tmp_path / "received.rrd"
    # a Rerun gRPC server that saves what it receives: a stand-in for a viewer on another machine
    cmd = [sys.executable, "-m", "rerun", "--bind", "127.0.0.1", "--port", str(port), "--save", str(got)]
    server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while not _listening(port):
            assert time.monotonic() < deadline and server.poll() is None, "the Rerun server did not start"
            time.sleep(0.2)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        code, _ = _simulate(tmp_path, "--connect", url)
        assert code == 1
        time.sleep(1.0)
    finally:  # the launcher and the server binary it starts, together
        os.killpg(server.pid, signal.SIGINT)
        server.wait(timeout=20)
        time.sleep(0.5)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(server.pid, signal.SIGKILL)
    rows, _, _ = _chunks(got)
    for entity in ("world/camera/tracked", "errors/servo_max_mm", *ARM_JOINTS[:2]):
        assert rows.get(entity) == ITERS, f"{entity}: {rows.get(entity)}"


def test_gripper_poses_are_recorded_unchanged(recorded: tuple[Path, dict]) -> None:
    """The Transform3D rows of a gripper are the arm's FK (rotation not transposed by the flat 3x3 layout)."""
    from rerun.chunk import RrdReader

    tmp, _ = recorded
    traj = np.load(tmp / "run" / "trajectory.npz")
    from shapeservo.scenario import load_scenario
    from shapeservo.sim.setup import build_setup

    st = build_setup(load_scenario("a4-sheet"))
    q_left = traj["q"][:ITERS, : st.arms[0].nq]  # the angles each step was tracked with
    for c in RrdReader(tmp / "run.rrd").stream().to_chunks():
        if c.entity_path == "/world/camera/grippers/left" and not c.is_static:
            batch = c.to_record_batch()
            its = batch.column("iteration").to_pylist()
            mats = batch.column("Transform3D:mat3x3").to_pylist()
            trans = batch.column("Transform3D:translation").to_pylist()
            for k, m, t in zip(its, mats, trans, strict=True):
                pose = st.arms[0].fk(q_left[k])
                np.testing.assert_allclose(np.array(m[0]).reshape(3, 3).T, pose[:3, :3], atol=1e-6)  # column-major
                np.testing.assert_allclose(t[0], pose[:3, 3], atol=1e-6)


def test_view_without_a_display_says_so_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "run"
    assert main(["simulate", "a4-sheet", "--iterations", "2", "--out", str(out), "-q", "--view"]) == 1
    err = capsys.readouterr().err
    assert "needs a display" in err and "shapeservo view FILE.rrd --web" in err and err.count("\n") == 1, err
    assert not out.exists()


def test_view_of_a_recording_without_a_display_says_so_in_one_line(
    recorded: tuple[Path, dict], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)  # the viewer printed 4 log lines and a winit error
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(recorded[0] / "run.rrd")]) == 1
    err = capsys.readouterr().err
    assert "needs a display" in err and "--web" in err and err.count("\n") == 1, err


def test_images_mode_records_the_rendered_camera_image(tmp_path: Path) -> None:
    rrd = tmp_path / "img.rrd"
    _, result = _simulate(tmp_path, "--perception", "images", "--record", str(rrd))
    assert result["iterations"] == ITERS
    rows, _, scalars = _chunks(rrd)
    assert rows.get("world/camera/image") == ITERS  # one JPEG of the rendered view per iteration
    assert rows.get("perception/detected_markers") == ITERS
    order = np.argsort(scalars["perception/detected_markers#it"])
    assert np.array(scalars["perception/detected_markers"])[order].tolist() == result["detected_per_iteration"]


@pytest.mark.parametrize("robot", ["kuka_lwr", "panda"])
def test_joint_transforms_match_rerun_urdf(robot: str) -> None:
    """The recorder's vectorised joint transforms equal rerun.urdf's own, per joint and angle."""
    from rerun.urdf import UrdfTree
    from shapeservo.viz.joints import JointColumns
    from shapeservo.viz.scene import arm_urdf

    tree = UrdfTree.from_file_path(arm_urdf(robot), "arm", frame_prefix="a/")
    angles = np.random.default_rng(3).uniform(-2.5, 2.5, 9)
    revolute = [j for j in tree.joints() if j.joint_type == "revolute"]
    assert len(revolute) == 7
    for joint in revolute:
        ours = JointColumns(joint, "a/")
        translation, quaternion = ours.transforms(angles)
        for k, angle in enumerate(angles):
            ref = joint.compute_transform(angle, clamp=False)
            assert ref.parent_frame.as_arrow_array().to_pylist() == [ours.parent_frame]
            assert ref.child_frame.as_arrow_array().to_pylist() == [ours.child_frame]
            np.testing.assert_allclose(translation[k], ref.translation.as_arrow_array().to_pylist()[0], atol=1e-6)
            q_ref = np.array(ref.quaternion.as_arrow_array().to_pylist()[0])
            q = quaternion[k] * np.sign(quaternion[k] @ q_ref)  # q and -q are the same rotation
            np.testing.assert_allclose(q, q_ref, atol=1e-6)


def test_panda_recording_carries_its_meshes(tmp_path: Path) -> None:
    """example-robot-data's package:// meshes are resolved, so the Panda is drawn, not only its frames."""
    from rerun.chunk import RrdReader

    rrd = tmp_path / "panda.rrd"
    out = tmp_path / "run"
    main(["simulate", "panda-sheet", "--iterations", "2", "--out", str(out), "-q", "--record", str(rrd)])
    meshes = {
        c.entity_path
        for c in RrdReader(rrd).stream().to_chunks()
        if c.is_static and "visual_geometries" in c.entity_path and "Asset3D:blob" in c.to_record_batch().schema.names
    }
    links = {p.split("/")[-2] for p in meshes}
    assert {f"panda_link{i}" for i in range(8)} <= links, sorted(links)
