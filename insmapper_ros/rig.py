"""Camera rigs: per camera intrinsics, image size and ``base_link <- optical`` extrinsics.

The built-in rigs (nuScenes, Argoverse 2 ring) live in :mod:`insmapper_ros.data.builtin_rigs`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insmapper_ros.errors import CalibrationError

# ROS camera names of the nuScenes rig, in the model's camera order (docs/spec/model.md section 2).
NUSCENES_CAMERAS: tuple[str, ...] = (
    'cam_front', 'cam_front_right', 'cam_front_left',
    'cam_back', 'cam_back_left', 'cam_back_right',
)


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
        """Validate shapes and finiteness, naming the camera on failure."""
        k = np.asarray(self.intrinsics, dtype=np.float64)
        t = np.asarray(self.base_from_optical, dtype=np.float64)
        if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise CalibrationError(f'camera {self.name!r}: invalid intrinsics {k.tolist()}')
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise CalibrationError(f'camera {self.name!r}: invalid base_from_optical {t.tolist()}')
        if self.width <= 0 or self.height <= 0:
            raise CalibrationError(
                f'camera {self.name!r}: invalid image size {self.width}x{self.height}')
        object.__setattr__(self, 'intrinsics', k)
        object.__setattr__(self, 'base_from_optical', t)

    @property
    def optical_frame(self) -> str:
        """TF frame id of the camera's optical frame."""
        return f'{self.name}_optical'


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
