"""The ground a camera sees, as a plane: flat ``z = 0`` or fitted to a ground height function.

A plane keeps the image -> ground mapping a homography (one ``cv2.warpPerspective`` per texture
level in :mod:`insmapper_ros.render.renderer`). With a height function the plane is a per-camera
least-squares fit over the ground its rays hit: slopes are kept, curvature within one camera's
view is not.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

GroundHeight = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class GroundPlane:
    """Ground plane ``normal . p = offset`` in the ``map`` frame, unit normal with z > 0."""

    normal: np.ndarray
    offset: float


def intersect_plane(origin: np.ndarray, dirs: np.ndarray,
                    plane: GroundPlane) -> tuple[np.ndarray, ...]:
    """Ray-plane hits: (N, 3) ``dirs`` from ``origin`` -> (hit points (N, 3), t (N,), ok (N,))."""
    denom = dirs @ plane.normal
    num = plane.offset - origin @ plane.normal
    ok = denom < -1e-6
    t = np.where(ok, num / np.where(ok, denom, -1.0), 0.0)
    ok &= t > 0
    return origin + t[:, None] * dirs, t, ok


def fit_ground_plane(ground_height: GroundHeight, ego_xy: np.ndarray, origin: np.ndarray,
               dirs: np.ndarray, max_distance_m: float) -> GroundPlane:
    """Least-squares ground plane under the rays of one camera.

    Starts from the level plane at the height under the ego, intersects the rays with it, fits
    z = c0 + c1 x + c2 y through the ground height at the hits within ``max_distance_m`` (and
    under the ego), and repeats once with the fitted plane.

    Args:
        ground_height: (N, 2) map x, y -> (N,) ground z, metres.
        ego_xy: (2,) ego position, ``map`` frame.
        origin: (3,) camera centre, ``map`` frame.
        dirs: (N, 3) sample ray directions, ``map`` frame.
        max_distance_m: hits farther along the ray are ignored.

    Returns:
        The fitted plane; the last plane the camera is above when a fit would put it below.
    """
    z_ego = float(np.asarray(ground_height(ego_xy[None, :]), dtype=np.float64).reshape(-1)[0])
    plane = GroundPlane(np.array([0.0, 0.0, 1.0]), z_ego)
    for _ in range(2):
        hits, t, ok = intersect_plane(origin, dirs, plane)
        ok &= t * np.linalg.norm(dirs, axis=1) < max_distance_m
        xy = np.concatenate([ego_xy[None, :], hits[ok, :2]])
        if len(xy) < 4:
            break
        z = np.asarray(ground_height(xy), dtype=np.float64).reshape(-1)
        # z = c0 + c1 (x - ex) + c2 (y - ey), centred on the ego for conditioning.
        design = np.column_stack([np.ones(len(xy)), xy - ego_xy])
        coef = np.linalg.lstsq(design, z, rcond=None)[0]
        normal = np.array([-coef[1], -coef[2], 1.0])
        scale = np.linalg.norm(normal)
        candidate = GroundPlane(normal / scale, (coef[0] - coef[1:] @ ego_xy) / scale)
        if candidate.offset - origin @ candidate.normal >= 0:
            break  # the camera would be under the fitted plane: keep the previous one
        plane = candidate
    return plane


FLAT_GROUND = GroundPlane(np.array([0.0, 0.0, 1.0]), 0.0)
