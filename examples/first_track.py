"""A first shapeservo script: infer a bent A4 sheet from scratch, then track it from 3 matches and a gripped patch.

Run: ``python examples/first_track.py``. The truth is a sheet rolled around a cylinder (an exact
isometry) seen by a pinhole camera without noise, so the printed errors are the method's own.
"""

import numpy as np
import shapeservo as ss
from shapeservo.synthetic import cylinder_bend

template = ss.Template.grid(8, 10, 0.297, 0.210, bending=1.0)  # 80 particles, metres, β = 1
camera = ss.Camera([[600, 0, 320], [0, 600, 240], [0, 0, 1]], size=(640, 480))
truth = cylinder_bend(template.rest, 5.0, depth=0.5)  # rolled to a 0.2 m radius, 0.5 m away

tracker = ss.ShapeTracker(template, camera, max_iters=2000, solver_iters=2, eps=1e-5, damping=0.2)
ids = np.arange(template.n)
shape0 = tracker.initialize(camera.project(truth), ids)  # from scratch: every particle seen
print(f"from scratch: RMSE {1e3 * np.sqrt(np.mean(np.sum((shape0 - truth) ** 2, axis=1))):.2f} mm")

moved = cylinder_bend(template.rest, 6.0, depth=0.5)  # the sheet bends a little more
patch = np.array([30, 31, 40, 41])  # particles held by a gripper: positions known from its pose
result = tracker.track(camera.project(moved[:3]), ids[:3], known_ids=patch, known_points=moved[patch])
error_mm = 1e3 * np.sqrt(np.mean(np.sum((result.shape - moved) ** 2, axis=1)))
print(f"tracked from 3 matches + 4 gripped particles: RMSE {error_mm:.2f} mm after {result.iterations} iterations")
