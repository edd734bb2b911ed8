"""The MuJoCo world (shapeservo.sim.mujoco_world): an independent simulator of the true sheet."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from shapeservo import _core
from shapeservo.errors import InputError, WorldError
from shapeservo.sim.materials import Material, material
from shapeservo.sim.mujoco_config import MujocoConfig, parse_mujoco_config
from shapeservo.sim.mujoco_world import MujocoWorld, mujoco_equilibrium
from shapeservo.synthetic import cylinder_bend
from shapeservo.template import Template

# the paper's A4 sheet: 8 x 8 particles, 2 x 2 patches at the middles of the short edges
A4 = Template.grid(8, 8, 0.297, 0.210)
A4_PATCHES = [np.array([24, 25, 32, 33]), np.array([30, 31, 38, 39])]


def _edge_strain(t: Template, x: np.ndarray) -> float:
    e = t.edges_a
    rest = np.linalg.norm(t.rest[e[:, 0]] - t.rest[e[:, 1]], axis=1)
    now = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
    return float(np.abs(now / rest - 1.0).max())


def _moved(points: np.ndarray, t: np.ndarray) -> np.ndarray:
    return points @ t[:3, :3].T + t[:3, 3]


def _world(t: Template, patches: list[np.ndarray], cfg: MujocoConfig, start: np.ndarray | None = None) -> MujocoWorld:
    pinned = np.concatenate(patches)
    return MujocoWorld(
        template=t,
        camera_from_world=np.eye(4),
        start_shape=t.rest if start is None else start,
        pinned_ids=pinned,
        patch_groups=patches,
        config=cfg,
    )


def test_buckled_equilibrium_keeps_the_edge_lengths_of_the_template() -> None:
    """A4 paper pushed 27 mm in from each side, buckled, no gravity: every mesh edge within 0.1 % of its rest length."""
    pinned = np.concatenate(A4_PATCHES)
    known = A4.rest[pinned] + np.repeat([[0.027, 0, 0], [-0.027, 0, 0]], 4, axis=0)
    bent = cylinder_bend(A4.rest, 8.0, depth=0.0)
    start = _moved(bent, _core.rigid_fit(bent[pinned], known))
    cfg = MujocoConfig(material="paper-80gsm", gravity=False)
    x = mujoco_equilibrium(
        template=A4,
        camera_from_world=np.eye(4),
        start_shape=start,
        pinned_ids=pinned,
        patch_groups=A4_PATCHES,
        known_points=known,
        config=cfg,
    )
    assert _edge_strain(A4, x) < 1e-3
    assert np.abs(x[pinned] - known).max() < 1e-5  # the welds hold the patches where they were put
    depth = x[:, 2].max() - x[:, 2].min()
    assert 0.05 < depth < 0.10  # it buckled (rest: flat), in the direction the start shape had


def test_cantilever_sag_follows_beam_theory_in_order_and_in_scaling() -> None:
    """A 300 g/m² card strip, 0.16 m x 0.04 m, clamped at one end (ν = 0: beam and plate theory agree).

    Euler-Bernoulli tip deflection w L⁴ / (8 E I). MuJoCo's discrete shell bending on this 5 x 11 mesh
    is softer (measured 1.28 x); the test asserts the order of magnitude (0.8-1.6 x) and the linear
    scaling: 4 x the Young's modulus gives a quarter of the sag within 3 %.
    """
    rows, cols, width, b = 5, 11, 0.16, 0.04
    t = Template.grid(rows, cols, width, b)
    clamp = np.array([r * cols + c for r in range(rows) for c in (0, 1)])
    tip_ids = [r * cols + cols - 1 for r in range(rows)]
    span = width - width / (cols - 1)
    sags = []
    for scale in (1.0, 4.0):
        card = material("card-300gsm")
        cfg = MujocoConfig(material="card-300gsm", poisson=0.0, young_pa=scale * card.young_pa)
        w = _world(t, [clamp], cfg)
        assert w.settle(t.rest[clamp]).settled
        sags.append(-float(w.shape[tip_ids, 2].mean()))
    m = MujocoConfig(material="card-300gsm", poisson=0.0).resolved_material()
    beam = m.areal_density_kg_m2 * 9.81 * b * span**4 / (8.0 * m.young_pa * m.thickness_m**3 / 12.0 * b)
    assert 0.8 < sags[0] / beam < 1.6
    assert sags[1] == pytest.approx(sags[0] / 4.0, rel=0.03)


def test_patches_follow_their_commanded_poses_and_a_rigid_motion_stays_rigid() -> None:
    """Gravity off: moving both patches by one rigid motion moves the whole sheet rigidly, patches to 10 µm."""
    pinned = np.concatenate(A4_PATCHES)
    cfg = MujocoConfig(material="card-300gsm", gravity=False)
    w = _world(A4, A4_PATCHES, cfg)
    motion = _core.from_pose_error(np.array([0.02, -0.01, 0.03, 0.0, 0.15, 0.05]))
    for _ in range(3):  # three ramps of the same target: the later ones start at rest where the first ended
        info = w.settle(_moved(A4.rest[pinned], motion))
    x = w.shape
    assert info.settled and info.steps >= cfg.ramp_steps
    assert info.sim_time_s == pytest.approx(info.steps * cfg.timestep_s)
    assert np.abs(x[pinned] - _moved(A4.rest[pinned], motion)).max() < 1e-5
    assert np.abs(x - _moved(A4.rest, motion)).max() < 1e-4
    for k, pose in enumerate(w.patch_poses()):
        centre = A4.rest[A4_PATCHES[k]].mean(axis=0)
        assert np.abs(pose[:3, :3] - motion[:3, :3]).max() < 1e-5
        assert np.abs(pose[:3, 3] - _moved(centre[None], motion)[0]).max() < 1e-5


def test_gravity_points_along_world_minus_z_in_the_camera_frame() -> None:
    """A camera looking straight down (camera z = world -z): the sheet sags toward +z in the camera frame."""
    camera_from_world = np.diag([1.0, -1.0, -1.0, 1.0])
    pinned = np.concatenate(A4_PATCHES)
    w = MujocoWorld(
        template=A4,
        camera_from_world=camera_from_world,
        start_shape=A4.rest,
        pinned_ids=pinned,
        patch_groups=A4_PATCHES,
        config=MujocoConfig(material="paper-80gsm", timestep_s=5e-3),
    )
    assert w.settle(A4.rest[pinned]).settled
    z = w.shape[:, 2]
    assert 0.01 < z.max() < 0.06 and z.min() > -1e-4  # paper clamped at 2 x 2 patches sags 30 mm


def test_a_world_that_blows_up_raises_world_error_quickly(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its instability warning to MUJOCO_LOG.TXT in the working directory
    t = Template.grid(4, 4, 0.1, 0.1)
    p = np.array([0, 1, 4, 5])
    w = _world(t, [p], MujocoConfig(integrator="Euler", timestep_s=5e-3, max_steps=100_000))
    with pytest.raises(WorldError, match=r"blew up at step \d+ .*integrator = 'Euler', timestep_s = 0.005"):
        w.settle(t.rest[p] + [0.0, 0.0, 0.01])


@pytest.mark.parametrize(
    ("key", "value", "rule"),
    [
        ("young_pa", 0.0, "greater than 0"),
        ("young_pa", -4e9, "greater than 0"),
        ("poisson", 0.5, "less than 0.5"),
        ("poisson", -0.1, "greater than or equal to 0"),
        ("thickness_m", 0.0, "greater than 0"),
        ("density_kg_m3", -800.0, "greater than 0"),
        ("timestep_s", 0.05, "less than or equal to 0.01"),
        ("gravity", 1, "valid boolean"),
        ("young_pa", "4e9", "valid number"),
    ],
)
def test_bad_world_tables_are_refused_naming_the_key_and_value(key: str, value: object, rule: str) -> None:
    with pytest.raises(InputError, match=rf"^world\.mujoco\.{key} = {value!r}: .*{rule}"):
        parse_mujoco_config({"material": "card-300gsm", key: value})


def test_unknown_keys_and_materials_are_refused() -> None:
    with pytest.raises(InputError, match=r"unknown key world\.mujoco\.youngs = 1"):
        parse_mujoco_config({"youngs": 1})
    known = r"not a known material; known: carbon-fibre-0.5mm, card-300gsm, paper-80gsm, rubber-sole"
    with pytest.raises(InputError, match=rf"world\.mujoco\.material = 'balsa': {known}"):
        parse_mujoco_config({"material": "balsa"})
    assert parse_mujoco_config(None) == MujocoConfig()


@pytest.mark.parametrize(
    ("field", "value"), [("young_pa", 0.0), ("poisson", 0.5), ("thickness_m", -1e-4), ("density_kg_m3", 0.0)]
)
def test_materials_built_in_python_are_checked_too(field: str, value: float) -> None:
    good = {"young_pa": 4e9, "poisson": 0.3, "thickness_m": 1e-4, "density_kg_m3": 800.0}
    with pytest.raises(InputError, match=rf"material 'x'\.{field} = {value!r}"):
        Material("x", **{**good, field: value})


def test_commanded_points_that_are_not_rigid_are_refused() -> None:
    pinned = np.concatenate(A4_PATCHES)
    w = _world(A4, A4_PATCHES, MujocoConfig(gravity=False))
    pts = A4.rest[pinned].copy()
    pts[0, 0] += 0.005
    with pytest.raises(InputError, match=r"known_points: patch 0 .* not a rigid motion"):
        w.settle(pts)
    with pytest.raises(InputError, match=r"patch_groups must split pinned_ids"):
        MujocoWorld(
            template=A4,
            camera_from_world=np.eye(4),
            start_shape=A4.rest,
            pinned_ids=pinned,
            patch_groups=A4_PATCHES[:1],
            config=MujocoConfig(),
        )


def test_the_world_without_mujoco_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco now raises ImportError
    with pytest.raises(InputError, match=r'pip install "shapeservo\[mujoco\]"'):
        _world(A4, A4_PATCHES, MujocoConfig())


@pytest.mark.parametrize("name", ["a4-sheet-mujoco", "card-gravity-mujoco"])
def test_builtin_mujoco_scenarios_build_their_true_shapes_in_mujoco(name: str) -> None:
    """The built-ins run on the MuJoCo world; their true shapes are MuJoCo equilibria of the named material."""
    from shapeservo.scenario import load_scenario
    from shapeservo.sim import build_setup

    s = load_scenario(name)
    st = build_setup(s)
    assert s.world.engine == "mujoco" and isinstance(st.make_world(), MujocoWorld)
    world_from_camera = np.linalg.inv(s.camera_from_world)
    up = {
        k: (x @ world_from_camera[:3, :3].T + world_from_camera[:3, 3])[:, 2]
        for k, x in (("initial", st.initial_shape), ("desired", st.desired_shape))
    }
    patch_z = 0.45  # both scenarios hold the patch centres at world z = 0.45 m
    for shape in (st.initial_shape, st.desired_shape):
        assert _edge_strain(st.true_template, shape) < 1e-3
    assert up["desired"].max() - patch_z > 0.06  # buckled (arched) up by more than 60 mm
    assert s.world.mujoco.material == "card-300gsm"
    if name == "card-gravity-mujoco":  # gravity on: the flat start buckles DOWN under the card's weight, 15-25 mm
        assert s.world.mujoco.gravity
        assert 0.015 < patch_z - up["initial"].min() < 0.025 and up["initial"].max() < patch_z + 0.005
    else:  # no gravity, the paper's task: initial and desired mirror each other about the patches' plane
        assert not s.world.mujoco.gravity
        assert patch_z - up["initial"].min() == pytest.approx(up["desired"].max() - patch_z, abs=1e-3)


@pytest.mark.parametrize(("name", "bound_mm"), [("a4-sheet-mujoco", 2.0), ("card-gravity-mujoco", 5.0)])
def test_builtin_mujoco_scenarios_servo_to_their_bound(name: str, bound_mm: float) -> None:
    """One seed of each MuJoCo built-in servos into its bound (2 mm / 5 mm) with the scenario's default noise.

    Guards the world against the simulator's releases: MuJoCo 4.2 leaves a4-sheet-mujoco 15.4 mm off
    (a twisted up-buckle) and card-gravity-mujoco 3.3 mm off, stalled at the iteration limit, on every seed.
    """
    from shapeservo.sim import simulate

    result = simulate(name, seed=7)
    assert result.converged, f"{name}: {result.stopped or 'stall'} at {result.final_max_servo_error_mm:.3f} mm"
    assert result.final_max_servo_error_mm <= bound_mm
    assert result.iterations < 100
