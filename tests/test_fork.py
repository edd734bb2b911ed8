"""The core in a process forked after it ran: Python's ``multiprocessing`` forks by default on Linux
(before Python 3.14), so a script that tracks in its main process and then hands work to a
``multiprocessing.Pool`` runs the core in a fork of a process whose thread pool (rayon's) had started.
The child's first from-scratch inference waited forever for the pool's threads, which a fork does not copy.
"""

from __future__ import annotations

import multiprocessing

import numpy as np
from shapeservo import ShapeTracker, Template
from shapeservo.synthetic import cylinder_bend, default_camera


def _infer_and_track() -> np.ndarray:
    """From scratch, then one tracking frame, on a 10,000-particle sheet (threaded constraint passes)."""
    template = Template.grid(100, 100, 0.297, 0.210)
    camera = default_camera()
    ids = np.arange(template.n)
    tracker = ShapeTracker(template, camera)
    tracker.initialize(camera.project(cylinder_bend(template.rest, 3.0)), ids)
    result = tracker.track(camera.project(cylinder_bend(template.rest, 4.0)), ids)
    return np.asarray(result.shape)


def test_a_forked_child_infers_and_tracks_after_its_parent_did() -> None:
    parent = _infer_and_track()  # starts rayon's pool here
    with multiprocessing.get_context("fork").Pool(1) as pool:
        child = pool.apply_async(_infer_and_track).get(timeout=60)  # hung: TimeoutError, the child terminated
    np.testing.assert_array_equal(child, parent)
