"""``[vary]``: what a run's seed draws besides the noise (the desired patch poses, the world's β).

Checked: nothing is drawn by default; the draws stay in their bounds, follow their laws and depend
on the seed alone; a varied run records its draw and its desired shape is the drawn scenario's;
draws the cell cannot realise are drawn again; seeds of a varied sweep are different experiments;
bad values are refused naming the key.
"""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
import warnings
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from conftest import rotation_angle
from shapeservo.errors import InputError, UnreachableError
from shapeservo.goal import template_of
from shapeservo.scenario import load_scenario
from shapeservo.servo import simulate
from shapeservo.sim.loop import ArmsReach
from shapeservo.sim.setup import build_setup
from shapeservo.sim.vary import MAX_DRAWS, VARY_STREAM, draw, overstretch_m, varied_setup
from shapeservo.sweep import sweep

VARY = {"desired_position_m": 0.02, "desired_rotation_deg": 10.0, "true_bending": [0.3, 1.0]}


def varied(name: str = "a4-sheet", **vary: object) -> object:
    return load_scenario(name, overrides={"vary": vary or VARY})


def test_nothing_is_drawn_by_default_nor_by_zero_bounds() -> None:
    for name in ("a4-sheet", "panda-sheet", "shoe-sole"):
        assert not load_scenario(name).vary.active
    assert not varied(desired_position_m=0.0, desired_rotation_deg=0.0).vary.active
    assert not varied(true_bending=[0.5, 0.5]).vary.active  # a range of one value
    assert varied(desired_rotation_deg=1.0).vary.active


def test_draws_stay_in_their_bounds_follow_their_laws_and_depend_on_the_seed_alone() -> None:
    s = varied()
    a, theta = VARY["desired_position_m"], np.radians(VARY["desired_rotation_deg"])
    deltas, angles, betas = [], [], []
    for seed in range(400):
        d = draw(s, np.random.default_rng([seed, VARY_STREAM]))
        again = draw(s, np.random.default_rng([seed, VARY_STREAM]))
        assert d.summary() == again.summary()
        for arm in s.arms:
            before, after = s.desired.patches[arm.name], d.scenario.desired.patches[arm.name]
            delta = after[:3, 3] - before[:3, 3]
            turn = after[:3, :3] @ before[:3, :3].T
            assert np.all(np.abs(delta) <= a) and np.allclose(delta, d.desired.offset_m[arm.name], atol=1e-15)
            assert rotation_angle(turn) == pytest.approx(np.radians(d.desired.turn_deg[arm.name]), abs=1e-9)
            assert rotation_angle(turn) <= theta + 1e-12
            np.testing.assert_allclose(turn @ d.desired.turn_axis[arm.name], d.desired.turn_axis[arm.name], atol=1e-12)
            deltas.append(delta)
            angles.append(rotation_angle(turn))
        assert 0.3 <= d.true_bending <= 1.0 and d.scenario.template.true_bending == d.true_bending
        assert d.scenario.template.model_bending == s.template.model_bending  # the model's β is not drawn
        assert d.scenario.initial.patches.keys() == s.initial.patches.keys()
        for name, t in s.initial.patches.items():
            np.testing.assert_array_equal(d.scenario.initial.patches[name], t)
        betas.append(d.true_bending)
    deltas_arr = np.array(deltas)  # 800 draws of U(-a, a)^3: mean 0 (sd a/sqrt(3*800)), var a^2/3
    assert np.abs(deltas_arr.mean(axis=0)).max() < 4 * a / np.sqrt(3 * 800)
    assert deltas_arr.var(axis=0) == pytest.approx(np.full(3, a * a / 3), rel=0.15)
    assert np.mean(angles) == pytest.approx(theta / 2, rel=0.08)  # U(0, theta)
    log_b = np.log(betas)  # log-uniform: log beta ~ U(log 0.3, 0)
    assert log_b.mean() == pytest.approx(np.log(0.3) / 2, rel=0.08)
    first = [draw(s, np.random.default_rng([k, VARY_STREAM])).true_bending for k in range(20)]
    assert len(set(first)) == 20  # different seeds, different draws


def test_the_initial_poses_vary_after_the_rest_of_the_draw() -> None:
    base, both = varied(), varied(**VARY, initial_position_m=0.01, initial_rotation_deg=5.0)
    assert both.vary.active and varied(initial_rotation_deg=1.0).vary.active
    for seed in range(50):
        d0 = draw(base, np.random.default_rng([seed, VARY_STREAM]))
        d1 = draw(both, np.random.default_rng([seed, VARY_STREAM]))
        assert d0.initial is None and d1.initial is not None
        summary0, summary1 = d0.summary(), d1.summary()
        assert {k: summary1[k] for k in summary0} == summary0  # the desired poses and beta as without it
        for arm in both.arms:
            before, after = both.initial.patches[arm.name], d1.scenario.initial.patches[arm.name]
            assert np.all(np.abs(after[:3, 3] - before[:3, 3]) <= 0.01)
            assert rotation_angle(after[:3, :3] @ before[:3, :3].T) <= np.radians(5.0) + 1e-12
            assert summary1["initial_offset_m"][arm.name] == pytest.approx(
                list(after[:3, 3] - before[:3, 3]), abs=1e-15
            )
    st, d = varied_setup(both, 3)
    nominal = build_setup(load_scenario("a4-sheet")).initial_shape
    assert np.linalg.norm(st.initial_shape - nominal, axis=1).max() > 0.002  # a different start
    assert st.initial_shape.shape == nominal.shape and d.initial is not None


def test_a_varied_run_records_its_draw_and_servos_toward_the_drawn_desired_shape() -> None:
    s = varied()
    st, d = varied_setup(s, 7)
    np.testing.assert_array_equal(st.desired_shape, build_setup(d.scenario).desired_shape)
    nominal = build_setup(load_scenario("a4-sheet")).desired_shape
    assert np.linalg.norm(st.desired_shape - nominal, axis=1).max() > 0.005  # a different goal
    r = simulate(s, seed=7, iterations=200)
    assert r.varied == d.summary() and json.loads(json.dumps(r.to_dict()))["varied"] == d.summary()
    assert r.converged and r.final_max_servo_error_mm <= s.tolerance_mm
    assert r.initial_max_servo_error_mm == pytest.approx(
        np.linalg.norm(st.initial_shape - st.desired_shape, axis=1).max() * 1000
    )
    assert simulate("a4-sheet", seed=7, iterations=1).varied is None


def test_draws_the_cell_cannot_realise_are_drawn_again() -> None:
    s = varied(desired_position_m=0.1)
    rest = template_of(s.template, 1.0).rest
    assert overstretch_m(load_scenario("a4-sheet"), rest) < -0.05  # the built-in holds the sheet 54 mm slack
    redrawn = 0
    for seed in range(20):
        _, d = varied_setup(s, seed)
        assert overstretch_m(d.scenario, rest) <= 1e-9
        rng = np.random.default_rng([seed, VARY_STREAM])
        tried = [draw(s, rng, attempt=k + 1) for k in range(d.attempt)]
        assert tried[-1].summary() == d.summary()  # the accepted draw is the seed's first realisable one
        for bad in tried[:-1]:
            stretched = overstretch_m(bad.scenario, rest) > 1e-9
            if not stretched:
                with pytest.raises(UnreachableError):
                    build_setup(bad.scenario)
        redrawn += d.attempt > 1
    assert redrawn >= 5  # measured: 10 of these 20 seeds needed 2 to 5 draws
    with pytest.raises(InputError, match=rf"vary: {MAX_DRAWS} draws of seed 0 were all out of reach or stretched"):
        simulate(varied(desired_position_m=1.0), seed=0, iterations=1)


def test_only_the_configurations_a_draw_moves_are_checked_for_stretch() -> None:
    # shoe-sole's own start holds its sheet 0.1 mm beyond rest (the world settles it, as without [vary]);
    # checking it too refused every draw of a desired-only study (all 400 runs of docs/sweeps.md's table)
    shoe = load_scenario("shoe-sole")
    rest = template_of(shoe.template, shoe.template.true_bending).rest
    assert overstretch_m(shoe, rest, ("initial",)) == pytest.approx(1e-4, abs=1e-9)
    assert overstretch_m(shoe, rest, ()) == -np.inf
    s = varied("shoe-sole", **VARY)
    accepted = [varied_setup(s, seed)[1] for seed in (100, 101, 102)]
    assert [d.attempt for d in accepted] == [1, 1, 1]  # measured: each seed's first draw
    for d in accepted:
        assert d.initial is None and overstretch_m(d.scenario, rest, ("desired",)) <= 1e-9
    moved = varied("shoe-sole", desired_position_m=0.02, initial_position_m=0.001)  # the start is drawn: checked
    starts = [varied_setup(moved, seed)[1] for seed in range(100, 106)]
    assert sum(d.attempt > 1 for d in starts) >= 2  # measured: 3 of these 6 seeds drew again (2 to 6 draws)
    for d in starts:
        assert d.initial is not None and overstretch_m(d.scenario, rest) <= 1e-9


def test_the_seeds_of_a_varied_sweep_are_different_experiments(tmp_path: Path) -> None:
    sets = ["iterations=60", "vary.true_bending=[0.3, 1.0]", "vary.desired_position_m=0.0,0.02"]
    summary = sweep("a4-sheet", seeds="0-3", sets=sets, out=tmp_path / "s", workers=1, progress=False)
    rows = {r.combination: r for r in summary.rows}
    files = sorted((tmp_path / "s").glob("runs/*/*/result.json"))
    assert len(files) == 8
    for f in files:
        d = json.loads(f.read_text())
        assert d["varied"]["true_bending"] == pytest.approx(
            draw(varied(**{"true_bending": [0.3, 1.0]}), np.random.default_rng([d["seed"], VARY_STREAM])).true_bending
        )
    for label, row in rows.items():
        assert row.distinct_paths == 4, label
    with (tmp_path / "s" / "runs.csv").open(newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 8
    for line in table:  # one row a run: its combination's values and its draw, as its result.json says
        d = json.loads((tmp_path / "s" / line["folder"] / "result.json").read_text())
        assert float(line["varied.true_bending"]) == d["varied"]["true_bending"]
        assert line["set.vary.desired_position_m"] in ("0.0", "0.02") and line["status"] == d["sweep"]["status"]
        assert float(line["final_max_servo_error_mm"]) == d["final_max_servo_error_mm"]
        assert int(line["excursions.searches"]) == d["excursions"]["searches"] >= 1  # a4-sheet crosses by one
        assert int(line["excursions.refused"]) == d["excursions"]["refused"]
        for arm in ("left", "right"):
            offset = np.linalg.norm(d["varied"]["desired_offset_m"][arm]) * 1000
            assert float(line[f"varied.desired_offset_mm.{arm}"]) == pytest.approx(offset, rel=1e-12)
            assert float(line[f"varied.desired_turn_deg.{arm}"]) == d["varied"]["desired_turn_deg"][arm] == 0.0
    script = Path(__file__).resolve().parents[1] / "scripts" / "sweep_by_draw.py"
    p = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "s"), "--by", "varied.true_bending", "--bins", "2"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    printed = [line.split(" | ") for line in p.stdout.splitlines() if line.startswith("| iterations=")]
    assert len(printed) == 4  # two combinations, two groups each
    for label in rows:
        mine = sorted(
            (float(t["varied.true_bending"]), t["status"] == "ok") for t in table if t["combination"] == label
        )
        groups = [r for r in printed if r[0] == f"| {label}"]
        for half, group in zip((mine[:2], mine[2:]), groups, strict=True):  # equal halves by beta, in order
            assert group[1] == f"{half[0][0]:.3g}-{half[-1][0]:.3g}"
            assert (int(group[2]), int(group[3])) == (2, sum(ok for _, ok in half))


@pytest.mark.parametrize(
    ("vary", "message"),
    [
        ({"desired_position_m": -0.01}, "vary.desired_position_m = -0.01 is out of range: must be >= 0"),
        ({"desired_rotation_deg": 200.0}, "vary.desired_rotation_deg = 200.0 is out of range: must be <= 180"),
        ({"true_bending": [1.0, 0.5]}, "vary.true_bending = [1.0, 0.5] must be [lo, hi] with lo <= hi"),
        ({"true_bending": [0.5, 2.0]}, "vary.true_bending[1] = 2.0 is out of range: must be <= 1"),
        ({"true_bending": [0.5]}, "vary.true_bending = [0.5] has the wrong length"),
        ({"initial_position_m": -0.01}, "vary.initial_position_m = -0.01 is out of range: must be >= 0"),
        ({"initial_rotation_deg": 181.0}, "vary.initial_rotation_deg = 181.0 is out of range: must be <= 180"),
        ({"position": 0.1}, "unknown key vary.position"),
        ({"desired_position_m": "1 cm"}, "vary.desired_position_m = '1 cm' must be a number"),
    ],
)
def test_bad_values_are_refused_naming_the_key(vary: dict[str, object], message: str) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        load_scenario("a4-sheet", overrides={"vary": vary})


def test_what_cannot_be_varied_is_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"vary.true_bending draws the PBD world's β, but world.engine = 'mujoco'"):
        load_scenario("a4-sheet-mujoco", overrides={"vary": {"true_bending": [0.5, 1.0]}})
    assert load_scenario("a4-sheet-mujoco", overrides={"vary": {"desired_position_m": 0.01}}).vary.active
    st = build_setup(load_scenario("a4-sheet"))
    w = st.scenario.world_from_camera
    np.savez(tmp_path / "goal.npz", shape=st.desired_shape @ w[:3, :3].T + w[:3, 3])
    text = (resources.files("shapeservo") / "scenarios" / "a4-sheet.toml").read_text()
    text = text[: text.index("[desired]")] + '[desired]\nshape = "goal.npz"\n\n[vary]\ndesired_rotation_deg = 5.0\n'
    (tmp_path / "goal.toml").write_text(text)
    with pytest.raises(InputError, match=r"\[desired\] is a goal shape \(desired.shape\)"):
        load_scenario(tmp_path / "goal.toml")
    with pytest.raises(InputError, match=r"setup= is given, but the scenario draws its conditions per seed"):
        simulate(varied(), seed=0, setup=st, iterations=1)


def _simulate_cli(toml: Path, seed: int, out: Path) -> subprocess.CompletedProcess[str]:
    """``shapeservo simulate TOML --seed SEED --out OUT -q`` as a user runs it; it must succeed."""
    cmd = [sys.executable, "-m", "shapeservo", "simulate", str(toml), "--seed", str(seed), "--out", str(out), "-q"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert p.returncode == 0, p.stderr
    return p


def test_simulate_prints_the_draw_and_refuses_a_bad_vary_in_one_line(tmp_path: Path) -> None:
    text = (resources.files("shapeservo") / "scenarios" / "a4-sheet.toml").read_text()
    (tmp_path / "v.toml").write_text(text + "\n[vary]\ndesired_position_m = 0.02\ntrue_bending = [0.3, 1.0]\n")
    out = tmp_path / "run"
    p = _simulate_cli(tmp_path / "v.toml", 5, out)
    v = json.loads((out / "result.json").read_text())["varied"]
    assert (
        v
        == draw(
            varied(desired_position_m=0.02, true_bending=[0.3, 1.0]), np.random.default_rng([5, VARY_STREAM])
        ).summary()
    )
    shown = re.search(
        r"\[vary\] drew \(draw 1\): world beta ([0-9.]+); desired patches: left moved ([0-9.]+) mm", p.stdout
    )
    assert shown is not None, p.stdout
    assert float(shown[1]) == pytest.approx(v["true_bending"], abs=5e-4)
    assert float(shown[2]) == pytest.approx(np.linalg.norm(v["desired_offset_m"]["left"]) * 1000, abs=0.05)
    refused = json.loads((out / "result.json").read_text())["excursions"]["refused"]
    assert refused == 0 and "excursions:" not in p.stdout  # said only when a plan was refused
    (tmp_path / "bad.toml").write_text(text + "\n[vary]\ndesired_position_m = -1.0\n")
    bad = subprocess.run(
        [sys.executable, "-m", "shapeservo", "simulate", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "b")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines() == [
        f"shapeservo: error: scenario {tmp_path / 'bad.toml'}: vary.desired_position_m = -1.0 is out of range: "
        "must be >= 0.0"
    ], bad.stderr
    assert not (tmp_path / "b").exists()


def test_a_seed_without_a_realisable_draw_is_refused_and_the_sweep_goes_on(tmp_path: Path) -> None:
    sets = ["iterations=30", "vary.desired_position_m=0.02,1.0"]
    summary = sweep("a4-sheet", seeds="0-1", sets=sets, out=tmp_path / "s", workers=1, progress=False)
    rows = {r.combination: r for r in summary.rows}
    far = rows["iterations=30 vary.desired_position_m=1.0"]
    assert far.runs == 2 and far.successes == 0 and far.failure_counts == {"refused": 2}
    assert all(f["message"].startswith(f"vary: {MAX_DRAWS} draws of seed {f['seed']} were all") for f in far.failures)
    near = rows["iterations=30 vary.desired_position_m=0.02"]
    assert near.runs == 2 and "refused" not in near.failure_counts  # the other combination ran


def test_a_sweep_whose_every_run_is_refused_still_draws_its_figure_without_a_warning(tmp_path: Path) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = sweep(
            "a4-sheet", seeds="0", sets=["vary.desired_position_m=1.0"], out=tmp_path / "s", workers=1, progress=False
        )
    assert summary.rows[0].failure_counts == {"refused": 1}
    assert (tmp_path / "s" / "sweep.png").stat().st_size > 10_000
    assert [str(w.message) for w in caught if issubclass(w.category, UserWarning)] == []


def test_an_excursion_past_a_joint_limit_is_not_planned(monkeypatch: pytest.MonkeyPatch) -> None:
    # shoe-sole's heel arm, seed 106 with its goal moved: the best-scored excursion tilts the gripper past the
    # wrist's 120 deg, and the run stopped there; the reach check takes the best feasible excursion instead
    vary = {"desired_position_m": 0.05, "desired_rotation_deg": 10.0, "true_bending": [0.3, 1.0]}
    s = load_scenario("shoe-sole", overrides={"vary": vary, "noise": {"sigma_px": 0.0}})
    r = simulate(s, seed=106)
    assert r.stopped != "ik" and r.converged and r.final_max_servo_error_mm <= s.tolerance_mm  # measured
    assert r.excursions is not None and r.excursions["refused"] >= 1 and r.excursions["searches"] >= 1
    assert json.loads(json.dumps(r.to_dict()))["excursions"] == r.excursions
    monkeypatch.setattr(ArmsReach, "__call__", lambda self, path: True)  # no check: as before it
    unchecked = simulate(s, seed=106)
    assert unchecked.stopped == "ik" and "cannot reach its next pose (joint_limits" in unchecked.message
    assert unchecked.excursions is not None and unchecked.excursions["refused"] == 0
    fsi = load_scenario("shoe-sole", overrides={"control": {"method": "fsi"}})
    assert simulate(fsi, seed=0, iterations=3).excursions is None  # Algorithm 2 plans no excursion


def test_simulate_says_how_many_planned_excursions_were_out_of_reach(tmp_path: Path) -> None:
    text = (
        (resources.files("shapeservo") / "scenarios" / "shoe-sole.toml")
        .read_text()
        .replace("sigma_px = 3.0", "sigma_px = 0.0")
    )
    vary = "\n[vary]\ndesired_position_m = 0.02\ndesired_rotation_deg = 10.0\ntrue_bending = [0.3, 1.0]\n"
    (tmp_path / "v.toml").write_text(text + vary)
    out = tmp_path / "run"
    p = _simulate_cli(tmp_path / "v.toml", 161, out)
    ex = json.loads((out / "result.json").read_text())["excursions"]
    assert ex["refused"] >= 1  # measured: 1 search, 10 plans refused, then converged
    line = f"excursions: {ex['searches']} searches; {ex['refused']} planned excursions not started because an arm's IK"
    assert line in p.stdout and "seed 161: converged" in p.stdout
