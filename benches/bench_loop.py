"""Per-stage timing of one servo-loop iteration (tracking + control + IK of every arm, no world relaxation).

Usage: python benches/bench_loop.py [SCENARIO] [--iterations N] [--seed S]
"""

from __future__ import annotations

import argparse

from shapeservo.scenario import load_scenario
from shapeservo.servo import simulate


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("scenario", nargs="?", default="a4-sheet")
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    s = load_scenario(a.scenario)
    # a tolerance of ~0 keeps the loop running for all iterations (timing, not accuracy)
    from dataclasses import replace

    s = replace(s, tolerance_mm=1e-9)
    r = simulate(s, seed=a.seed, iterations=a.iterations)
    print(
        f"{a.scenario}: {r.iterations} iterations, {len(s.arms)} arm(s), "
        f"final servo {r.final_max_servo_error_mm:.3f} mm"
    )
    print(f"  tracking  median {r.tracking_ms_median:7.3f} ms")
    print(f"  control   median {r.control_ms_median:7.3f} ms")
    print(f"  IK (all)  median {r.ik_ms_median:7.3f} ms")
    print(f"  loop      median {r.loop_ms_median:7.3f} ms  (target <= 5 ms)")
    print(f"  relax     median {r.relax_ms_median:7.3f} ms  (world simulation, not part of the loop)")


if __name__ == "__main__":
    main()
