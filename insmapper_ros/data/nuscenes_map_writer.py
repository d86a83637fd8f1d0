"""Write a :class:`VectorMap` as a nuScenes map expansion file (``maps/expansion/<loc>.json``).

The layout follows what ``nuscenes.map_expansion.map_api.NuScenesMap`` (devkit 1.2) reads:
geometric layers ``node`` / ``line`` / ``polygon``, the non-geometric polygon layers
(``drivable_area``, ``road_segment``, ``road_block``, ``lane``, ``ped_crossing``, ``walkway``,
``stop_line``, ``carpark_area``, ``lane_connector``), the line layers (``road_divider``,
``lane_divider``, ``traffic_light``), ``arcline_path_3`` and ``connectivity``, plus ``version``
(>= 1.3) and ``canvas_edge``.

How the map's layers are encoded (decoded again by :mod:`insmapper_ros.data.nuscenes_source`):

- drivable areas -> one ``polygon`` each, each a ``road_segment``; one ``drivable_area`` record
  lists them all.
- dividers -> ``road_divider`` for a double solid yellow line (nuScenes' road dividers separate
  opposite directions), ``lane_divider`` otherwise, its ``lane_divider_segments`` carrying the
  style as ``segment_type`` (``SINGLE_DASHED_WHITE``, ``DOUBLE_SOLID_YELLOW``, ...).
- crossings -> ``ped_crossing`` polygons.
- lanes -> ``lane`` or ``lane_connector`` (a lane is a connector when a predecessor forks or a
  successor merges, i.e. it lies in a junction). Their centre path becomes ``arcline_path_3``:
  one straight arcline path (shape ``LSL``, segment lengths ``[0, L, 0]``) per polyline segment,
  so ``discretize_lane`` reproduces the polyline exactly (its vertices are among the discretised
  points). Their polygon is the centre path buffered by :data:`LANE_HALF_WIDTH_M`, cut to the
  drivable union and inset by :data:`LANE_INSET_M` (1 cm), so adding lane polygons to the
  drivable surface (as ground truth does) leaves the union exactly unchanged. Lane graph
  edges -> ``connectivity`` incoming / outgoing.

Deviations from real nuScenes maps: coordinates are the world's global frame as given (real maps
are non-negative from the map's south-west corner); road blocks, walkways, stop lines, car parks
and traffic lights are empty layers; lane ``left_lane_divider_segments`` /
``right_lane_divider_segments`` are empty; ``canvas_edge`` is the bounding box of the geometry.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, MultiPolygon, Polygon
from shapely.ops import unary_union
from shapely.validation import make_valid

from insmapper_ros.errors import ConfigError
from insmapper_ros.vector_map import Lane, PaintedLine, VectorMap

# The four map names NuScenesMap accepts (map_api.locations); any other name is rejected there.
NUSCENES_LOCATIONS: tuple[str, ...] = (
    'singapore-onenorth', 'singapore-hollandvillage', 'singapore-queenstown', 'boston-seaport',
)
MAP_VERSION = '1.3'
LANE_HALF_WIDTH_M = 1.75
LANE_INSET_M = 0.01
# A straight arcline path still needs a radius; the devkit never divides by it on an 'S' part.
STRAIGHT_RADIUS_M = 999.999


def make_token(*parts: object) -> str:
    """Deterministic 32-hex-digit nuScenes token from its parts (md5 of their repr)."""
    return hashlib.md5(repr(parts).encode('utf-8')).hexdigest()


def divider_segment_type(line: PaintedLine) -> str:
    """``PaintedLine`` style -> nuScenes ``segment_type``, e.g. ``SINGLE_DASHED_WHITE``."""
    return '_'.join(('DOUBLE' if line.double else 'SINGLE', line.style.upper(),
                     line.color.upper()))


def is_road_divider(line: PaintedLine) -> bool:
    """True for the double solid yellow line that nuScenes stores as ``road_divider``."""
    return line.double and line.style == 'solid' and line.color == 'yellow'


def lane_arcline_paths(centerline: np.ndarray) -> list[dict]:
    """(N, 2) centre path -> list of straight arcline path records, one per segment.

    Zero-length segments (repeated vertices) are skipped.
    """
    paths = []
    for start, end in zip(centerline[:-1], centerline[1:], strict=True):
        length = float(np.hypot(*(end - start)))
        if length < 1e-6:
            continue
        yaw = math.atan2(float(end[1] - start[1]), float(end[0] - start[0]))
        paths.append({
            'start_pose': [float(start[0]), float(start[1]), yaw],
            'end_pose': [float(end[0]), float(end[1]), yaw],
            'shape': 'LSL',
            'radius': STRAIGHT_RADIUS_M,
            'segment_length': [0.0, length, 0.0],
        })
    return paths


def lane_connector_ids(lanes: tuple[Lane, ...]) -> set[str]:
    """Ids of lanes inside junctions: a predecessor forks or a successor merges."""
    by_id = {lane.id: lane for lane in lanes}
    out = set()
    for lane in lanes:
        forks = any(len(by_id[p].successors) > 1 for p in lane.predecessors if p in by_id)
        merges = any(len(by_id[s].predecessors) > 1 for s in lane.successors if s in by_id)
        if forks or merges:
            out.add(lane.id)
    return out


class _MapBuilder:
    """Accumulates the geometric layers with deterministic tokens."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.nodes: list[dict] = []
        self.lines: list[dict] = []
        self.polygons: list[dict] = []

    def _node(self, xy: np.ndarray) -> str:
        token = make_token(self.name, 'node', len(self.nodes))
        self.nodes.append({'token': token, 'x': float(xy[0]), 'y': float(xy[1])})
        return token

    def line(self, points: np.ndarray) -> str:
        """Add a line of nodes; returns its token."""
        token = make_token(self.name, 'line', len(self.lines))
        self.lines.append({'token': token, 'node_tokens': [self._node(p) for p in points]})
        return token

    def polygon(self, exterior: np.ndarray, holes: tuple[np.ndarray, ...] = ()) -> str:
        """Add a polygon from an open (N, 2) exterior ring and open hole rings."""
        token = make_token(self.name, 'polygon', len(self.polygons))
        self.polygons.append({
            'token': token,
            'exterior_node_tokens': [self._node(p) for p in _open_ring(exterior)],
            'holes': [{'node_tokens': [self._node(p) for p in _open_ring(h)]} for h in holes],
        })
        return token

    def shapely_polygon(self, poly: Polygon) -> str:
        """Add a shapely polygon (exterior and holes)."""
        return self.polygon(np.asarray(poly.exterior.coords),
                            tuple(np.asarray(r.coords) for r in poly.interiors))


def _open_ring(ring: np.ndarray) -> np.ndarray:
    ring = np.asarray(ring, dtype=np.float64)[:, :2]
    if len(ring) > 1 and np.allclose(ring[0], ring[-1]):
        ring = ring[:-1]
    return ring


def _lane_polygon(centerline: np.ndarray, drivable: Polygon | MultiPolygon | None,
                  drivable_polys: list[Polygon]) -> Polygon:
    """The lane's area inside the drivable union (see the module docstring)."""
    corridor = LineString(centerline).buffer(LANE_HALF_WIDTH_M, cap_style='flat')
    if drivable is None:
        return corridor
    # Inset so the lane lies strictly inside the drivable union: re-unioning vertices that sit
    # on the union's boundary up to rounding would add zero-width spikes to boundary rings.
    inside = corridor.intersection(drivable).buffer(-LANE_INSET_M)
    parts = [g for g in getattr(inside, 'geoms', [inside]) if isinstance(g, Polygon)]
    parts = [p for p in parts if p.area > 1e-6]
    if parts:
        return max(parts, key=lambda p: p.area)
    # The centre path lies outside every drivable area: take the nearest drivable polygon so
    # the drivable union still stays unchanged.
    line = LineString(centerline)
    nearest = min(drivable_polys, key=line.distance)
    inset = nearest.buffer(-LANE_INSET_M)
    return inset if isinstance(inset, Polygon) and not inset.is_empty else nearest


def build_map_expansion(vector_map: VectorMap) -> dict:
    """Encode a vector map as a nuScenes map expansion JSON object (see module docstring)."""
    name = vector_map.name
    builder = _MapBuilder(name)
    drivable_polys = [make_valid(Polygon(_open_ring(r))) for r in vector_map.drivable_areas]
    drivable_polys = [p for p in drivable_polys if isinstance(p, Polygon) and p.area > 0]
    drivable_union = unary_union(drivable_polys) if drivable_polys else None

    da_token = make_token(name, 'drivable_area', 0)
    road_segments = []
    for i, ring in enumerate(vector_map.drivable_areas):
        road_segments.append({
            'token': make_token(name, 'road_segment', i),
            'polygon_token': builder.polygon(ring),
            'is_intersection': False,
            'drivable_area_token': da_token,
        })
    drivable_area = [{'token': da_token,
                      'polygon_tokens': [r['polygon_token'] for r in road_segments]}]
    if not road_segments:
        drivable_area = []

    ped_crossings = [{'token': make_token(name, 'ped_crossing', i),
                      'polygon_token': builder.polygon(ring),
                      'road_segment_token': None}
                     for i, ring in enumerate(vector_map.crossings)]

    road_dividers, lane_dividers = [], []
    for i, divider in enumerate(vector_map.dividers):
        line_token = builder.line(np.asarray(divider.points)[:, :2])
        if is_road_divider(divider):
            road_dividers.append({'token': make_token(name, 'road_divider', i),
                                  'line_token': line_token, 'road_segment_token': None})
        else:
            node_tokens = builder.lines[-1]['node_tokens']
            lane_dividers.append({
                'token': make_token(name, 'lane_divider', i),
                'line_token': line_token,
                'lane_divider_segments': [{'node_token': t,
                                           'segment_type': divider_segment_type(divider)}
                                          for t in node_tokens],
            })

    lane_tokens = {lane.id: make_token(name, 'lane', lane.id) for lane in vector_map.lanes}
    connectors = lane_connector_ids(vector_map.lanes)
    lanes, lane_connectors, arclines, connectivity = [], [], {}, {}
    for lane in vector_map.lanes:
        token = lane_tokens[lane.id]
        centerline = np.asarray(lane.centerline, dtype=np.float64)[:, :2]
        polygon_token = builder.shapely_polygon(
            _lane_polygon(centerline, drivable_union, drivable_polys))
        if lane.id in connectors:
            lane_connectors.append({'token': token, 'polygon_token': polygon_token})
        else:
            lanes.append({
                'token': token, 'polygon_token': polygon_token, 'lane_type': 'CAR',
                'from_edge_line_token': builder.line(_edge(centerline, 0)),
                'to_edge_line_token': builder.line(_edge(centerline, -1)),
                'left_lane_divider_segments': [], 'right_lane_divider_segments': [],
            })
        arclines[token] = lane_arcline_paths(centerline)
        connectivity[token] = {
            'incoming': [lane_tokens[p] for p in lane.predecessors if p in lane_tokens],
            'outgoing': [lane_tokens[s] for s in lane.successors if s in lane_tokens],
        }

    xy = np.array([[n['x'], n['y']] for n in builder.nodes]) if builder.nodes else np.zeros((1, 2))
    return {
        'version': MAP_VERSION,
        'canvas_edge': [float(max(xy[:, 0].max(), 1.0)), float(max(xy[:, 1].max(), 1.0))],
        'node': builder.nodes, 'line': builder.lines, 'polygon': builder.polygons,
        'drivable_area': drivable_area, 'road_segment': road_segments, 'road_block': [],
        'lane': lanes, 'ped_crossing': ped_crossings, 'walkway': [], 'stop_line': [],
        'carpark_area': [], 'road_divider': road_dividers, 'lane_divider': lane_dividers,
        'traffic_light': [], 'lane_connector': lane_connectors,
        'arcline_path_3': arclines, 'connectivity': connectivity,
    }


def _edge(centerline: np.ndarray, index: int) -> np.ndarray:
    """A 2-node line across the lane at its first (0) or last (-1) vertex."""
    a, b = (centerline[0], centerline[1]) if index == 0 else (centerline[-2], centerline[-1])
    direction = (b - a) / max(float(np.hypot(*(b - a))), 1e-9)
    normal = np.array([-direction[1], direction[0]]) * LANE_HALF_WIDTH_M
    point = centerline[index]
    return np.stack([point + normal, point - normal])


def write_map_expansion(vector_map: VectorMap, dataroot: str | Path, location: str) -> Path:
    """Write ``<dataroot>/maps/expansion/<location>.json``; returns its path.

    Raises:
        ConfigError: when ``location`` is not one of :data:`NUSCENES_LOCATIONS` (NuScenesMap
            refuses other names).
    """
    if location not in NUSCENES_LOCATIONS:
        raise ConfigError(f'nuScenes location {location!r} is not one NuScenesMap accepts: '
                          f'{list(NUSCENES_LOCATIONS)}')
    path = Path(dataroot) / 'maps' / 'expansion' / f'{location}.json'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(build_map_expansion(vector_map)))
    return path
