"""A world: a vector map, an ego trajectory through it and the camera rig that films it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from insmapper_ros.rig import Rig
from insmapper_ros.vector_map import VectorMap


@dataclass(frozen=True)
class EgoPose:
    """The vehicle pose at one instant.

    Attributes:
        stamp_ns: time in nanoseconds (sensor time; bags use it as log time).
        map_from_base: (4, 4) float64 ``map <- base_link``.
    """

    stamp_ns: int
    map_from_base: np.ndarray


@dataclass(frozen=True)
class World:
    """Everything needed to render frames and ground truth along a drive.

    Attributes:
        name: scene name.
        vector_map: the map in the global ``map`` frame.
        poses: ego poses in time order (keyframes, one per sample).
        rig: the camera rig mounted on the vehicle.
        ground_height: optional function (N, 2) global x, y -> (N,) ground z in metres;
            ``None`` means flat ground at z = 0.
    """

    name: str
    vector_map: VectorMap
    poses: tuple[EgoPose, ...]
    rig: Rig
    ground_height: Callable[[np.ndarray], np.ndarray] | None = None
