"""Camera rigs: per camera intrinsics, image size and ``base_link <- optical`` extrinsics.

The one home of the default camera order (:func:`default_camera_order`) and of calibration
validity (:func:`check_intrinsics`, :func:`check_extrinsics`, which :class:`CameraModel` and
the model's frame check both use). The built-in rigs (nuScenes, Argoverse 2 ring) live in
:mod:`insmapper_ros.data.builtin_rigs`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from insmapper_ros.errors import CalibrationError
from insmapper_ros.topics import optical_frame

# ROS camera names of the nuScenes rig, in the model's camera order (docs/spec/model.md section 2).
NUSCENES_CAMERAS: tuple[str, ...] = (
    'cam_front', 'cam_front_right', 'cam_front_left',
    'cam_back', 'cam_back_left', 'cam_back_right',
)

# ROS camera names of the Argoverse 2 ring, in model order: front centre (the reference) first.
AV2_RING_CAMERAS: tuple[str, ...] = (
    'ring_front_center', 'ring_front_right', 'ring_front_left', 'ring_rear_left',
    'ring_rear_right', 'ring_side_left', 'ring_side_right',
)

# Largest |R R^T - I| entry of a rigid base_from_optical (float32 calibrations pass).
_ORTHONORMAL_TOL = 1e-3


def default_camera_order(cameras: Iterable[str]) -> tuple[str, ...]:
    """The model order of a set of camera names, when nothing configures one.

    The nuScenes cameras in :data:`NUSCENES_CAMERAS` order, then the Argoverse 2 ring in
    :data:`AV2_RING_CAMERAS` order, then any other camera sorted by name. A built-in rig's
    reference camera (``cam_front``, ``ring_front_center``) therefore comes first.

    Args:
        cameras: camera names (any order; duplicates are dropped).

    Returns:
        The names in default order.
    """
    rank = {c: i for i, c in enumerate(NUSCENES_CAMERAS + AV2_RING_CAMERAS)}
    return tuple(sorted(set(cameras), key=lambda c: (rank.get(c, len(rank)), c)))


def check_intrinsics(camera: str | int, intrinsics: np.ndarray) -> np.ndarray:
    """A rectified pinhole K, checked.

    Args:
        camera: the camera's name or index, for the error message.
        intrinsics: (3, 3) K in pixels.

    Returns:
        (3, 3) float64 K.

    Raises:
        CalibrationError: K is not a finite 3x3 matrix with ``fx, fy > 0`` and last row
            ``[0, 0, 1]``; the message names the camera and the value.
    """
    k = np.asarray(intrinsics, dtype=np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError(f'camera {camera!r}: invalid intrinsics {k.tolist()}')
    if k[2].tolist() != [0.0, 0.0, 1.0]:
        raise CalibrationError(f'camera {camera!r}: intrinsics last row must be [0, 0, 1], '
                               f'got {k[2].tolist()}')
    return k


def check_extrinsics(camera: str | int, base_from_optical: np.ndarray) -> np.ndarray:
    """A ``base_link <- optical`` transform, checked to be finite and rigid.

    Args:
        camera: the camera's name or index, for the error message.
        base_from_optical: (4, 4) homogeneous transform.

    Returns:
        (4, 4) float64 transform.

    Raises:
        CalibrationError: not a finite 4x4 matrix, or not rigid (last row ``[0, 0, 0, 1]``, an
            orthonormal rotation with determinant +1); the message names the camera and value.
    """
    t = np.asarray(base_from_optical, dtype=np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise CalibrationError(f'camera {camera!r}: invalid base_from_optical {t.tolist()}')
    rotation = t[:3, :3]
    if (t[3].tolist() != [0.0, 0.0, 0.0, 1.0]
            or np.abs(rotation @ rotation.T - np.eye(3)).max() > _ORTHONORMAL_TOL
            or np.linalg.det(rotation) < 0):
        raise CalibrationError(f'camera {camera!r}: base_from_optical is not a rigid '
                               f'transform: {t.tolist()}')
    return t


@dataclass(frozen=True)
class CameraModel:
    """A rectified pinhole camera.

    Attributes:
        name: ROS camera name, e.g. ``cam_front``; its optical frame is ``<name>_optical``.
        intrinsics: (3, 3) float64 K in pixels.
        width: image width in pixels.
        height: image height in pixels.
        base_from_optical: (4, 4) float64 transform ``base_link <- <name>_optical``.
    """

    name: str
    intrinsics: np.ndarray
    width: int
    height: int
    base_from_optical: np.ndarray

    def __post_init__(self) -> None:
        """Validate K, the extrinsics and the image size, naming the camera on failure.

        Raises:
            CalibrationError: see :func:`check_intrinsics`, :func:`check_extrinsics`, or a
                non-positive image size.
        """
        k = check_intrinsics(self.name, self.intrinsics)
        t = check_extrinsics(self.name, self.base_from_optical)
        if self.width <= 0 or self.height <= 0:
            raise CalibrationError(
                f'camera {self.name!r}: invalid image size {self.width}x{self.height}')
        object.__setattr__(self, 'intrinsics', k)
        object.__setattr__(self, 'base_from_optical', t)

    @property
    def optical_frame(self) -> str:
        """TF frame id of the camera's optical frame, ``topics.optical_frame(name)``."""
        return optical_frame(self.name)


@dataclass(frozen=True)
class Rig:
    """An ordered set of cameras; the order is the model's camera order."""

    name: str
    cameras: tuple[CameraModel, ...]

    @property
    def camera_names(self) -> tuple[str, ...]:
        """Camera names in order."""
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> CameraModel:
        """Camera by name; raises :class:`CalibrationError` listing the known names."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise CalibrationError(f'no camera {name!r} in rig {self.name!r}; '
                               f'known: {list(self.camera_names)}')
