"""Closed-loop shape servoing in simulation: short runs of every built-in scenario, outputs, failures."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from shapeservo.cli import main
from shapeservo.errors import InputError
from shapeservo.scenario import load_scenario
from shapeservo.servo import build_setup, simulate

RESULT_KEYS = {
    "scenario",
    "seed",
    "iterations",
    "converged",
    "final_max_servo_error_mm",
    "final_max_tracking_error_mm",
    "max_servo_error_mm",
    "max_tracking_error_mm",
    "tracking_ms_median",
    "control_ms_median",
    "ik_ms_median",
    "loop_ms_median",
    "tracking_diverged",
    "stopped",
    "message",
}


@pytest.mark.parametrize(
    ("name", "iterations", "bound_mm"),
    [("a4-sheet", 80, 1.0), ("shoe-sole", 40, 10.0), ("panda-sheet", 40, 2.0)],
)
def test_builtin_short_run_servo_error_falls(name: str, iterations: int, bound_mm: float) -> None:
    r = simulate(name, seed=0, iterations=iterations)
    assert r.stopped is None and not r.tracking_diverged
    assert r.initial_max_servo_error_mm > 65.0  # real shape-servoing tasks, not a few-mm pose correction
    assert r.desired_max_inference_error_mm < 10.0  # the desired shape is inferred on the right branch
    # the loop does the work: several iterations far from the goal before it is reached
    assert sum(e > 20.0 for e in r.max_servo_error_mm) >= 3
    assert r.final_max_servo_error_mm < 0.1 * r.initial_max_servo_error_mm
    assert r.converged and r.final_max_servo_error_mm <= bound_mm
    assert len(r.max_servo_error_mm) == r.iterations == len(r.max_tracking_error_mm)
    assert 0.0 < r.final_max_tracking_error_mm < 50.0
    assert r.loop_ms_median < 20.0  # the 2 ms target is checked by benches/bench_loop.py


@pytest.mark.parametrize(("name", "seed"), [("a4-sheet", 0), ("a4-sheet", 7), ("panda-sheet", 0), ("panda-sheet", 7)])
def test_exact_measurements_converge(name: str, seed: int) -> None:
    """A better camera never makes servoing worse: with σ = 0 the predictive controller converges."""
    s = load_scenario(name)
    assert s.control.method == "predictive"
    r = simulate(replace(s, sigma_px=0.0), seed=seed, iterations=80)
    assert r.converged and r.final_max_servo_error_mm <= {"a4-sheet": 1.0, "panda-sheet": 2.0}[name]
    assert r.iterations <= 45  # measured: a4-sheet 37-38, panda-sheet 11


def test_fsi_reproduces_the_paper_behaviour() -> None:
    """Algorithm 2 (method = "fsi") unchanged: it stalls at the flat configuration with exact measurements,
    and pixel noise is what carries it across (measured: seed 0 converges after 52 iterations)."""
    s = load_scenario("a4-sheet")
    fsi = replace(s, control=replace(s.control, method="fsi"))
    stall = simulate(replace(fsi, sigma_px=0.0), seed=0, iterations=60)
    assert not stall.converged and 80.0 < stall.final_max_servo_error_mm < 100.0  # measured: 88.8 mm
    assert max(stall.max_servo_error_mm[-10:]) - min(stall.max_servo_error_mm[-10:]) < 0.5  # a fixed point
    noisy = simulate(fsi, seed=0, iterations=80)
    assert noisy.converged and noisy.final_max_servo_error_mm <= 1.0


def test_cli_writes_every_output(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc = main(["simulate", "shoe-sole", "--seed", "1", "--iterations", "40", "--out", str(out), "-q"])
    assert rc == 0
    d = json.loads((out / "result.json").read_text())
    assert set(d) >= RESULT_KEYS
    assert d["scenario"] == "shoe-sole" and d["seed"] == 1 and d["converged"] is True
    assert len(d["max_servo_error_mm"]) == d["iterations"]
    for f in ("errors.png", "shapes.png"):
        assert (out / f).stat().st_size > 10_000
    tr = np.load(out / "trajectory.npz")
    k = d["iterations"]
    assert tr["true"].shape == (k + 1, 30, 3) and tr["tracked"].shape == (k, 30, 3)
    assert tr["predicted"].shape == (k, 30, 3) and tr["q"].shape == (k + 1, 14)
    err = np.linalg.norm(tr["true"][-1] - tr["desired_true"], axis=1).max() * 1000
    assert err == pytest.approx(d["final_max_servo_error_mm"])


def test_not_converged_exits_non_zero(tmp_path: Path) -> None:
    rc = main(["simulate", "a4-sheet", "--iterations", "3", "--out", str(tmp_path), "-q"])
    assert rc == 1
    d = json.loads((tmp_path / "result.json").read_text())
    assert d["converged"] is False and d["iterations"] == 3 and d["final_max_servo_error_mm"] > 10


def test_diverging_tracker_is_flagged(tmp_path: Path) -> None:
    s = load_scenario("a4-sheet")
    s = replace(s, tracker=replace(s.tracker, divergence_mm=0.5))
    r = simulate(s, iterations=20, out_dir=tmp_path)
    assert r.tracking_diverged and not r.converged
    assert "tracking diverged at iteration 0" in r.message
    assert json.loads((tmp_path / "result.json").read_text())["tracking_diverged"] is True


def test_unreachable_target_stops_naming_the_arm() -> None:
    s = load_scenario("a4-sheet")
    st = build_setup(s)
    right = st.arms[1]
    real_ik = right.ik

    def ik_far(target: np.ndarray, q0: np.ndarray, **kw: object):  # type: ignore[no-untyped-def]
        far = np.array(target, dtype=float)
        far[:3, 3] += 5.0 * np.array([0.0, 0.0, 1.0])  # 5 m away: out of the arm's reach
        return real_ik(far, q0, **kw)

    right.ik = ik_far  # type: ignore[method-assign]
    r = simulate(s, iterations=10, setup=st)
    assert r.stopped == "ik" and not r.converged
    assert "arm 'right' cannot reach its next pose" in r.message


def test_cli_output_folders_are_checked_before_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "full"
    out.mkdir()
    (out / "result.json").write_text("a previous run")
    assert main(["simulate", "shoe-sole", "--iterations", "2", "--out", str(out), "-q"]) == 2
    assert "exists and is not empty; pass --overwrite" in capsys.readouterr().err
    assert (out / "result.json").read_text() == "a previous run"  # nothing touched
    assert main(["simulate", "shoe-sole", "--iterations", "2", "--out", str(out), "--overwrite", "-q"]) == 1
    assert sorted(p.name for p in out.iterdir()) == ["errors.png", "result.json", "shapes.png", "trajectory.npz"]
    (out / "notes.txt").write_text("mine")  # not a file of a run: the folder is no longer just an earlier run
    assert main(["simulate", "shoe-sole", "--iterations", "2", "--out", str(out), "--overwrite", "-q"]) == 2
    assert "holds 'notes.txt', which this command does not write" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine"
    assert main(["simulate", "shoe-sole", "--seed", "-1", "-q"]) == 2
    assert "--seed -1 must be an integer >= 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse refuses a non-integer seed (exit 2)
        main(["simulate", "shoe-sole", "--seed", "1.5", "-q"])


def test_cli_default_folders_differ_per_perception(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    main(["simulate", "shoe-sole", "--iterations", "1", "-q"])
    main(["simulate", "shoe-sole", "--iterations", "1", "--perception", "images", "-q"])
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["shoe-sole-images-seed0", "shoe-sole-seed0"]


def test_cli_set_changes_a_key_as_the_scenario_file_would(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--set noise.sigma_px=0`` runs what a scenario with that value runs, and result.json says what was set."""
    monkeypatch.chdir(tmp_path)
    args = ["simulate", "a4-sheet", "--iterations", "6", "-q"]
    assert main([*args, "--set", "noise.sigma_px=0", "--set", "tracker.damping=0.3"]) == 1
    folder = tmp_path / "runs" / "a4-sheet-noise.sigma_px=0__tracker.damping=0.3-seed0"
    d = json.loads((folder / "result.json").read_text())
    assert d["overrides"] == {"noise.sigma_px": 0, "tracker.damping": 0.3}
    s = load_scenario("a4-sheet")
    same = simulate(replace(s, sigma_px=0.0, tracker=replace(s.tracker, damping=0.3)), iterations=6)
    assert d["max_servo_error_mm"] == same.max_servo_error_mm
    assert d["max_tracking_error_mm"] == same.max_tracking_error_mm
    plain = simulate(s, iterations=6)
    assert plain.overrides == {} and plain.max_tracking_error_mm != same.max_tracking_error_mm


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        (["noise.sigma=0"], "--set noise.sigma: unknown scenario key; valid keys: arms, camera.K"),
        (["noise.sigma_px=-1"], "--set noise.sigma_px=-1: noise.sigma_px = -1 is out of range: must be >= 0.0"),
        (["noise.sigma_px=0,3"], "--set noise.sigma_px: one value per key in simulate (several: shapeservo sweep"),
        (["noise.sigma_px=0", "noise.sigma_px=1"], "--set noise.sigma_px is given 2 times; give it once"),
        (["seed=3"], "--set seed: use --seed"),
        (["noise.sigma_px"], "--set 'noise.sigma_px' must be KEY=VALUE"),
        (["noise.sigma_px=abc"], "--set noise.sigma_px=abc: values must be TOML"),
    ],
)
def test_cli_set_refuses_bad_input_before_the_run(
    sets: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(["simulate", "a4-sheet", *(a for s in sets for a in ("--set", s)), "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"shapeservo: error: {message}"), err
    assert not out.exists()


def test_an_incomplete_scenario_file_lists_every_missing_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "mine.toml"
    path.write_text('[control]\nlam = "abc"\n')
    assert main(["simulate", str(path), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        f"shapeservo: error: scenario {path}: missing keys name, template, camera, noise, arms, initial, desired "
        "(and 1 more); a scenario file has every table: start from a built-in one ("
    ), err
    builtin_dir = Path(err.rsplit("(", 1)[1].rstrip(")"))
    assert (builtin_dir / "a4-sheet.toml").is_file()  # the folder the message names has the built-ins


def test_detection_jitter_without_detections_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The synthetic matches have no detections to jitter: the option is refused, not ignored."""
    out = tmp_path / "run"
    assert main(["simulate", "a4-sheet", "--detection-jitter", "1", "--out", str(out), "-q"]) == 2
    assert capsys.readouterr().err.strip() == (
        "shapeservo: error: --detection-jitter is for --perception images (the synthetic matches take noise.sigma_px)"
    )
    args = ["simulate", "a4-sheet", "--perception", "images", "--detection-jitter", "-1", "--out", str(out), "-q"]
    assert main(args) == 2
    assert "--detection-jitter -1.0 must be a number of pixels >= 0" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(InputError, match="detection_jitter_px is for perception = 'images'"):
        simulate("a4-sheet", iterations=1, detection_jitter_px=0.5)


def test_a_slow_step_before_the_first_iteration_says_what_it_is_doing(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import re
    import time

    from shapeservo.sim import parts

    monkeypatch.setattr(parts, "SLOW_STAGE_S", 0.05)
    with parts.slow_stage(True, "sheet", "relaxing"):
        time.sleep(0.5)
    with parts.slow_stage(True, "sheet", "quick"):
        pass  # over before the notice is due: nothing said
    with parts.slow_stage(False, "sheet", "quiet"):
        time.sleep(0.2)
    with pytest.raises(KeyboardInterrupt), parts.slow_stage(True, "sheet", "stopped"):
        time.sleep(0.3)
        raise KeyboardInterrupt  # said as started, never as done
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "sheet: relaxing ..."
    done = re.fullmatch(r"sheet: relaxing: done in (\d+\.\d) s", err[1])
    assert done is not None and float(done.group(1)) >= 0.5
    assert err[2:] == ["sheet: stopped ..."]


def test_simulate_announces_its_slow_set_up_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    from contextlib import contextmanager

    from shapeservo.sim import run as sim_run

    seen: list[tuple[bool, str, str]] = []

    @contextmanager
    def record(on: bool, name: str, what: str):  # type: ignore[no-untyped-def]
        seen.append((on, name, what))
        yield

    monkeypatch.setattr(sim_run, "slow_stage", record)
    simulate("a4-sheet", iterations=1, progress=True)
    assert seen == [
        (True, "a4-sheet", "relaxing the true initial and desired shapes (the set-up)"),
        (True, "a4-sheet", "preparing the synthetic perception"),
        (True, "a4-sheet", "inferring the desired and the first shape from scratch"),
    ]
