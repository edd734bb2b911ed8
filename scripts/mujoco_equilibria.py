"""Why a4-sheet-mujoco fails once its goal is moved by a millimetre: two equilibria for one gripper pose.

Usage: python scripts/mujoco_equilibria.py [--seed 100] [--iterations 150] [--mm 1.0]

Runs a4-sheet-mujoco with its two desired patches moved by ``--mm`` in five ways (both outwards,
which widens the stance by 2 x mm; both inwards; both along +x; both up; both along +y) and prints, per variant,
whether the loop converged and its final max error. For the widened stance it then relaxes the
MuJoCo world once more from the shape the loop ended in, with the grippers held at the desired
poses, and prints how far that equilibrium is from the loop's end and from the desired shape (which
the set-up found by relaxing from the bent start shape). 0 mm and about the final error mean the
loop's end is a second stable equilibrium of the same gripper poses: a controller that commands
gripper poses only cannot choose between the two. Needs the MuJoCo extra.
"""

from __future__ import annotations

import argparse

import numpy as np
from shapeservo.scenario import load_scenario
from shapeservo.servo import simulate
from shapeservo.sim.setup import build_setup
from shapeservo.sim.world import equilibrium

NAME = "a4-sheet-mujoco"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--mm", type=float, default=1.0, help="how far each desired patch is moved (mm)")
    a = ap.parse_args()
    nominal = load_scenario(NAME).desired.patches
    xl, xr = nominal["left"][0, 3], nominal["right"][0, 3]
    y, z, d = nominal["left"][1, 3], nominal["left"][2, 3], a.mm / 1000
    variants = {
        "stance widened (both outwards)": ([xl - d, y, z], [xr + d, y, z]),
        "stance narrowed (both inwards)": ([xl + d, y, z], [xr - d, y, z]),
        "both along +x": ([xl + d, y, z], [xr + d, y, z]),
        "both up (+z)": ([xl, y, z + d], [xr, y, z + d]),
        "both along +y": ([xl, y + d, z], [xr, y + d, z]),
    }
    print(f"{NAME}, seed {a.seed}, desired patches moved by {a.mm:g} mm")
    print("| variant | converged | iterations | final max error (mm) |")
    print("|---|---|---:|---:|")
    widened = None
    for label, (left, right) in variants.items():
        s = load_scenario(
            NAME, overrides={"desired": {"patches": {"left": {"position": left}, "right": {"position": right}}}}
        )
        st = build_setup(s)
        r = simulate(s, seed=a.seed, iterations=a.iterations, setup=st)
        print(f"| {label} | {r.converged} | {r.iterations} | {r.final_max_servo_error_mm:.2f} |")
        if widened is None:
            widened = (s, st, r)
    s, st, r = widened
    end = r.trajectory["true"][-1]
    again = equilibrium(
        "mujoco",
        template=st.true_template,
        camera=st.camera,
        camera_from_world=s.camera_from_world,
        start_shape=end,
        pinned_ids=st.pinned_ids,
        patch_groups=st.patch_groups,
        known_points=st.known_points(st.q_desired),
        config=s.world,
    )
    mm = lambda p, q: float(np.linalg.norm(p - q, axis=1).max() * 1000)  # noqa: E731
    print(
        f"widened stance: the world relaxed again from the loop's end, grippers at the desired poses, ends "
        f"{mm(again, end):.2f} mm from the loop's end and {mm(again, st.desired_shape):.2f} mm from the desired shape"
    )


if __name__ == "__main__":
    main()
