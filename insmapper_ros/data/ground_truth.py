"""Ground truth for one frame: the map elements of the ego patch in ``base_link``.

One pipeline for every map source (docs/spec/model.md section 4, docs/spec/data.md): a
:class:`~insmapper_ros.vector_map.VectorMap` in the global frame and the ego pose go in; a list
of :class:`~insmapper_ros.map_element.MapElement` in ``base_link`` comes out.

Per class (MapTR / MapTRv2 ``nuscenes_map_dataset`` and the InsMapper paper, section 3.1):

- divider: every painted line clipped to the patch; each clipped piece is one instance.
- ped_crossing: crossing polygons clipped to the patch (MapTR ``_get_layer_polygon``), unioned;
  exterior rings clockwise, interior rings counter-clockwise; each ring intersected with the
  patch enlarged by 0.2 m. A ring that stays closed is a polygon instance.
- boundary: drivable polygons clipped to the patch and unioned; rings oriented as above and
  intersected with the patch shrunk by 0.2 m, which removes the artificial edges on the patch
  border: a ring wholly inside stays closed, cut rings become polylines.
- centerline: lane centre paths joined through the lane graph (successors / predecessors); every
  vertex of degree > 2 is removed keeping its incident edges, splitting the graph into simple
  polylines (:mod:`insmapper_ros.data.lane_graph`); each is clipped to the patch. Undirected.

Deviations and choices:

- The pose is reduced to the ground plane: x, y and yaw of ``map_from_base`` (yaw of the body x
  axis projected on the map plane). Roll, pitch and z are ignored because the map is 2-D; this
  is what MapTR's nuScenes pipeline does with its patch angle.
- Pieces shorter than 1 mm (patch-corner slivers) are dropped.
- Cut ring pieces are merged with ``linemerge(directed=True)`` so the ring orientation survives
  (MapTR's undirected ``linemerge`` may flip a merged piece).
- The centerline graph is split once per map, not per patch; clipping afterwards gives the same
  instances because every vertex inside the patch keeps all its incident lanes either way.
"""

from __future__ import annotations

import numpy as np
from shapely import ops
from shapely.geometry import LineString, MultiLineString, Polygon, box
from shapely.geometry.base import BaseGeometry

from insmapper_ros.data.lane_graph import split_lane_graph
from insmapper_ros.errors import DataError
from insmapper_ros.geometry import DEFAULT_RANGE, BevRange
from insmapper_ros.map_element import Category, MapElement
from insmapper_ros.polyline import is_closed, polyline_length, resample_polyline
from insmapper_ros.vector_map import VectorMap

CROSSING_MARGIN_M = 0.2
BOUNDARY_MARGIN_M = 0.2
_MIN_PIECE_LENGTH_M = 1e-3


def planar_base_from_map(map_from_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground-plane part of the inverse pose: ``p_base = (p_map - t) @ rotation``.

    Args:
        map_from_base: (4, 4) float64 ``map <- base_link``.

    Returns:
        (rotation, translation): (2, 2) rotation ``map <- base`` by the yaw of the body x axis,
        and the (2,) ego position in the map frame, metres.

    Raises:
        DataError: when the pose is not a finite 4x4 matrix.
    """
    pose = np.asarray(map_from_base, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise DataError(f'map_from_base must be a finite 4x4 matrix, got {pose.tolist()}')
    yaw = float(np.arctan2(pose[1, 0], pose[0, 0]))
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]]), pose[:2, 3].copy()


def _line_pieces(geom: BaseGeometry) -> list[np.ndarray]:
    """LineString parts of any shapely result as (N, 2) arrays; points and slivers dropped."""
    if geom.is_empty:
        return []
    if hasattr(geom, 'geoms'):
        return [piece for part in geom.geoms for piece in _line_pieces(part)]
    if not isinstance(geom, LineString):
        return []
    coords = np.asarray(geom.coords, dtype=np.float64)[:, :2]
    if len(coords) < 2 or polyline_length(coords) < _MIN_PIECE_LENGTH_M:
        return []
    return [coords]


def _near(points: np.ndarray, center: np.ndarray, radius: float) -> bool:
    """Cheap prefilter: does the bounding box of ``points`` come within ``radius`` of center."""
    lo = points[:, :2].min(axis=0)
    hi = points[:, :2].max(axis=0)
    return bool(np.all(lo <= center + radius) and np.all(hi >= center - radius))


class GroundTruthBuilder:
    """Ground truth for many poses of one map (the lane graph is split once).

    Args:
        vector_map: the map, global frame, metres.
        bev_range: the patch in ``base_link``.
    """

    def __init__(self, vector_map: VectorMap, bev_range: BevRange = DEFAULT_RANGE) -> None:
        self.vector_map = vector_map
        self.bev_range = bev_range
        self._centerlines = split_lane_graph(vector_map.lanes)
        corner = max(abs(bev_range.x_min), abs(bev_range.x_max)), max(
            abs(bev_range.y_min), abs(bev_range.y_max))
        self._radius = float(np.hypot(*corner)) + 1.0

    def build(self, map_from_base: np.ndarray, n_points: int | None = 20) -> list[MapElement]:
        """Map elements of the patch around one pose.

        Args:
            map_from_base: (4, 4) float64 ``map <- base_link`` ego pose.
            n_points: points per instance, evenly spaced along arc length (for a closed
                instance the first point equals the last); ``None`` keeps the clipped
                polylines' own vertices.

        Returns:
            Elements in the order divider, ped_crossing, boundary, centerline; ``points_m``
            (n_points, 2) (or (P, 2)) float64 metres in ``base_link``, score 1.0.
        """
        if n_points is not None and n_points < 2:
            raise DataError(f'n_points must be >= 2 or None, got {n_points}')
        rotation, origin = planar_base_from_map(map_from_base)
        r = self.bev_range

        def to_base(points: np.ndarray) -> np.ndarray:
            return (np.asarray(points, dtype=np.float64)[:, :2] - origin) @ rotation

        def nearby(items) -> list[np.ndarray]:
            return [to_base(p) for p in items if len(p) >= 2 and _near(p, origin, self._radius)]

        patch = box(r.x_min, r.y_min, r.x_max, r.y_max)
        out: list[MapElement] = []
        for line in nearby([d.points for d in self.vector_map.dividers]):
            for piece in _line_pieces(LineString(line).intersection(patch)):
                out.append(_element(Category.DIVIDER, piece, n_points))
        for piece in _ring_pieces(nearby(self.vector_map.crossings), patch,
                                  CROSSING_MARGIN_M):
            out.append(_element(Category.PED_CROSSING, piece, n_points))
        for piece in _ring_pieces(nearby(self.vector_map.drivable_areas), patch,
                                  -BOUNDARY_MARGIN_M):
            out.append(_element(Category.BOUNDARY, piece, n_points))
        for line in nearby(self._centerlines):
            for piece in _line_pieces(LineString(line).intersection(patch)):
                out.append(_element(Category.CENTERLINE, piece, n_points, allow_closed=False))
        return out


def build_ground_truth(vector_map: VectorMap, map_from_base: np.ndarray,
                       bev_range: BevRange = DEFAULT_RANGE,
                       n_points: int | None = 20) -> list[MapElement]:
    """Ground truth of one frame (see the module docstring for the per-class rules).

    Args:
        vector_map: the map, global frame, metres.
        map_from_base: (4, 4) float64 ``map <- base_link`` ego pose.
        bev_range: the patch in ``base_link``, metres.
        n_points: points per instance evenly spaced along arc length, or ``None`` for the
            clipped polylines as they are (the evaluator resamples to 100 itself).

    Returns:
        list of :class:`MapElement` with ``points_m`` in ``base_link``; closed polygons have
        ``closed=True`` and first point == last point.
    """
    return GroundTruthBuilder(vector_map, bev_range).build(map_from_base, n_points)


def _element(category: Category, points: np.ndarray, n_points: int | None,
             allow_closed: bool = True) -> MapElement:
    closed = allow_closed and is_closed(points)
    if closed:
        points = points.copy()
        points[-1] = points[0]
    if n_points is not None:
        points = resample_polyline(points, n_points)
    return MapElement(category=int(category), points_m=points, score=1.0, closed=closed,
                      frame_id='base_link')


def _valid_polygon(ring: np.ndarray) -> BaseGeometry | None:
    """A polygon from an (N, 2) ring, repaired with ``buffer(0)`` when self-intersecting."""
    if len(ring) < 3:
        return None
    poly = Polygon(ring)
    if not poly.is_valid:
        poly = poly.buffer(0)
    return None if poly.is_empty or poly.area <= 0 else poly


def _ring_pieces(rings: list[np.ndarray], patch: Polygon, margin_m: float) -> list[np.ndarray]:
    """MapTR ``_poly_geoms_to_instances``: clip, union, orient rings, cut with a patch.

    Args:
        rings: polygon exterior rings in ``base_link``, (N, 2) each.
        patch: the exact patch box.
        margin_m: how much the cutting box grows beyond the patch (negative shrinks).

    Returns:
        (N, 2) pieces: exteriors clockwise, interiors counter-clockwise; closed rings end
        where they start.
    """
    polygons = []
    for ring in rings:
        poly = _valid_polygon(ring)
        if poly is not None:
            clipped = poly.intersection(patch)
            if not clipped.is_empty:
                polygons.append(clipped)
    if not polygons:
        return []
    union = ops.unary_union(polygons)
    cut_box = patch.buffer(margin_m, join_style='mitre')
    polys = [g for g in getattr(union, 'geoms', [union]) if isinstance(g, Polygon)]
    pieces: list[np.ndarray] = []
    for poly in polys:
        rings_oriented = [(poly.exterior, False)] + [(i, True) for i in poly.interiors]
        for ring, want_ccw in rings_oriented:
            coords = list(ring.coords)
            if ring.is_ccw != want_ccw:
                coords = coords[::-1]
            lines = LineString(coords).intersection(cut_box)
            if isinstance(lines, MultiLineString):
                lines = ops.linemerge(lines, directed=True)
            pieces.extend(_line_pieces(lines))
    return pieces


PADDING_VALUE_M = -10000.0


def permutation_targets(elements: list[MapElement], n_points: int = 20, max_shifts: int = 19,
                        rng: np.random.Generator | None = None,
                        bev_range: BevRange | None = DEFAULT_RANGE,
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Permutation-equivalent point sets of each instance (docs/spec/model.md section 4).

    MapTR's ``shift_fixed_num_sampled_points_v2``. Counts per instance: an open polyline
    has 2 orderings (forward, reversed); a closed one with k distinct vertices (``points_m``
    has k + 1 points, first == last) has k cyclic shifts of its vertex ring, each re-closed
    and resampled, so min(k, max_shifts) rows, picked at random without replacement when
    k > max_shifts. Pass the un-resampled elements (``n_points=None`` ground truth) to shift
    the original vertex ring as MapTR does; a 20-point resampled polygon has k = 19.

    Args:
        elements: ground-truth elements, ``points_m`` in metres.
        n_points: points per ordering.
        max_shifts: S, the fixed number of rows per instance (MapTR: n_points - 1).
        rng: generator for the random subset; ``None`` uses ``default_rng(0)`` (deterministic).
        bev_range: when given, points are clamped to the range as MapTR clamps its targets
            (crossings are cut with a patch 0.2 m larger than the range).

    Returns:
        points: (G, S, n_points, 2) float64 metres; padded rows hold ``PADDING_VALUE_M``.
        valid: (G, S) bool, False on padded rows.
    """
    if max_shifts < 2:
        raise DataError(f'max_shifts must be >= 2 (a polyline has 2 orderings), '
                        f'got {max_shifts}')
    rng = np.random.default_rng(0) if rng is None else rng
    points = np.full((len(elements), max_shifts, n_points, 2), PADDING_VALUE_M)
    valid = np.zeros((len(elements), max_shifts), dtype=bool)
    for g, element in enumerate(elements):
        pts = np.asarray(element.points_m, dtype=np.float64)
        if element.closed and is_closed(pts):
            ring = pts[:-1]
            shifts = np.arange(len(ring))
            if len(shifts) > max_shifts:
                shifts = np.sort(rng.choice(shifts, size=max_shifts, replace=False))
            orderings = []
            for shift in shifts:
                rolled = np.roll(ring, int(shift), axis=0)
                orderings.append(resample_polyline(np.concatenate([rolled, rolled[:1]]),
                                                   n_points))
        else:
            forward = resample_polyline(pts, n_points)
            orderings = [forward, forward[::-1]]
        stacked = np.stack(orderings)
        if bev_range is not None:
            stacked[..., 0] = np.clip(stacked[..., 0], bev_range.x_min, bev_range.x_max)
            stacked[..., 1] = np.clip(stacked[..., 1], bev_range.y_min, bev_range.y_max)
        points[g, :len(stacked)] = stacked
        valid[g, :len(stacked)] = True
    return points, valid
