"""Ground plane under a camera: exact on planar ground, safe when the fit would fail."""

import numpy as np

from insmapper_ros.render.ground_plane import GroundPlane, fit_ground_plane, intersect_plane


def rays_ahead():
    # A fan of rays looking forward and down from a camera 1.5 m up.
    a, b = np.meshgrid(np.linspace(-0.7, 0.7, 9), np.linspace(0.02, 0.5, 7))
    return np.stack([np.ones(a.size), -a.ravel(), -b.ravel()], axis=1)  # map x fwd, z up


def test_fit_recovers_a_sloped_plane():
    def height(xy):
        return 50.0 + 0.03 * xy[:, 0] - 0.02 * xy[:, 1]

    ego = np.array([10.0, -5.0])
    origin = np.array([10.5, -5.0, height(ego[None])[0] + 1.5])
    plane = fit_ground_plane(height, ego, origin, rays_ahead(), max_distance_m=40.0)
    points = np.array([[0.0, 0.0], [30.0, 4.0], [-7.0, 12.0]])
    on_plane = (plane.offset - points @ plane.normal[:2]) / plane.normal[2]
    np.testing.assert_allclose(on_plane, height(points), atol=1e-9)
    assert abs(np.linalg.norm(plane.normal) - 1.0) < 1e-12 and plane.normal[2] > 0


def test_fit_keeps_the_camera_above_the_ground():
    def cliff(xy):  # a wall of ground rising far above the camera ahead
        return np.where(xy[:, 0] > 3.0, 100.0, 0.0)

    origin = np.array([0.0, 0.0, 1.5])
    plane = fit_ground_plane(cliff, np.zeros(2), origin, rays_ahead(), max_distance_m=40.0)
    assert origin @ plane.normal > plane.offset


def test_intersect_plane_misses_upward_rays():
    flat = GroundPlane(np.array([0.0, 0.0, 1.0]), 0.0)
    dirs = np.array([[1.0, 0.0, -0.5], [1.0, 0.0, 0.5], [1.0, 0.0, 0.0]])
    hits, t, ok = intersect_plane(np.array([0.0, 0.0, 1.5]), dirs, flat)
    assert ok.tolist() == [True, False, False]
    np.testing.assert_allclose(hits[0], [3.0, 0.0, 0.0])
    assert t[0] == 3.0
