"""Polyline helpers shared by ground truth, map sources and procedural worlds.

All functions take and return (N, 2) float64 arrays of x, y in metres (any one frame); none
changes the frame.
"""

from __future__ import annotations

import numpy as np


def drop_repeated_points(points: np.ndarray, tol_m: float = 1e-9) -> np.ndarray:
    """Remove consecutive points closer than ``tol_m`` (keeps the first of each run).

    Args:
        points: (N, 2) polyline.
        tol_m: distance below which two consecutive points count as the same, metres.

    Returns:
        (M, 2) float64 polyline, M <= N, with no zero-length segment.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 2:
        return points.copy()
    step = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], step > tol_m])
    return points[keep]


def polyline_length(points: np.ndarray) -> float:
    """Total arc length of an (N, 2) polyline in metres (0 for fewer than 2 points)."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def resample_polyline(points: np.ndarray, n_points: int) -> np.ndarray:
    """Resample a polyline to ``n_points`` points evenly spaced along its arc length.

    The first and last input points are kept exactly, so a closed ring (first == last) stays
    closed. This is shapely's ``LineString.interpolate`` at ``linspace(0, length, n_points)``, as
    MapTR samples its instances, written in numpy.

    Args:
        points: (N, 2) polyline, N >= 1.
        n_points: number of output points, >= 2.

    Returns:
        (n_points, 2) float64. A polyline of zero length gives n_points copies of its point.

    Raises:
        ValueError: when ``n_points < 2`` or ``points`` is empty or not (N, 2).
    """
    points = np.asarray(points, dtype=np.float64)
    if n_points < 2:
        raise ValueError(f'n_points must be >= 2, got {n_points}')
    if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
        raise ValueError(f'points must be (N, 2) with N >= 1, got shape {points.shape}')
    clean = drop_repeated_points(points)
    if len(clean) < 2:
        return np.repeat(points[:1], n_points, axis=0)
    step = np.linalg.norm(np.diff(clean, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(step)])
    target = np.linspace(0.0, cum[-1], n_points)
    out = np.stack([np.interp(target, cum, clean[:, 0]), np.interp(target, cum, clean[:, 1])],
                   axis=1)
    out[0] = points[0]
    out[-1] = points[-1]
    return out


def resample_by_spacing(points: np.ndarray, spacing_m: float) -> np.ndarray:
    """Resample a polyline to points about ``spacing_m`` apart (end points kept).

    Args:
        points: (N, 2) polyline.
        spacing_m: wanted distance between consecutive points, metres, > 0.

    Returns:
        (M, 2) float64 with M = max(2, ceil(length / spacing_m) + 1).
    """
    if spacing_m <= 0:
        raise ValueError(f'spacing_m must be > 0, got {spacing_m}')
    length = polyline_length(points)
    n_points = max(2, int(np.ceil(length / spacing_m)) + 1)
    return resample_polyline(points, n_points)


def offset_polyline(points: np.ndarray, offset_m: float) -> np.ndarray:
    """Offset a polyline sideways by ``offset_m`` (positive = to the left of travel).

    Uses per-vertex normals averaged from the adjacent segments; good for smooth curves whose
    radius is well above ``|offset_m|`` (the procedural roads), not a general buffer.

    Args:
        points: (N, 2) polyline with N >= 2 and no repeated consecutive points.
        offset_m: lateral offset in metres.

    Returns:
        (N, 2) float64 offset polyline.
    """
    points = np.asarray(points, dtype=np.float64)
    tangent = np.gradient(points, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return points + offset_m * normal


def is_closed(points: np.ndarray, tol_m: float = 1e-6) -> bool:
    """True when an (N, 2) polyline with N >= 3 ends where it starts (within ``tol_m``)."""
    points = np.asarray(points)
    return len(points) >= 3 and bool(np.linalg.norm(points[0] - points[-1]) <= tol_m)
