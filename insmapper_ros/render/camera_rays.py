"""Per-camera constants of the renderer: the separable ray grid, vignetting, footprint terms.

Pinhole optical rays ``K^-1 (u, v, 1) = (a(u), b(v), 1)``, so any linear function of the ray in
another frame is a sum of a per-column and a per-row term (no per-pixel matrix products).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from insmapper_ros.errors import CalibrationError
from insmapper_ros.rig import CameraModel

ANISOTROPY = 0.25  # weight of the along-ray footprint in the level of detail (renderer._ground)
VIGNETTE = 0.25  # brightness lost at the image corners


@dataclass(frozen=True)
class CameraRays:
    """Per-camera constants, computed once per rig.

    Attributes:
        camera: the camera.
        ray_a: (W,) float32 optical ray x / z per pixel column, ``(u - cx) / fx``.
        ray_b: (H,) float32 optical ray y / z per pixel row, ``(v - cy) / fy``.
        ray_norm: (H, W) float32 length of the optical ray ``(a, b, 1)``.
        log_norm: (H, W) float32 ``(1 + ANISOTROPY) * log2(ray_norm)`` (level-of-detail term).
        vignette: (H, W, 3) uint8 lens fall-off, 255 at the principal point.
        focal_px: mean focal length in pixels.
    """

    camera: CameraModel
    ray_a: np.ndarray
    ray_b: np.ndarray
    ray_norm: np.ndarray
    log_norm: np.ndarray
    vignette: np.ndarray
    focal_px: float


def camera_rays(camera: CameraModel) -> CameraRays:
    """Precompute the ray grid of one camera.

    Raises:
        CalibrationError: for intrinsics with skew or a bottom row other than (0, 0, 1); the
            separable ray grid assumes neither.
    """
    k = camera.intrinsics
    if k[0, 1] != 0 or k[1, 0] != 0 or not np.array_equal(k[2], [0.0, 0.0, 1.0]):
        raise CalibrationError(f'camera {camera.name!r}: renderer needs a pinhole K without '
                               f'skew, got {k.tolist()}')
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    a = ((np.arange(camera.width) - cx) / fx).astype(np.float32)
    b = ((np.arange(camera.height) - cy) / fy).astype(np.float32)
    norm = np.sqrt(a[None, :] ** 2 + b[:, None] ** 2 + 1.0).astype(np.float32)
    du = (np.arange(camera.width, dtype=np.float32) - cx)[None, :]
    dv = (np.arange(camera.height, dtype=np.float32) - cy)[:, None]
    radius2 = (du ** 2 + dv ** 2) / (0.25 * (camera.width ** 2 + camera.height ** 2))
    fall_off = np.clip(255.0 * (1.0 - VIGNETTE * radius2), 0, 255).astype(np.uint8)
    log_norm = ((1.0 + ANISOTROPY) * np.log2(norm)).astype(np.float32)
    return CameraRays(camera, a, b, norm, log_norm,
                       cv2.cvtColor(fall_off, cv2.COLOR_GRAY2RGB), float(0.5 * (fx + fy)))
