"""The map element: one vectorized instance of the HD map, as the core passes it around.

Classes follow MapTR's order with MapTRv2's centerline index (docs/spec/model.md section 2) and the
``insmapper_msgs/MapElement`` constants.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

CLASS_NAMES: tuple[str, ...] = ('divider', 'ped_crossing', 'boundary', 'centerline')


class Category(IntEnum):
    """Map element class ids, equal to the ``insmapper_msgs/MapElement`` constants."""

    DIVIDER = 0
    PED_CROSSING = 1
    BOUNDARY = 2
    CENTERLINE = 3


@dataclass(frozen=True)
class MapElement:
    """One map instance.

    Attributes:
        category: class id, a :class:`Category` value.
        points_m: (P, 2) float64 x, y in metres in ``frame_id`` (P >= 2). For a closed element
            the first point equals the last.
        score: confidence in [0, 1]; 1.0 for ground truth.
        closed: True for a polygon ring.
        frame_id: frame of ``points_m``, ``base_link`` unless stated.
    """

    category: int
    points_m: np.ndarray
    score: float = 1.0
    closed: bool = False
    frame_id: str = field(default='base_link')

    @property
    def class_name(self) -> str:
        """Name of the category, e.g. ``'divider'``."""
        return CLASS_NAMES[self.category]
