"""``sensor_msgs/CameraInfo`` <-> pinhole intrinsics of a rectified camera."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from msg_conversions.errors import ConversionError
from msg_conversions.image import DEFAULT_MAX_PIXELS
from msg_conversions.time import make_header
from msg_conversions.types import MessageTypes

RECTIFIED_MODELS = ('', 'none', 'plumb_bob', 'rational_polynomial', 'equidistant')
# Plausible pinhole intrinsics, relative to the larger image side S: focal lengths in
# [S / 100, 100 S] (a fisheye rectified to pinhole is about 0.2 S, a long telephoto 10 S), the
# principal point within one image size of the image. Beyond these a K is a fault, not a lens.
FOCAL_RANGE = (0.01, 100.0)


@dataclass(frozen=True)
class Intrinsics:
    """Intrinsics of one rectified camera.

    Attributes:
        matrix: (3, 3) float64 K in pixels.
        width: image width in pixels.
        height: image height in pixels.
    """

    matrix: np.ndarray
    width: int
    height: int


def camera_info_to_intrinsics(msg: Any, max_pixels: int = DEFAULT_MAX_PIXELS) -> Intrinsics:
    """CameraInfo -> :class:`Intrinsics`.

    Args:
        msg: the CameraInfo.
        max_pixels: largest accepted ``width * height`` (images are decoded at this size).

    Raises:
        ConversionError: for a zero image size or one over ``max_pixels``; a K that is not
            finite, has a last row other than [0, 0, 1], or implausible focal lengths or
            principal point (see :data:`FOCAL_RANGE`); or distortion: the images must be
            rectified, so the model must be ``none`` (or empty), or a known model with
            all-zero coefficients.
    """
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        raise ConversionError(f'CameraInfo image size is zero: {width}x{height}')
    if width * height > max_pixels:
        raise ConversionError(f'CameraInfo image size {width}x{height} is over the limit of '
                              f'{max_pixels} pixels')
    k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
    if k.size != 9:
        raise ConversionError(f'CameraInfo k has {k.size} values, expected 9')
    matrix = k.reshape(3, 3)
    if not np.all(np.isfinite(matrix)):
        raise ConversionError(f'CameraInfo k is not finite: {matrix.tolist()}')
    if matrix[2].tolist() != [0.0, 0.0, 1.0]:
        raise ConversionError(f'CameraInfo k last row must be [0, 0, 1], got {matrix[2].tolist()}')
    fx, fy, cx, cy = matrix[0, 0], matrix[1, 1], matrix[0, 2], matrix[1, 2]
    if fx <= 0 or fy <= 0:
        raise ConversionError(f'CameraInfo focal lengths must be positive, got fx={fx} fy={fy}')
    side = max(width, height)
    lo, hi = FOCAL_RANGE[0] * side, FOCAL_RANGE[1] * side
    if not (lo <= fx <= hi and lo <= fy <= hi):
        raise ConversionError(f'CameraInfo focal lengths fx={fx} fy={fy} are implausible for a '
                              f'{width}x{height} image (expected {lo:g} to {hi:g} pixels)')
    if not (-width <= cx <= 2 * width and -height <= cy <= 2 * height):
        raise ConversionError(f'CameraInfo principal point cx={cx} cy={cy} is implausible for a '
                              f'{width}x{height} image (more than one image size outside it)')
    model = str(msg.distortion_model).lower()
    d = np.asarray(msg.d, dtype=np.float64).reshape(-1)
    if model not in RECTIFIED_MODELS:
        raise ConversionError(f'CameraInfo distortion model {msg.distortion_model!r} unknown; '
                              'images must be rectified (model none)')
    if d.size and (not np.all(np.isfinite(d)) or np.any(d != 0.0)):
        raise ConversionError(f'CameraInfo has non-zero distortion {d.tolist()} '
                              f'({msg.distortion_model!r}); images must be rectified')
    return Intrinsics(matrix=matrix.copy(), width=width, height=height)


def intrinsics_to_camera_info_msg(matrix: np.ndarray, width: int, height: int,
                                  types: MessageTypes, stamp_ns: int, frame_id: str) -> Any:
    """Intrinsics -> CameraInfo of a rectified camera (``plumb_bob`` with zero distortion).

    ``r`` is identity and ``p`` = [K | 0], as for a rectified monocular camera.
    """
    k = np.asarray(matrix, dtype=np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ConversionError(f'invalid intrinsics matrix {k.tolist()}')
    if int(width) <= 0 or int(height) <= 0:
        raise ConversionError(f'invalid image size {width}x{height}')
    p = np.zeros((3, 4))
    p[:, :3] = k
    rosbags = types.backend == 'rosbags'

    def arr(values: np.ndarray) -> Any:
        flat = np.asarray(values, dtype=np.float64).reshape(-1)
        return flat if rosbags else flat.tolist()

    return types.make('sensor_msgs/msg/CameraInfo', header=make_header(types, stamp_ns, frame_id),
                      height=int(height), width=int(width), distortion_model='plumb_bob',
                      d=arr(np.zeros(5)), k=arr(k), r=arr(np.eye(3)), p=arr(p))
