"""A vector map in a global frame: the one input every ground-truth and rendering path shares.

Every map source (nuScenes map expansion, Argoverse 2 JSON, procedural worlds) is turned into a
:class:`VectorMap`; ground truth (:mod:`insmapper_ros.data.ground_truth`) and the renderer
(:mod:`insmapper_ros.render.renderer`) read only this. Coordinates are metres in the map's global
frame (``map`` in ROS terms), x, y on the ground plane.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class PaintedLine:
    """A painted lane or road divider.

    Attributes:
        points: (N, 2) float64 polyline, global frame, metres.
        style: ``'solid'`` or ``'dashed'``.
        color: ``'white'`` or ``'yellow'``.
        double: True for a double line (two parallel strokes).
    """

    points: np.ndarray
    style: str = 'solid'
    color: str = 'white'
    double: bool = False


@dataclass(frozen=True)
class Lane:
    """A lane (or lane connector) centre path, a node of the lane graph.

    Attributes:
        id: unique id within the map.
        centerline: (N, 2) float64 centre path in driving direction, global frame, metres.
        successors: ids of lanes that continue this one.
        predecessors: ids of lanes that lead into this one.
    """

    id: str
    centerline: np.ndarray
    successors: tuple[str, ...] = ()
    predecessors: tuple[str, ...] = ()


@dataclass(frozen=True)
class VectorMap:
    """The map layers ground truth and rendering need.

    Attributes:
        name: map / location name.
        dividers: painted lane and road dividers (ground-truth class ``divider``).
        crossings: pedestrian crossing polygons, each (N, 2) exterior ring, not closed.
        drivable_areas: polygons whose union is the drivable surface (class ``boundary``),
            each (N, 2) exterior ring, not closed.
        lanes: lane graph (class ``centerline``).
    """

    name: str
    dividers: tuple[PaintedLine, ...] = ()
    crossings: tuple[np.ndarray, ...] = ()
    drivable_areas: tuple[np.ndarray, ...] = ()
    lanes: tuple[Lane, ...] = field(default=())
