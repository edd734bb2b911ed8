"""The MJCF text of the MuJoCo sheet (see :mod:`shapeservo.sim.mujoco_world` for the model's physics).

Bodies, in the camera frame, at the template's FLAT rest shape (MuJoCo takes the compiled vertex
positions as the stress-free reference of the flex elasticity):

* ``v{i}``: one body per free particle i, three slide joints, mass ``ρ h A_i`` (A_i: a third of the
  area of every triangle around i);
* ``patch{k}``: one free-jointed rigid body per held patch carrying the patch's vertices,
  gravity-compensated and heavy (``PATCH_MASS_FACTOR`` x the sheet's mass), welded to
* ``target{k}``: a mocap body, the commanded pose of patch k.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from shapeservo._validate import FloatArray, IntArray
from shapeservo.sim.materials import Material
from shapeservo.sim.mujoco_config import MujocoConfig

__all__ = ["PATCH_MASS_FACTOR", "SheetLayout", "sheet_mjcf"]

PATCH_MASS_FACTOR = 200.0
# the weld's reference dynamics: time constant (s, raised by MuJoCo to 2 x timestep when smaller), damping
# ratio; impedance 0.99-0.999 keeps the static violation ~1e-3 of an equally soft default weld
_WELD_SOLREF = "0.005 1"
_WELD_SOLIMP = "0.99 0.999 0.001"


@dataclass
class SheetLayout:
    """The rest shape (n, 3), its triangles (m, 3) and the particle ids of each held patch."""

    rest: FloatArray
    triangles: IntArray
    patches: Sequence[IntArray]
    free_ids: IntArray = field(init=False)

    def __post_init__(self) -> None:
        held = np.concatenate(list(self.patches)) if len(self.patches) else np.zeros(0, dtype=np.int64)
        self.free_ids = np.setdiff1d(np.arange(len(self.rest)), held).astype(np.int64)

    def vertex_areas(self) -> FloatArray:
        """A third of the area of the triangles around each vertex (m²)."""
        p = self.rest[self.triangles]
        tri_area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        out = np.zeros(len(self.rest))
        np.add.at(out, self.triangles.ravel(), np.repeat(tri_area / 3.0, 3))
        return out


def _f(v: ArrayLike) -> str:
    return " ".join(f"{x:.12g}" for x in np.ravel(np.asarray(v, dtype=np.float64)))


def sheet_mjcf(layout: SheetLayout, material: Material, *, gravity: FloatArray, config: MujocoConfig) -> str:
    """The MJCF document of the sheet, its patch bodies, their welds and mocap targets."""
    rest = layout.rest
    mass = material.areal_density_kg_m2 * layout.vertex_areas()
    owner = [(f"v{i}", np.zeros(3)) for i in range(len(rest))]
    bodies, welds = [], []
    for k, ids in enumerate(layout.patches):
        centre = rest[ids].mean(axis=0)
        m_patch = PATCH_MASS_FACTOR * float(mass.sum())
        radius = max(float(np.linalg.norm(rest[ids] - centre, axis=1).max()), 1e-3)
        inertia = m_patch * radius**2
        bodies.append(f'<body name="target{k}" mocap="true" pos="{_f(centre)}"/>')
        bodies.append(
            f'<body name="patch{k}" pos="{_f(centre)}" gravcomp="1"><freejoint/>'
            f'<inertial pos="0 0 0" mass="{m_patch:.12g}" diaginertia="{_f([inertia] * 3)}"/></body>'
        )
        welds.append(f'<weld body1="target{k}" body2="patch{k}" solref="{_WELD_SOLREF}" solimp="{_WELD_SOLIMP}"/>')
        for i in ids:
            owner[int(i)] = (f"patch{k}", rest[int(i)] - centre)
    for i in layout.free_ids:
        m_i = float(mass[i])
        slides = "".join(f'<joint name="v{i}{a}" type="slide" axis="{ax}"/>' for a, ax in _AXES)
        bodies.append(
            f'<body name="v{i}" pos="{_f(rest[i])}"><inertial pos="0 0 0" mass="{m_i:.12g}" '
            f'diaginertia="{_f([m_i * 1e-6] * 3)}"/>{slides}</body>'
        )
    flex_bodies = " ".join(name for name, _ in owner)
    radius = 0.5 * material.thickness_m
    return (
        f'<mujoco model="shapeservo-sheet"><option timestep="{config.timestep_s:.12g}" '
        f'integrator="{config.integrator}" gravity="{_f(gravity)}"/><worldbody>{"".join(bodies)}</worldbody>'
        f"<equality>{''.join(welds)}</equality>"
        f'<deformable><flex name="sheet" dim="2" radius="{radius:.12g}" body="{flex_bodies}" '
        f'vertex="{_f([off for _, off in owner])}" element="{_f(layout.triangles)}">'
        f'<elasticity young="{material.young_pa:.12g}" poisson="{material.poisson:.12g}" '
        f'thickness="{material.thickness_m:.12g}" damping="{config.damping_s:.12g}" elastic2d="both"/>'
        '<contact contype="0" conaffinity="0" selfcollide="none"/></flex></deformable></mujoco>'
    )


_AXES = (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1"))
