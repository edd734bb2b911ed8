#!/usr/bin/env python
"""The MuJoCo world's materials and what gravity does to them; prints the tables of docs/simulation.md.

    python scripts/mujoco_materials.py

Table 1: every named material (E, ν, h, ρ, bending stiffness D = E h³ / (12 (1 - ν²)), areal density ρh)
and the sag under gravity of an A4-sized sheet (8 x 8 particles) held level by 2 x 2 clamped patches at
the middles of its short edges, at the flat spacing (the sheet's lowest point below the patches).
Table 2: a card strip (0.16 m x 0.04 m, clamped at one end, ν = 0) against Euler-Bernoulli,
w L⁴ / (8 E I), on three meshes: the ratio is MuJoCo's discretisation of shell bending.
The MuJoCo version is printed first: its shell bending changed in 4.2 (docs/simulation.md).
"""

from __future__ import annotations

import numpy as np
from shapeservo.sim.materials import MATERIALS
from shapeservo.sim.mujoco_world import MujocoConfig, MujocoWorld
from shapeservo.template import Template


def _settled_shape(t: Template, patches: list[np.ndarray], cfg: MujocoConfig) -> np.ndarray:
    pinned = np.concatenate(patches)
    w = MujocoWorld(
        template=t, camera_from_world=np.eye(4), start_shape=t.rest, pinned_ids=pinned, patch_groups=patches, config=cfg
    )
    if not w.settle(t.rest[pinned]).settled:
        raise SystemExit(f"did not settle: {cfg}")
    return w.shape


def materials_table() -> None:
    a4 = Template.grid(8, 8, 0.297, 0.210)
    patches = [np.array([24, 25, 32, 33]), np.array([30, 31, 38, 39])]
    print("| material | E (GPa) | ν | h (mm) | ρ (kg/m³) | D (mN·m) | ρh (g/m²) | A4 sag under gravity (mm) | source |")
    print("|---|---|---|---|---|---|---|---|---|")
    for m in MATERIALS.values():
        cfg = MujocoConfig(material=m.name, settle_speed_m_s=1e-5, max_steps=40_000)
        sag = -float(_settled_shape(a4, patches, cfg)[:, 2].min())
        print(
            f"| {m.name} | {m.young_pa / 1e9:g} | {m.poisson:g} | {m.thickness_m * 1e3:g} | {m.density_kg_m3:g} | "
            f"{m.bending_stiffness_nm * 1e3:.3g} | {m.areal_density_kg_m2 * 1e3:.3g} | {sag * 1e3:.1f} | {m.source} |"
        )


def cantilever_table() -> None:
    print("\n| mesh (rows x cols) | MuJoCo tip sag (mm) | Euler-Bernoulli (mm) | ratio |")
    print("|---|---|---|---|")
    width, b = 0.16, 0.04
    cfg = MujocoConfig(material="card-300gsm", poisson=0.0, settle_speed_m_s=1e-5, max_steps=40_000)
    m = cfg.resolved_material()
    for rows, cols in ((3, 11), (5, 11), (9, 21)):
        t = Template.grid(rows, cols, width, b)
        clamp = np.array([r * cols + c for r in range(rows) for c in (0, 1)])
        x = _settled_shape(t, [clamp], cfg)
        tip = -float(x[[r * cols + cols - 1 for r in range(rows)], 2].mean())
        span = width - width / (cols - 1)
        beam = m.areal_density_kg_m2 * 9.81 * b * span**4 / (8.0 * m.young_pa * m.thickness_m**3 / 12.0 * b)
        print(f"| {rows} x {cols} | {tip * 1e3:.2f} | {beam * 1e3:.2f} | {tip / beam:.2f} |")


if __name__ == "__main__":
    import mujoco

    print(f"MuJoCo {mujoco.__version__}\n")
    materials_table()
    cantilever_table()
