"""The frame a model's BEV is centred in, and the one conversion of cameras and predictions.

Our presets predict in ``base_link``. MapTR predicts in nuScenes' ``LIDAR_TOP`` frame (x right,
y forward, z up; ``pc_range`` [-15, -30, -2, 15, 30, 2]) and projects with ``lidar2img``. Our
rigs have no such sensor, so a ``maptr_*`` model runs in a *virtual* frame ``bev`` given by
``base_from_bev``:

- default: the nuScenes lidar pose on the nuScenes ego frame, translation
  (0.943713, 0, 1.84023) m, yaw -90 deg (``x_bev = -y_base``, ``y_bev = x_base``; the lidar2ego
  of the MapTR reference fixture; the real calibrations differ from it by < 1 deg and a few cm);
- configurable as numbers (``x y z yaw_deg [pitch_deg roll_deg]``, :func:`parse_pose`) or, in the
  node, from a TF frame.

:class:`BevFrame` holds one such pose and both conversions, for
:class:`~insmapper_ros.model.mapper.MapPredictor` and the evaluation
(:func:`~insmapper_ros.evaluation.predict.predict_dataset`) alike. The cameras' ``bev <- optical``
transforms are ``inv(base_from_bev) @ base_from_optical``, so the map depends only on
``base_from_bev`` and the rig, not on where the rig came from (a bag's ``/tf_static`` or a
calibration file). Predicted points (2D in the BEV frame, taken at z = 0 of that frame: MapTR's
lines carry no height) go to base_link with :func:`insmapper_ros.geometry.transform_points`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from insmapper_ros.errors import ConfigError
from insmapper_ros.geometry import invert_transform, make_transform, transform_points
from insmapper_ros.map_element import MapElement

NUSCENES_LIDAR_TRANSLATION_M = (0.943713, 0.0, 1.84023)
NUSCENES_LIDAR_YAW_DEG = -90.0


def pose_transform(x: float, y: float, z: float, yaw_deg: float, pitch_deg: float = 0.0,
                   roll_deg: float = 0.0) -> np.ndarray:
    """``base_link <- bev`` from a position (m) and Z-Y-X Euler angles (deg), (4, 4) float64."""
    cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    cp, sp = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
    cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    rotation = rz @ ry @ rx
    rotation[np.abs(rotation) < 1e-15] = 0.0  # cos(-90 deg) is 6e-17: keep exact axes
    return make_transform(rotation, (x, y, z))


def default_base_from_bev(bev_frame: str) -> np.ndarray:
    """The default ``base_link <- bev`` of a config's ``bev_frame``.

    Raises:
        ConfigError: for an unknown frame name.
    """
    if bev_frame == 'base_link':
        return np.eye(4)
    if bev_frame == 'nuscenes_lidar':
        return pose_transform(*NUSCENES_LIDAR_TRANSLATION_M, NUSCENES_LIDAR_YAW_DEG)
    raise ConfigError(f'bev_frame = {bev_frame!r} is not one of [base_link, nuscenes_lidar]')


def parse_pose(text: str) -> np.ndarray:
    """``'x y z yaw_deg [pitch_deg roll_deg]'`` (spaces or commas) -> ``base_link <- bev``.

    Raises:
        ConfigError: naming the text when it is not 4 or 6 finite numbers.
    """
    parts = text.replace(',', ' ').split()
    try:
        values = [float(p) for p in parts]
    except ValueError as err:
        raise ConfigError(f'BEV frame pose {text!r} is not numbers (x y z yaw_deg '
                          '[pitch_deg roll_deg])') from err
    if len(values) not in (4, 6) or not all(math.isfinite(v) for v in values):
        raise ConfigError(f'BEV frame pose {text!r} must be 4 or 6 finite numbers: x y z '
                          'yaw_deg [pitch_deg roll_deg]')
    return pose_transform(*values)


@dataclasses.dataclass(frozen=True, eq=False)
class BevFrame:
    """A model's BEV frame placed in ``base_link``: cameras into it, predictions out of it.

    Build it once per model (:meth:`default` or :meth:`from_pose`), not per frame.

    Attributes:
        base_from_bev: (4, 4) float64 ``base_link <- bev``.
        bev_from_base: (4, 4) float64, its inverse.
    """

    base_from_bev: np.ndarray
    bev_from_base: np.ndarray

    @classmethod
    def from_pose(cls, base_from_bev: np.ndarray) -> BevFrame:
        """The frame at ``base_from_bev``.

        Raises:
            ConfigError: when it is not a finite 4x4 transform (naming the value).
        """
        base_from_bev = np.asarray(base_from_bev, dtype=np.float64)
        if base_from_bev.shape != (4, 4) or not np.all(np.isfinite(base_from_bev)):
            raise ConfigError(f'base_from_bev must be a finite 4x4 transform, got '
                              f'{base_from_bev!r}')
        return cls(base_from_bev, invert_transform(base_from_bev))

    @classmethod
    def default(cls, bev_frame: str) -> BevFrame:
        """The default pose of a config's ``bev_frame`` (:func:`default_base_from_bev`).

        Raises:
            ConfigError: for an unknown frame name.
        """
        return cls.from_pose(default_base_from_bev(bev_frame))

    @property
    def is_base_link(self) -> bool:
        """Whether the BEV frame is ``base_link`` itself (both conversions are then no-ops)."""
        return bool(np.array_equal(self.base_from_bev, np.eye(4)))

    def cameras_to_bev(self, base_from_optical: Sequence[np.ndarray] | np.ndarray
                       ) -> Sequence[np.ndarray] | np.ndarray:
        """N (4, 4) ``base_link <- optical`` -> ``bev <- optical``.

        ``bev <- optical = bev <- base @ base <- optical``, per camera, in float64; in
        ``base_link`` the input is returned as given.
        """
        if self.is_base_link:
            return base_from_optical
        return [self.bev_from_base @ np.asarray(t, dtype=np.float64) for t in base_from_optical]

    def elements_to_base(self, elements: list[MapElement]) -> list[MapElement]:
        """Map elements in the BEV frame -> the same elements in ``base_link``."""
        if self.is_base_link:
            return [dataclasses.replace(e, frame_id='base_link') for e in elements]
        return [dataclasses.replace(e, points_m=transform_points(self.base_from_bev, e.points_m),
                                    frame_id='base_link') for e in elements]
