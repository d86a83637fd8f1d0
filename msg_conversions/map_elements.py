"""Map elements: core :class:`MapElement` <-> ``insmapper_msgs/MapElementArray``, -> markers.

Markers are ``visualization_msgs/MarkerArray`` for people (docs/spec/ros.md section 2).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from insmapper_ros.map_element import CLASS_NAMES, MapElement
from msg_conversions.errors import ConversionError
from msg_conversions.time import make_header
from msg_conversions.types import MessageTypes

# RGBA per class, as in the paper's figures: divider red, ped_crossing blue, boundary green,
# centerline pink.
CLASS_COLORS: dict[str, tuple[float, float, float, float]] = {
    'divider': (1.0, 0.0, 0.0, 1.0),
    'ped_crossing': (0.0, 0.0, 1.0, 1.0),
    'boundary': (0.0, 0.8, 0.0, 1.0),
    'centerline': (1.0, 0.41, 0.71, 1.0),
}
MARKER_LINE_WIDTH_M = 0.15


def _points_msgs(points_m: np.ndarray, types: MessageTypes) -> list[Any]:
    """(P, >= 2) float64 -> P ``geometry_msgs/Point`` (z = 0).

    The class is looked up once and ``tolist()`` makes the Python floats in one call: 1.8x
    faster than :meth:`MessageTypes.make` with ``float()`` per coordinate (a 50-element output
    holds about 1,000 points).
    """
    point = types.msg('geometry_msgs/msg/Point')
    return [point(x=x, y=y, z=0.0) for x, y in points_m[:, :2].tolist()]


def _check_category(index: int, category: int) -> int:
    """``category`` as an int; ConversionError naming element ``index`` if it is no class."""
    if not 0 <= int(category) < len(CLASS_NAMES):
        raise ConversionError(f'element {index}: unknown category {category}')
    return int(category)


def _check_element(index: int, element: MapElement) -> np.ndarray:
    points = np.asarray(element.points_m, dtype=np.float64)
    _check_category(index, element.category)
    if points.ndim != 2 or points.shape[1] < 2 or len(points) < 2:
        raise ConversionError(f'element {index}: points must be (P >= 2, 2), got {points.shape}')
    if not np.all(np.isfinite(points)):
        raise ConversionError(f'element {index}: non-finite points')
    if not (np.isfinite(element.score) and 0.0 <= element.score <= 1.0):
        raise ConversionError(f'element {index}: score {element.score} outside [0, 1]')
    return points


def elements_to_msg(elements: list[MapElement], types: MessageTypes, stamp_ns: int,
                    frame_id: str = 'base_link', processing_time_ms: float = 0.0) -> Any:
    """Elements -> ``insmapper_msgs/msg/MapElementArray`` (ids are indices in the list)."""
    items = []
    for index, element in enumerate(elements):
        points = _check_element(index, element)
        if element.frame_id != frame_id:
            raise ConversionError(f'element {index} is in frame {element.frame_id!r}, '
                                  f'message frame is {frame_id!r}')
        items.append(types.make('insmapper_msgs/msg/MapElement', id=index,
                                category=int(element.category), score=float(element.score),
                                closed=bool(element.closed),
                                points=_points_msgs(points, types)))
    return types.make('insmapper_msgs/msg/MapElementArray',
                      header=make_header(types, stamp_ns, frame_id),
                      processing_time_ms=float(processing_time_ms), elements=items)


def msg_to_elements(msg: Any) -> list[MapElement]:
    """``MapElementArray`` -> elements (points (P, 2) float64 in ``header.frame_id``)."""
    out = []
    for index, item in enumerate(msg.elements):
        category = _check_category(index, item.category)
        points = np.array([[p.x, p.y] for p in item.points], dtype=np.float64).reshape(-1, 2)
        out.append(MapElement(category=category, points_m=points,
                              score=float(item.score), closed=bool(item.closed),
                              frame_id=str(msg.header.frame_id)))
    return out


def elements_to_markers(elements: list[MapElement], types: MessageTypes, stamp_ns: int,
                        frame_id: str = 'base_link') -> Any:
    """Elements -> ``MarkerArray``: one DELETEALL, then one LINE_STRIP per element.

    ``ns`` is the class name, ``id`` the element's index, colours as :data:`CLASS_COLORS`.
    """
    entries = []
    for index, element in enumerate(elements):
        points = _check_element(index, element)
        entries.append((index, int(element.category), _points_msgs(points, types)))
    return _marker_array(types, make_header(types, stamp_ns, frame_id), entries)


def map_msg_to_markers(msg: Any, types: MessageTypes) -> Any:
    """A ``MapElementArray`` -> the ``MarkerArray`` :func:`elements_to_markers` makes of it.

    The markers share the message's header and point objects instead of building new ones
    (the node's markers after its map, 3x faster for 50 elements); do not change the message
    afterwards.
    """
    entries = [(int(item.id), int(item.category), item.points) for item in msg.elements]
    return _marker_array(types, msg.header, entries)


def _marker_array(types: MessageTypes, header: Any,
                  entries: list[tuple[int, int, list[Any]]]) -> Any:
    """DELETEALL, then a LINE_STRIP per (id, category, points) of ``entries``."""
    marker_cls = types.msg('visualization_msgs/msg/Marker')
    markers = [types.make('visualization_msgs/msg/Marker', header=header,
                          action=marker_cls.DELETEALL)]
    identity = types.make('geometry_msgs/msg/Pose', orientation=types.make(
        'geometry_msgs/msg/Quaternion', x=0.0, y=0.0, z=0.0, w=1.0))
    for marker_id, category, points in entries:
        name = CLASS_NAMES[_check_category(marker_id, category)]
        r, g, b, a = CLASS_COLORS[name]
        markers.append(types.make(
            'visualization_msgs/msg/Marker', header=header, ns=name, id=marker_id,
            type=marker_cls.LINE_STRIP, action=marker_cls.ADD, pose=identity,
            scale=types.make('geometry_msgs/msg/Vector3', x=MARKER_LINE_WIDTH_M, y=0.0, z=0.0),
            color=types.make('std_msgs/msg/ColorRGBA', r=r, g=g, b=b, a=a),
            points=points))
    return types.make('visualization_msgs/msg/MarkerArray', markers=markers)
