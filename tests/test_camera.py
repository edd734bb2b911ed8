"""Camera: lines of sight, projection, distortion, image bounds."""

from __future__ import annotations

import numpy as np
import pytest
from shapeservo import Camera, ShapeServoError

K = np.array([[600.0, 0.0, 320.0], [0.0, 590.0, 250.0], [0.0, 0.0, 1.0]])
DIST = [0.1, -0.05, 0.001, 0.001, 0.0]


def _pixels(rng: np.random.Generator, n: int = 300) -> np.ndarray:
    return rng.uniform([0.0, 0.0], [640.0, 480.0], (n, 2))


@pytest.mark.parametrize("dist", [None, DIST], ids=["pinhole", "distorted"])
def test_rays_are_unit_and_in_front(dist: list[float] | None, rng: np.random.Generator) -> None:
    cam = Camera(K, dist, (640, 480))
    rays = cam.rays(_pixels(rng))
    assert rays.shape == (300, 3) and rays.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-14)
    assert np.all(rays[:, 2] > 0)


@pytest.mark.parametrize("dist", [None, DIST], ids=["pinhole", "distorted"])
def test_project_of_points_on_rays_gives_back_the_pixels(dist: list[float] | None, rng: np.random.Generator) -> None:
    cam = Camera(K, dist, (640, 480))
    px = _pixels(rng)
    depth = rng.uniform(0.1, 5.0, (len(px), 1))
    back = cam.project(cam.rays(px) * depth)
    tol = 1e-9 if dist is None else 1e-4  # OpenCV undistorts iteratively
    np.testing.assert_allclose(back, px, atol=tol)


def test_pinhole_rays_match_the_inverse_intrinsics(rng: np.random.Generator) -> None:
    cam = Camera(K)
    px = _pixels(rng, 50)
    expected = np.column_stack([(px[:, 0] - 320.0) / 600.0, (px[:, 1] - 250.0) / 590.0, np.ones(50)])
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(cam.rays(px), expected, atol=1e-15)
    # the principal point looks straight down the optical axis
    np.testing.assert_allclose(cam.rays([[320.0, 250.0]]), [[0.0, 0.0, 1.0]], atol=1e-15)


def test_projection_is_the_pinhole_model(rng: np.random.Generator) -> None:
    cam = Camera(K)
    p = rng.uniform([-1, -1, 0.5], [1, 1, 3], (40, 3))
    expected = np.column_stack([600 * p[:, 0] / p[:, 2] + 320, 590 * p[:, 1] / p[:, 2] + 250])
    np.testing.assert_allclose(cam.project(p), expected, rtol=1e-13)


def test_distortion_changes_off_centre_pixels_only() -> None:
    plain, distorted = Camera(K), Camera(K, DIST)
    corner = np.array([[0.5, 0.4, 1.0]])
    shift = np.linalg.norm(distorted.project(corner) - plain.project(corner))
    assert shift > 1.0  # k1 = 0.1 moves an off-axis point by pixels
    centre = np.array([[0.0, 0.0, 2.0]])
    np.testing.assert_allclose(distorted.project(centre), plain.project(centre), atol=1e-9)


def test_all_zero_distortion_is_the_pinhole() -> None:
    assert Camera(K, [0, 0, 0, 0, 0]).dist is None
    assert Camera(K, DIST).dist is not None


def test_pinhole_constructor() -> None:
    cam = Camera.pinhole(600.0, 640, 480)
    np.testing.assert_array_equal(cam.K, [[600, 0, 320], [0, 600, 240], [0, 0, 1]])
    assert cam.size == (640, 480)
    assert cam.dist is None
    np.testing.assert_allclose(cam.K_inv @ cam.K, np.eye(3), atol=1e-15)


def test_in_image() -> None:
    cam = Camera(K, size=(640, 480))
    px = np.array([[0.0, 0.0], [639.9, 479.9], [640.0, 10.0], [10.0, 480.0], [-0.1, 5.0], [5.0, -0.1], [320, 240]])
    np.testing.assert_array_equal(cam.in_image(px), [True, True, False, False, False, False, True])
    assert cam.in_image(px).dtype == np.bool_
    # unknown size: everything counts as inside
    assert Camera(K).in_image(px).all()


def test_project_refuses_points_behind_the_camera() -> None:
    cam = Camera(K)
    with pytest.raises(ShapeServoError, match="behind the camera"):
        cam.project([[0.0, 0.0, 1.0], [0.1, 0.0, -0.5]])
    with pytest.raises(ShapeServoError, match="behind the camera"):
        cam.project([[0.0, 0.0, 0.0]])
