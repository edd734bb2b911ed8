"""Scenario files: built-ins load, bad input is refused before anything runs, naming the key and value."""

from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
import tomllib
from shapeservo.cli import main
from shapeservo.errors import ShapeServoError
from shapeservo.scenario import builtin_names, load_scenario, parse_scenario
from shapeservo.servo import build_setup, simulate

BUILTINS = ("a4-sheet", "panda-sheet", "shoe-sole")


def _raw(name: str) -> dict[str, Any]:
    text = (resources.files("shapeservo") / "scenarios" / f"{name}.toml").read_text()
    return tomllib.loads(text)


def test_builtins_are_shipped_and_load() -> None:
    assert set(BUILTINS) <= set(builtin_names())
    a4 = load_scenario("a4-sheet")
    assert a4.template.n == 64 and a4.template.model_bending == 0.3 and a4.template.true_bending == 1.0
    assert a4.matches == (1, 10) and a4.sigma_px == 3.0 and len(a4.arms) == 2
    sole = load_scenario("shoe-sole")
    assert sole.template.n == 30 and sole.matches == (1, 5)
    assert (sole.template.model_bending, sole.template.true_bending) == (0.5, 0.8)
    panda = load_scenario("panda-sheet")
    assert panda.template.n == 48 and len(panda.arms) == 1 and len(panda.fixed_patches) == 1
    for s in (a4, sole, panda):
        assert s.control.eps_c <= 0.02 and s.init_frames == 10


@pytest.mark.parametrize(("name", "min_mm"), [("shoe-sole", 65.0), ("panda-sheet", 75.0)])
def test_initial_and_desired_shapes_differ(name: str, min_mm: float) -> None:
    import numpy as np

    st = build_setup(load_scenario(name))
    assert np.linalg.norm(st.initial_shape - st.desired_shape, axis=1).max() * 1000 >= min_mm


def test_a4_initial_and_desired_share_patch_poses_but_differ_in_shape() -> None:
    st = build_setup(load_scenario("a4-sheet"))
    import numpy as np

    for arm, q0, q1 in zip(st.arms, st.q_initial, st.q_desired, strict=True):
        assert np.abs(arm.fk(q0) - arm.fk(q1)).max() < 1e-6
    ids = st.pinned_ids
    assert np.abs(st.initial_shape[ids] - st.desired_shape[ids]).max() < 1e-9
    assert np.linalg.norm(st.initial_shape - st.desired_shape, axis=1).max() >= 0.050


def test_unknown_builtin_lists_available() -> None:
    with pytest.raises(ShapeServoError, match=r"unknown built-in scenario 'nope'; available: a4-sheet.*shoe-sole"):
        load_scenario("nope")


def _set(d: dict[str, Any], path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    out = copy.deepcopy(d)
    node: Any = out
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return out


BAD = [
    (("colour",), "red", r"unknown key colour = 'red'"),
    (("control", "lamda"), 0.2, r"unknown key control.lamda"),
    (("control", "lam"), 1.0, r"control.lam = 1.0 is out of range: must be < 1.0"),
    (("control", "lam"), 0.0, r"control.lam = 0.0 is out of range"),
    (("control", "lam"), "big", r"control.lam = 'big' must be a number"),
    (("noise", "sigma_px"), -1.0, r"noise.sigma_px = -1.0 is out of range"),
    (("noise", "matches"), [5, 1], r"noise.matches = \[5, 1\]"),
    (("noise", "init_frames"), 0, r"noise.init_frames = 0 is out of range: must be >= 1"),
    (("noise", "init_frames"), 10**8, r"noise.init_frames = 100000000 is out of range: must be <= 10000"),
    (("arms", 0, "patch"), [24, 25], r"arms\[0\].patch = \[24, 25\] is too small: a patch needs at least 3 particles"),
    (("arms", 0, "patch"), [24, 25, 64], r"arms\[0\].patch: particle id 64 is outside the template"),
    (  # one row of the 8 x 8 grid: the grasp's rotation about it would be free
        ("arms", 0, "patch"),
        [24, 25, 26],
        r"arms\[0\].patch = \[24, 25, 26\]: its particles lie on one line of the 8 x 8 grid .* needs 3 particles",
    ),
    (  # a diagonal of it
        ("arms", 1, "patch"),
        [0, 9, 18, 27],
        r"arms\[1\].patch = \[0, 9, 18, 27\]: its particles lie on one line",
    ),
    (("arms", 0, "robot"), "ur5", r"arms\[0\].robot = 'ur5' must be one of"),
    (("tracker", "max_iters"), 1.5, r"tracker.max_iters = 1.5 must be an integer"),
    (
        ("arms", 0, "world_from_base"),
        {"matrix": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
        r"arms\[0\].world_from_base.matrix = .* is not a rigid transform",
    ),
    (("desired", "patches", "left"), {"positon": [0, 0, 0]}, r"unknown key desired.patches.left.positon"),
    (("control", "method"), "magic", r"control.method = 'magic' must be one of 'fsi' or 'predictive'"),
    (("control", "max_step_rad"), 1e-12, r"control.max_step_rad = 1e-12 rad: an excursion .* 3e\+12 steps"),
    (("control", "max_step_m"), 1e-9, r"control.max_step_m = 1e-09 m: an excursion .* more than 10,000"),
    (("seed",), -1, r"seed = -1 is out of range: must be >= 0"),
    (("seed",), 1.5, r"seed = 1.5 must be an integer"),
    (("world", "engine"), "bullet", r"world.engine = 'bullet' must be one of 'pbd' or 'mujoco'"),
    (("world", "mujoco"), {"material": "paper"}, r"world.mujoco is given but world.engine = 'pbd'"),
    (("tracker", "max_iters"), True, r"tracker.max_iters = True must be an integer"),
    (("noise", "sigma_px"), float("nan"), r"noise.sigma_px = nan must be a finite number"),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD, ids=[".".join(map(str, b[0])) for b in BAD])
def test_bad_input_is_refused_naming_key_and_value(path: tuple[Any, ...], value: Any, message: str) -> None:
    with pytest.raises(ShapeServoError, match=message):
        parse_scenario(_set(_raw("a4-sheet"), path, value))


def test_a_grid_that_puts_a_patch_on_one_line_is_refused_before_the_run(capsys: pytest.CaptureFixture[str]) -> None:
    # a4-sheet's left patch [24, 25, 32, 33] is a 2 x 2 square of the 8 x 8 grid, but row 0 of a 2 x 40 one
    data = _raw("a4-sheet")
    for rows, cols, ok in [(8, 8, True), (16, 4, True), (2, 40, False)]:
        data["template"].update(rows=rows, cols=cols)
        if ok:
            assert parse_scenario(data).template.n == rows * cols
        else:
            with pytest.raises(ShapeServoError, match=r"arms\[0\].patch = \[24, 25, 32, 33\]: .* the 2 x 40 grid"):
                parse_scenario(data)
    assert main(["simulate", "a4-sheet", "--set", "template.rows=2", "--set", "template.cols=40", "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "arms[0].patch = [24, 25, 32, 33]: its particles lie on one line" in err[0]


def test_a_grid_of_sliver_cells_is_refused_naming_the_cells() -> None:
    data = _raw("a4-sheet")  # 8 x 8 over 0.297 x 0.21 m: cells 42 x 30 mm
    data["template"].update(width=0.297 * 1e-3)  # 0.042 x 30 mm: 705 times apart, allowed
    assert parse_scenario(data).template.n == 64
    data["template"].update(width=1e-9)
    with pytest.raises(ShapeServoError, match=r"cells are 1.43e-10 x 0.03 m .* over 1000 times apart"):
        parse_scenario(data)


def test_pixel_noise_beyond_the_image_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    data = _raw("a4-sheet")  # a 640 x 480 camera: 800 px diagonal
    data["noise"]["sigma_px"] = 800.0
    assert parse_scenario(data).sigma_px == 800.0
    data["noise"]["sigma_px"] = 1e308  # drew infinite pixels, refused deep in the run as "non-finite pixels"
    with pytest.raises(ShapeServoError, match=r"noise.sigma_px = 1e\+308 exceeds the image's diagonal \(800 px"):
        parse_scenario(data)
    argv = ["simulate", "a4-sheet", "--perception", "images", "--detection-jitter", "1e308", "-q"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--detection-jitter 1e+308 exceeds the image's diagonal (800 px)" in err[0], err


def test_a_tolerance_beyond_the_sheet_is_refused() -> None:
    # 1e300 "converged" a4-sheet after 1 iteration 145 mm from its goal, then overflowed the error plot
    data = _raw("a4-sheet")  # a 297 x 210 mm grid: 364 mm diagonal
    data["tolerance_mm"] = 360.0
    assert parse_scenario(data).tolerance_mm == 360.0
    data["tolerance_mm"] = 1e300
    with pytest.raises(ShapeServoError, match=r"tolerance_mm = 1e\+300 exceeds the sheet's diagonal \(364 mm\)"):
        parse_scenario(data)
    data = _raw("shoe-sole")  # a points template
    data["tolerance_mm"] = 3000.0
    with pytest.raises(ShapeServoError, match=r"tolerance_mm = 3000 exceeds the sheet's diagonal \(291 mm\)"):
        parse_scenario(data)


def test_a_points_template_with_a_patch_on_one_line_is_refused() -> None:
    data = _raw("shoe-sole")
    points = data["template"]["points"]
    patch = data["arms"][0]["patch"]
    for k, i in enumerate(patch):  # the patch's particles moved onto the x axis
        points[i] = [0.01 * k, 0.0, points[i][2]]
    with pytest.raises(
        ShapeServoError, match=r"arms\[0\].patch = .*: its particles lie on one line of the template's points"
    ):
        parse_scenario(data)


def test_tiny_steps_are_refused_only_where_the_predictive_controller_plans_with_them() -> None:
    fsi = _set(_set(_raw("a4-sheet"), ("control", "method"), "fsi"), ("control", "max_step_rad"), 1e-12)
    assert parse_scenario(fsi).control.max_step_rad == 1e-12  # Algorithm 2 takes one step per iteration


def test_undecodable_or_deeply_nested_files_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(ShapeServoError, match=r"not UTF-8 text"):
        load_scenario(bad)
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ShapeServoError, match=r"nested too deeply"):
        load_scenario(deep)


def test_unreachable_initial_pose_is_refused_before_the_run() -> None:
    data = _set(_raw("a4-sheet"), ("initial", "patches", "left"), {"position": [-0.10, 0.0, 2.5]})
    s = parse_scenario(data)
    with pytest.raises(ShapeServoError, match=r"initial.patches.left: arm 'left' cannot reach this pose"):
        simulate(s, iterations=1)


def test_cli_refuses_bad_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (resources.files("shapeservo") / "scenarios" / "a4-sheet.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("sigma_px = 3.0", "sigma_px = -3.0"))
    assert main(["simulate", str(bad), "--out", str(tmp_path / "out"), "-q"]) == 2
    assert "noise.sigma_px = -3.0 is out of range" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert main(["simulate", "no-such-scenario", "-q"]) == 2
    assert "available: a4-sheet" in capsys.readouterr().err


def test_a_binary_file_or_an_overlong_name_is_one_error(tmp_path) -> None:
    from shapeservo.sweep.spec import read_scenario

    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00 not text")  # the sweep's reader raised UnicodeDecodeError
    for read in (load_scenario, read_scenario):
        with pytest.raises(ShapeServoError, match=r"bin\.toml: not UTF-8 text \(invalid start byte at byte 0\)"):
            read(binary)
        with pytest.raises(ShapeServoError, match=r"unknown built-in scenario 'xxxx"):  # was OSError ENAMETOOLONG
            read("x" * 5000)
