"""A run folder is complete or absent: a crash while writing, or SIGKILL at any moment, never leaves a torn one.

The long version (20 random kills) is ``python scripts/kill_trials.py``.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import shapeservo.plots
from shapeservo.servo import simulate

REPO = Path(__file__).resolve().parents[1]


def _kill_trials():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("kill_trials", REPO / "scripts" / "kill_trials.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_a_crash_while_writing_leaves_no_folder_and_keeps_the_old_one(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run"
    first = simulate("a4-sheet", seed=0, iterations=3, out_dir=out)
    old = json.loads((out / "result.json").read_text())
    assert old["iterations"] == first.iterations

    def crash(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise KeyboardInterrupt  # as a Ctrl-C between two files would

    monkeypatch.setattr(shapeservo.plots, "plot_shapes", crash)
    with pytest.raises(KeyboardInterrupt):
        simulate("a4-sheet", seed=1, iterations=3, out_dir=out, overwrite=True)
    assert json.loads((out / "result.json").read_text()) == old  # seed 0's run, whole, not mixed with seed 1's
    with pytest.raises(KeyboardInterrupt):
        simulate("a4-sheet", seed=1, iterations=3, out_dir=tmp_path / "fresh")
    assert not (tmp_path / "fresh").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary folder left behind


def test_sigkill_leaves_an_absent_or_complete_folder(tmp_path: Path) -> None:
    kt = _kill_trials()
    results = kt.trials("a4-sheet", 2, 7)
    verdicts = [v for _, v in results]
    assert all(v in ("absent", "complete") for v in verdicts), verdicts


def test_the_verdict_sees_a_torn_folder(tmp_path: Path) -> None:
    kt = _kill_trials()
    out = tmp_path / "run"
    simulate("a4-sheet", seed=0, iterations=2, out_dir=out)
    assert kt.verdict(out) == "complete"
    (out / "trajectory.npz").write_bytes(b"")
    assert kt.verdict(out).startswith("TORN")
    (out / "shapes.png").unlink()
    assert "missing shapes.png" in kt.verdict(out)
    assert kt.verdict(tmp_path / "nothing") == "absent"


@pytest.mark.parametrize(("name", "code"), [("SIGTERM", 143), ("SIGHUP", 129), ("SIGHUP under nohup", 143)])
def test_sigterm_and_sighup_end_a_command_as_ctrl_c_does(tmp_path: Path, name: str, code: int) -> None:
    # SIGTERM (a batch scheduler's time limit, `timeout`) and SIGHUP (the terminal closed) ended the
    # process at once and left the hidden temporaries of the run folder and the recording beside them;
    # under nohup (SIGHUP ignored) the run goes on until SIGTERM ends it
    import signal
    import subprocess
    import time

    rec = tmp_path / "out" / "run.rrd"
    cmd = [sys.executable, "-m", "shapeservo", "simulate", "a4-sheet", "--iterations", "100000"]
    cmd += ["--set", "tolerance_mm=1e-9", "--out", str(tmp_path / "out" / "run"), "--record", str(rec), "-q"]
    nohup = name.endswith("nohup")
    hup = signal.SIG_IGN if nohup else signal.SIG_DFL  # as a terminal's session has it (pytest may run under nohup)
    child = subprocess.Popen(
        cmd, stderr=subprocess.PIPE, text=True, preexec_fn=lambda: signal.signal(signal.SIGHUP, hup)
    )
    deadline = time.monotonic() + 60
    while not list((tmp_path / "out").glob(".run.rrd.tmp-*")) and time.monotonic() < deadline:
        time.sleep(0.05)  # the recording is being written: the run has started
    assert child.poll() is None, child.stderr.read() if child.stderr else ""
    child.send_signal(signal.SIGHUP if name.startswith("SIGHUP") else signal.SIGTERM)
    if nohup:
        time.sleep(1.0)
        assert child.poll() is None, "nohup's SIGHUP ended the run"
        child.send_signal(signal.SIGTERM)
    _, err = child.communicate(timeout=30)
    assert child.returncode == code, err
    assert err.strip().splitlines()[-1] == f"shapeservo: terminated ({'SIGHUP' if code == 129 else 'SIGTERM'})", err
    assert list((tmp_path / "out").iterdir()) == [], "no output and no temporary left"
