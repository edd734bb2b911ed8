"""The ``shapeservo`` command line, run as ``python -m shapeservo`` in a subprocess."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapeservo
from shapeservo import Camera, evaluation
from shapeservo import synthetic as syn
from shapeservo.cli import main

K_KINECT = np.array([[528.0144, 0.0, 320.0], [0.0, 528.0144, 240.0], [0.0, 0.0, 1.0]])
CURVATURES = (0.0, 4.0, -5.0, 6.0, -3.0)  # frame 0 is the flat template


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "shapeservo", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def check_report_schema(report: dict, n_frames: int) -> None:
    """The JSON written by --out: frames[frame, rmse_mm, iterations, ms], mean_rmse_mm, median_ms."""
    assert set(report) >= {"frames", "mean_rmse_mm", "median_ms"}
    assert isinstance(report["frames"], list) and len(report["frames"]) == n_frames
    for row in report["frames"]:
        # eval-sft adds pbd_rmse_mm, refined and refine_reason (tests/test_kinect.py checks them)
        assert {"frame", "rmse_mm", "iterations", "ms"} <= set(row)
        assert isinstance(row["frame"], int) and isinstance(row["iterations"], int)
        assert isinstance(row["rmse_mm"], float) and np.isfinite(row["rmse_mm"]) and row["rmse_mm"] >= 0
        assert isinstance(row["ms"], float) and np.isfinite(row["ms"]) and row["ms"] >= 0
        assert row["iterations"] >= 1
    rmses = [r["rmse_mm"] for r in report["frames"]]
    assert report["mean_rmse_mm"] == pytest.approx(float(np.mean(rmses)))
    assert report["median_ms"] == pytest.approx(float(np.median([r["ms"] for r in report["frames"]])))


@pytest.fixture(scope="module")
def synthetic_npz(tmp_path_factory) -> tuple[Path, np.ndarray]:
    """A small dataset in the Kinect-paper layout, from exact cylinder bends of a scattered sheet."""
    rng = np.random.default_rng(8)
    grid = syn.a4_sheet(rows=7, cols=9).rest
    rest = grid + np.column_stack([rng.uniform(-0.004, 0.004, (len(grid), 2)), np.zeros(len(grid))])
    shapes = np.stack([syn.cylinder_bend(rest, k, depth=0.55) for k in CURVATURES])  # (F, N, 3) m
    camera = Camera(K_KINECT)
    pixels = np.stack([camera.project(s) for s in shapes])  # (F, N, 2)
    vis = np.ones((len(shapes), len(rest)), dtype=bool)
    vis[2, rng.choice(len(rest), 15, replace=False)] = False  # some particles unseen in frame 2
    pixels[2][~vis[2]] = -1e4  # where they are does not matter
    path = tmp_path_factory.mktemp("data") / "synthetic_paper.npz"
    np.savez(
        path,
        P_gt=np.transpose(shapes, (0, 2, 1)) * 1e3,
        q_px=np.transpose(pixels, (0, 2, 1)),
        vis=vis,
        K=K_KINECT,
        units=np.array("mm"),
        template_frame=np.array(0),
    )
    return path, shapes


def test_version() -> None:
    out = run_cli("--version")
    assert out.returncode == 0
    assert out.stdout.strip() == f"shapeservo {shapeservo.__version__}"
    assert re.fullmatch(r"\d+\.\d+\.\d+.*", shapeservo.__version__)


def test_help_lists_the_commands() -> None:
    out = run_cli("--help")
    assert out.returncode == 0
    assert "eval-sft" in out.stdout and "demo" in out.stdout
    sub = run_cli("eval-sft", "--help")
    assert sub.returncode == 0 and "--out" in sub.stdout and "--beta" in sub.stdout


def test_no_command_is_a_usage_error() -> None:
    out = run_cli()
    assert out.returncode == 2
    assert out.stderr == "shapeservo: error: the following arguments are required: COMMAND (see: shapeservo --help)\n"


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["simulate"], "shapeservo simulate: error: the following arguments are required: scenario"),
        (
            ["simulate", "a4-sheet", "--seed", "x"],
            "shapeservo simulate: error: argument --seed: invalid int value: 'x'",
        ),
        (["nosuch"], "shapeservo: error: argument COMMAND: invalid choice: 'nosuch' (choose from 'simulate', "),
        (["track", "--no-such-option"], "shapeservo track: error: "),
    ],
)
def test_a_usage_error_is_one_line(argv: list[str], line: str, capsys: pytest.CaptureFixture[str]) -> None:
    # argparse printed its whole usage block first (7 lines for simulate); every other error is one line
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(line) and err.rstrip().endswith("--help)"), err


def test_demo_prints_accuracy_and_speed(tmp_path) -> None:
    out_json = tmp_path / "demo.json"
    out = run_cli("demo", "--frames", "20", "--out", str(out_json))
    assert out.returncode == 0, out.stderr
    m = re.search(r"RMSE mean ([\d.]+) mm, max ([\d.]+) mm; median ([\d.]+) ms", out.stdout)
    assert m, out.stdout
    mean_mm, max_mm, median_ms = (float(v) for v in m.groups())
    assert 0 < mean_mm <= max_mm <= 5.0
    assert 0 < median_ms < 1000
    report = json.loads(out_json.read_text())
    check_report_schema(report, 20)
    assert report["mean_rmse_mm"] == pytest.approx(mean_mm, abs=1e-3)
    assert max(r["rmse_mm"] for r in report["frames"]) == pytest.approx(max_mm, abs=1e-3)


def test_demo_verbose_prints_every_frame() -> None:
    out = run_cli("demo", "--frames", "5", "--verbose")
    assert out.returncode == 0, out.stderr
    rows = [line for line in out.stdout.splitlines() if re.match(r"^\s*\d+\s+[\d.]+\s+\d+\s+[\d.]+$", line)]
    assert [int(r.split()[0]) for r in rows] == list(range(5))


def test_eval_sft_on_a_synthetic_dataset(tmp_path, synthetic_npz) -> None:
    path, _ = synthetic_npz
    out_json = tmp_path / "sft.json"
    out = run_cli("eval-sft", str(path), "--out", str(out_json))
    assert out.returncode == 0, out.stderr
    assert "mean RMSE" in out.stdout and f"wrote {out_json}" in out.stdout
    report = json.loads(out_json.read_text())
    check_report_schema(report, len(CURVATURES) - 1)
    assert [r["frame"] for r in report["frames"]] == list(range(1, len(CURVATURES)))
    assert report["mean_rmse_mm"] <= 2.0
    assert max(r["rmse_mm"] for r in report["frames"]) <= 3.0
    # the same numbers as the library call (timings aside)
    lib = evaluation.eval_sft(path, bending=float(_default_beta()))
    np.testing.assert_allclose([f.rmse_mm for f in lib.frames], [r["rmse_mm"] for r in report["frames"]], rtol=1e-9)


def _default_beta() -> float:
    from shapeservo.cli import build_parser

    return build_parser().parse_args(["eval-sft", "x"]).beta


def test_eval_sft_units(tmp_path, synthetic_npz) -> None:
    """The same dataset stored in metres reports the same errors in millimetres."""
    path, _ = synthetic_npz
    with np.load(path) as data:
        fields = dict(data)
    in_mm = evaluation.eval_sft(path)
    metres = tmp_path / "metres.npz"
    np.savez(metres, **{**fields, "P_gt": fields["P_gt"] * 1e-3, "units": np.array("m")})
    in_m = evaluation.eval_sft(metres)
    np.testing.assert_allclose([f.rmse_mm for f in in_m.frames], [f.rmse_mm for f in in_mm.frames], rtol=1e-6)
    assert in_mm.mean_rmse_mm > 0.05  # millimetres, not metres: noiseless inference is not exact


def test_eval_sft_missing_file_fails_cleanly(tmp_path) -> None:
    missing = tmp_path / "does_not_exist.npz"
    out = run_cli("eval-sft", str(missing))
    assert out.returncode != 0
    assert "cannot read dataset" in out.stderr and str(missing) in out.stderr
    assert "Traceback" not in out.stderr
    assert out.stdout == ""


def test_bad_input_prints_one_line_and_nothing_else(tmp_path) -> None:
    """No description of a run that will not happen, no OpenCV log line beside the package's message."""
    demo = run_cli("demo", "--frames", "-1")
    assert demo.returncode == 2 and demo.stdout == ""
    assert demo.stderr.strip().splitlines() == ["shapeservo: error: frames = -1 is out of range: >= 1 and <= 1000000"]
    missing = tmp_path / "view.png"
    args = ("--board", "chessboard", "--cols", "10", "--rows", "7", "--square", "0.025", "--out", str(tmp_path / "c"))
    cal = run_cli("calibrate", str(missing), *args)
    assert cal.returncode == 2 and cal.stdout == ""
    assert cal.stderr.strip().splitlines() == [
        f"shapeservo: error: cannot read image {missing}: it does not exist or is not a file"
    ]


def test_a_camera_that_does_not_open_gets_one_line(tmp_path) -> None:
    """Neither the start message nor OpenCV's own warnings (``OPENCV_LOG_LEVEL`` is set to ERROR) beside it."""
    sheet = tmp_path / "sheet"
    assert (
        run_cli(
            "make-template", "--rows", "4", "--cols", "5", "--width", "0.2", "--height", "0.14", "--out", str(sheet)
        ).returncode
        == 0
    )
    camera = tmp_path / "camera.yaml"
    camera.write_text("image_width: 640\nimage_height: 480\ncamera_matrix: [[600, 0, 320], [0, 600, 240], [0, 0, 1]]\n")
    args = ("--template", f"{sheet}.npz", "--camera", str(camera), "--out", str(tmp_path / "o.npz"))
    out = run_cli("track", "99", *args)
    assert out.returncode == 2 and out.stdout == "", out.stdout
    assert out.stderr.strip().splitlines() == ["shapeservo: error: cannot open camera 99"]
    assert not (tmp_path / "o.npz").exists()


def test_a_file_that_is_not_a_video_gets_one_line(tmp_path) -> None:
    """Without FFmpeg's own complaint ("moov atom not found") beside it (``OPENCV_FFMPEG_LOGLEVEL``)."""
    sheet = tmp_path / "sheet"
    make = ("make-template", "--rows", "4", "--cols", "5", "--width", "0.2", "--height", "0.14", "--out", str(sheet))
    assert run_cli(*make).returncode == 0
    camera = tmp_path / "camera.yaml"
    camera.write_text("image_width: 640\nimage_height: 480\ncamera_matrix: [[600, 0, 320], [0, 600, 240], [0, 0, 1]]\n")
    video = tmp_path / "clip.mp4"
    video.write_text("not a video\n")
    args = ("--template", f"{sheet}.npz", "--camera", str(camera), "--out", str(tmp_path / "o.npz"))
    out = run_cli("track", str(video), *args)
    assert out.returncode == 2 and out.stdout == "", out.stdout
    assert out.stderr.strip().splitlines() == [
        f"shapeservo: error: cannot open video {video} (not a video file, or no codec)"
    ]


def test_an_incomplete_cell_file_lists_every_missing_key(tmp_path) -> None:
    cell = tmp_path / "cell.toml"
    cell.write_text("loop_rate_hz = 10.0\n")
    out = run_cli("servo", str(cell), "--out", str(tmp_path / "run"))
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        f"shapeservo: error: cell file {cell}: missing keys name, scenario, camera, links, safety"
    ]


def test_eval_sft_bad_beta_fails_cleanly(synthetic_npz) -> None:
    path, _ = synthetic_npz
    out = run_cli("eval-sft", str(path), "--beta", "1.5")
    assert out.returncode != 0
    assert "bending" in out.stderr and "Traceback" not in out.stderr


def test_the_program_skips_the_teardown_but_not_the_exit_handlers(tmp_path) -> None:
    """``console`` ends with ``os._exit``: the exit code, the atexit handlers and the flushed output stay."""
    script = (
        "import atexit, sys\n"
        "from shapeservo.cli import console\n"
        "atexit.register(print, 'atexit handler ran')\n"
        "print('buffered', end='')\n"
        f"sys.argv = ['shapeservo', 'sweep', 'a4-sheet', '--seeds', '5-2', '--out', {str(tmp_path / 's')!r}]\n"
        "console()\n"
        "print('not reached')\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert done.stdout == "bufferedatexit handler ran\n"
    assert "shapeservo: error: --seeds '5-2'" in done.stderr
    assert not (tmp_path / "s").exists()


def test_an_output_closed_by_its_reader_ends_quietly() -> None:
    # `shapeservo demo -v | head -1` printed a BrokenPipeError traceback
    cmd = [sys.executable, "-m", "shapeservo", "demo", "-v", "--frames", "3000"]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        assert proc.stdout is not None and proc.stderr is not None
        assert proc.stdout.readline().startswith("Tracked an A4 sheet")
        proc.stdout.close()  # as `head -1` does
        err = proc.stderr.read()
        assert proc.wait(timeout=120) == 141
    assert err == ""


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="/dev/full is Linux's")
def test_a_full_standard_output_is_one_line() -> None:
    # `shapeservo demo -v > file` on a full disk printed an OSError traceback
    with open("/dev/full", "w") as full:
        done = subprocess.run(
            [sys.executable, "-m", "shapeservo", "demo", "-v", "--frames", "500"],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
            check=False,
        )
    assert done.returncode == 1
    assert done.stderr == "shapeservo: error: cannot write the standard output: No space left on device\n"


@pytest.mark.parametrize(
    "redirect",
    [
        "2>/dev/full",  # the progress bar's first write raised: the run stopped and its outputs were removed
        "2>&-",  # a closed standard error: the same
        ">&-",  # a closed standard output: the run was written, then the exit was a traceback
    ],
)
def test_a_run_survives_a_standard_stream_it_cannot_write(tmp_path, redirect: str) -> None:
    out = tmp_path / "run"
    command = f"{shlex.quote(sys.executable)} -m shapeservo simulate a4-sheet --set iterations=3 --out {out} {redirect}"
    done = subprocess.run(["bash", "-c", command], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 1, done  # 3 iterations do not converge
    assert sorted(p.name for p in out.iterdir()) == ["errors.png", "result.json", "shapes.png", "trajectory.npz"]
    assert "Traceback" not in done.stderr + done.stdout


def test_a_relative_out_in_a_deleted_current_folder_is_one_line(tmp_path) -> None:
    # os.getcwd() raised FileNotFoundError: a traceback
    gone = tmp_path / "gone"
    gone.mkdir()
    py = shlex.quote(sys.executable)
    command = f"cd {gone} && rmdir {gone} && {py} -m shapeservo simulate a4-sheet --iterations 2 --out rel -q"
    done = subprocess.run(["bash", "-c", command], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2
    message = "cannot write rel: the current folder no longer exists (give an absolute path)"
    assert done.stderr == f"shapeservo: error: {message}\n"


def test_running_out_of_file_descriptors_is_one_line(tmp_path) -> None:
    # a sweep under `ulimit -n 16` failed with an OSError traceback from the pool's pipes, and where a first
    # worker had started before the second's pipe failed, the process then waited for it forever at exit
    py = shlex.quote(sys.executable)
    command = f"ulimit -n 16; {py} -m shapeservo sweep a4-sheet --seeds 0-10 --out {tmp_path / 's'} --workers 2 -q"
    done = subprocess.run(["bash", "-c", command], capture_output=True, text=True, timeout=120, check=False)
    if done.returncode == 0:  # a system whose interpreter needs fewer descriptors: the sweep simply ran
        assert (tmp_path / "s" / "summary.json").is_file()
    else:
        assert done.returncode == 1
        assert done.stderr == "shapeservo: error: Too many open files: raise the limit (ulimit -n)\n"


@pytest.mark.parametrize(
    ("command", "message"),
    [
        ("simulate a4-sheet --fps 5", "--fps 5.0 sets the frame rate of a video or recording; none is asked for"),
        ("calibrate v.png --marker 0.01 --out c.yaml", "--marker: for --board charuco only"),
        (
            "calibrate-handeye views --poses p.json --camera c.yaml --board chessboard --dict DICT_5X5_50 --out h.json",
            "--dict: for --board charuco only",
        ),
        (
            "track video.mp4 --template s.npz --camera c.yaml --out o.npz --redetect-every 5",
            "--redetect-every is for --matcher klt",
        ),
        ("view run.rrd --port 9000", "--port: for --web only"),
        (
            "sweep a4-sheet --seeds 0-1 --out study --ray 127.0.0.1:6379 --workers 4",
            "workers = 4 with the Ray cluster at 127.0.0.1:6379: a cluster has its own CPUs",
        ),
    ],
)
def test_an_option_that_would_change_nothing_is_refused(
    command: str, message: str, tmp_path, monkeypatch, capsys
) -> None:
    """Nothing is silently ignored: an option meant for another mode names the mode it is for."""
    monkeypatch.chdir(tmp_path)
    assert main(command.split()) == 2
    assert capsys.readouterr().err.strip().startswith(f"shapeservo: error: {message}")
    assert list(tmp_path.iterdir()) == []  # refused before anything is read or written
