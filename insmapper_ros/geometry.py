"""Frames, ranges and rigid transforms, one function per conversion.

Conventions (REP-103): ``base_link`` is x forward, y left, z up, metres. Camera frames are
optical (z forward, x right, y down). A 4x4 matrix named ``a_from_b`` maps homogeneous points in
frame ``b`` to frame ``a``. Quaternions are (w, x, y, z) unless a name says ``xyzw``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BevRange:
    """The perception patch in ``base_link`` (docs/spec/model.md section 1), metres."""

    x_min: float = -30.0
    x_max: float = 30.0
    y_min: float = -15.0
    y_max: float = 15.0

    @property
    def size_m(self) -> tuple[float, float]:
        """(length along x, width along y) in metres."""
        return self.x_max - self.x_min, self.y_max - self.y_min


DEFAULT_RANGE = BevRange()


def points_m_to_norm(points_m: np.ndarray, bev_range: BevRange = DEFAULT_RANGE) -> np.ndarray:
    """Map (..., 2) x, y metres in ``base_link`` to [0, 1] over the range."""
    points_m = np.asarray(points_m, dtype=np.float64)
    lo = np.array([bev_range.x_min, bev_range.y_min])
    size = np.array(bev_range.size_m)
    return (points_m[..., :2] - lo) / size


def points_norm_to_m(points_norm: np.ndarray, bev_range: BevRange = DEFAULT_RANGE) -> np.ndarray:
    """Inverse of :func:`points_m_to_norm`: (..., 2) normalised -> metres."""
    points_norm = np.asarray(points_norm, dtype=np.float64)
    lo = np.array([bev_range.x_min, bev_range.y_min])
    size = np.array(bev_range.size_m)
    return points_norm[..., :2] * size + lo


def quaternion_to_rotation(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> 3x3 rotation matrix. The input is normalised first.

    Raises:
        ValueError: when the quaternion is non-finite or has zero norm.
    """
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(4)
    norm = float(np.linalg.norm(q))
    if not np.all(np.isfinite(q)) or norm < 1e-12:
        raise ValueError(f'invalid quaternion (w, x, y, z) = {q.tolist()}')
    w, x, y, z = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotation_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> unit quaternion (w, x, y, z) with w >= 0."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """3x3 rotation and 3-vector translation -> 4x4 float64 ``a_from_b``."""
    out = np.eye(4)
    out[:3, :3] = np.asarray(rotation, dtype=np.float64)
    out[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return out


def invert_transform(a_from_b: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform: ``a_from_b`` -> ``b_from_a``."""
    rotation = a_from_b[:3, :3]
    out = np.eye(4)
    out[:3, :3] = rotation.T
    out[:3, 3] = -rotation.T @ a_from_b[:3, 3]
    return out


def transform_points(a_from_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points, or to (N, 2) points taken at z = 0.

    Returns points with the same number of columns as the input.
    """
    points_b = np.asarray(points_b, dtype=np.float64)
    dims = points_b.shape[-1]
    xyz = points_b if dims == 3 else np.concatenate(
        [points_b, np.zeros(points_b.shape[:-1] + (1,))], axis=-1)
    out = xyz @ a_from_b[:3, :3].T + a_from_b[:3, 3]
    return out[..., :dims]
