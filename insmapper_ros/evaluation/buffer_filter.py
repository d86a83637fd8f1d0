"""MapTR's 2 m buffer pre-filter, decided exactly but mostly without building buffers.

MapTR (``tpfp_chamfer.custom_polyline_score``) buffers every resampled polyline by 2.0 m with
flat caps and mitre joins and lets a (prediction, GT) pair match only when the two buffers
intersect. Building a 100-vertex buffer costs far more than the rest of the evaluation, so the
decision here has two stages:

1. A certificate: each polyline of positive length lies inside its own buffer (a zero-length
   one has an empty buffer and is left to stage 2), and the flat-cap buffer of a
   polyline contains, for every segment of non-zero length, the rectangle swept by moving that
   segment up to 2 m along its normal. So when a vertex of one polyline lies in such a
   rectangle of the other (checked with a small safety margin), the buffers intersect. It is
   tried first against the two segments next to each vertex's nearest vertex on the other
   polyline (known from the Chamfer step), then against all segments, in both directions;
   batched NumPy throughout.
2. The pairs the certificate does not settle fall back to shapely 2's vectorised
   ``buffer`` + ``intersects``, exactly MapTR's construction.
"""

from __future__ import annotations

import numpy as np
import shapely

BUFFER_M = 2.0  # MapTR: custom_polyline_score(..., linewidth=2.)
_MARGIN_M = 1e-6  # keeps the certificate strictly inside the rectangle despite rounding
_MIN_LENGTH_M = 1e-6  # shorter polylines are decided by shapely alone
_CHUNK = 256


def _length(points: np.ndarray) -> np.ndarray:
    """(n, P, 2) -> (n,) polyline lengths."""
    return np.linalg.norm(np.diff(points, axis=1), axis=-1).sum(axis=1)


def _inside(rx: np.ndarray, ry: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Offsets (..., ) from segment starts, segment vectors (..., 2) -> inside its rectangle."""
    seg_len = np.hypot(d[..., 0], d[..., 1])
    ok = seg_len > 1e-9
    safe_len = np.where(ok, seg_len, 1.0)
    ux, uy = d[..., 0] / safe_len, d[..., 1] / safe_len
    along = rx * ux + ry * uy
    across = np.abs(rx * uy - ry * ux)
    return ((along >= _MARGIN_M) & (along <= seg_len - _MARGIN_M)
            & (across <= BUFFER_M - _MARGIN_M) & ok)


def _vertex_near_rectangles(points: np.ndarray, lines: np.ndarray,
                            nearest: np.ndarray) -> np.ndarray:
    """Like :func:`_vertex_in_rectangles`, only the 2 segments at each vertex's nearest vertex.

    Args:
        points: (n, P, 2) vertices.
        lines: (n, R, 2) polyline vertices.
        nearest: (n, P) int index into R of the vertex of ``lines`` nearest to each point.
    """
    n, num_r = lines.shape[0], lines.shape[1]
    out = np.zeros(n, dtype=bool)
    rows = np.arange(n)[:, None]
    for first in (nearest - 1, nearest):  # segment before and after the nearest vertex
        seg = np.clip(first, 0, num_r - 2)  # (n, P)
        a = lines[rows, seg]  # (n, P, 2)
        d = lines[rows, seg + 1] - a
        out |= _inside(points[..., 0] - a[..., 0], points[..., 1] - a[..., 1], d).any(axis=1)
    return out


def _vertex_in_rectangles(points: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """True where a vertex of ``points[n]`` lies in a segment rectangle of ``lines[n]``.

    Args:
        points: (n, P, 2) vertices, metres.
        lines: (n, R, 2) polyline vertices, metres.

    Returns:
        (n,) bool.
    """
    out = np.zeros(points.shape[0], dtype=bool)
    for start in range(0, points.shape[0], _CHUNK):
        p = points[start:start + _CHUNK]  # (n, P, 2)
        a = lines[start:start + _CHUNK, :-1]  # (n, S, 2) segment starts
        d = lines[start:start + _CHUNK, 1:] - a  # (n, S, 2) segment vectors
        # (n, P, S) offsets of every vertex from every segment start.
        rx = p[:, :, None, 0] - a[:, None, :, 0]
        ry = p[:, :, None, 1] - a[:, None, :, 1]
        inside = _inside(rx, ry, d[:, None])
        out[start:start + _CHUNK] = inside.any(axis=(1, 2))
    return out


def buffer_polylines(points: np.ndarray) -> np.ndarray:
    """(L, P, 2) polylines -> L shapely polygons, buffered by 2 m as MapTR does."""
    return shapely.buffer(
        shapely.linestrings(points), BUFFER_M, cap_style='flat', join_style='mitre')


def buffers_intersect(pred_points: np.ndarray, gt_points: np.ndarray,
                      nearest: np.ndarray | None = None) -> np.ndarray:
    """Whether the 2 m buffers of paired polylines intersect (MapTR's candidate test).

    Args:
        pred_points: (n, P, 2) float64 resampled polylines, metres.
        gt_points: (n, R, 2) float64 resampled polylines, metres.
        nearest: optional (n, P) int, for each prediction vertex the index of its nearest GT
            vertex; only a hint that makes the common case cheap.

    Returns:
        (n,) bool, identical to ``buffer(pred).intersects(buffer(gt))`` with shapely.
    """
    hit = np.zeros(pred_points.shape[0], dtype=bool)
    # Only a polyline of positive length lies inside its own (then non-empty) buffer.
    pred_ok = _length(pred_points) > _MIN_LENGTH_M
    gt_ok = _length(gt_points) > _MIN_LENGTH_M
    if nearest is not None:
        rest = np.nonzero(pred_ok)[0]
        hit[rest] = _vertex_near_rectangles(pred_points[rest], gt_points[rest], nearest[rest])
    rest = np.nonzero(~hit & pred_ok)[0]
    if len(rest):
        hit[rest] = _vertex_in_rectangles(pred_points[rest], gt_points[rest])
    rest = np.nonzero(~hit & gt_ok)[0]
    if len(rest):
        hit[rest] = _vertex_in_rectangles(gt_points[rest], pred_points[rest])
    rest = np.nonzero(~hit)[0]
    if len(rest):
        hit[rest] = shapely.intersects(
            buffer_polylines(pred_points[rest]), buffer_polylines(gt_points[rest]))
    return hit
