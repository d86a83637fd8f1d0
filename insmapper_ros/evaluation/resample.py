"""Even arc-length resampling of many polylines at once (docs/spec/model.md section 6, step 1).

MapTR resamples every instance with ``LineString.interpolate`` at ``np.linspace(0, length, n)``,
one Python call per point. Here all polylines of a batch are concatenated and resampled with one
``np.searchsorted`` over a global cumulative arc length, which gives the same points (to float
rounding) without a per-point or per-line Python loop.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from insmapper_ros.errors import InputError


def resample_polylines(polylines_m: Sequence[np.ndarray], n_points: int = 100) -> np.ndarray:
    """Resample polylines to ``n_points`` points evenly spaced along their arc length.

    The first and last output points are the first and last input points; a polygon ring given
    closed (first point equal to the last) stays closed. A zero-length polyline gives
    ``n_points`` copies of its first point (as ``shapely`` does).

    Args:
        polylines_m: L arrays of shape (N_l, 2), N_l >= 2, any unit (metres in practice).
        n_points: number of output points per polyline, at least 2.

    Returns:
        (L, n_points, 2) float64 array; (0, n_points, 2) for an empty input.

    Raises:
        InputError: when a polyline is not (N, 2) with N >= 2 or is not finite, or when
            ``n_points`` < 2.
    """
    if n_points < 2:
        raise InputError(f'n_points must be >= 2, got {n_points}')
    if len(polylines_m) == 0:
        return np.zeros((0, n_points, 2))
    arrays = [np.asarray(p, dtype=np.float64) for p in polylines_m]
    for i, pts in enumerate(arrays):
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise InputError(f'polyline {i} must be (N >= 2, 2), got shape {pts.shape}')
    counts = np.array([p.shape[0] for p in arrays])
    pts = np.concatenate(arrays, axis=0)  # (sum N_l, 2)
    if not np.all(np.isfinite(pts)):
        raise InputError('polylines contain non-finite coordinates')
    n_lines = len(arrays)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])  # first vertex of each line
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)  # (sum N_l - 1,), includes junctions
    # Segments joining the last vertex of a line to the first of the next are not real: zero them.
    seg[starts[1:] - 1] = 0.0
    cum = np.concatenate([[0.0], np.cumsum(seg)])  # global arc length at every vertex
    line_start_s = cum[starts]
    line_len = cum[starts + counts - 1] - line_start_s  # (L,)
    # Target arc lengths, (L, n_points), in global arc-length coordinates.
    fractions = np.linspace(0.0, 1.0, n_points)
    targets = line_start_s[:, None] + line_len[:, None] * fractions[None, :]
    # Segment index: last vertex whose arc length <= target, kept inside the line's own segments.
    idx = np.searchsorted(cum, targets, side='right') - 1
    first_seg = starts[:, None]
    last_seg = (starts + counts - 2)[:, None]
    idx = np.clip(idx, first_seg, last_seg)
    seg_len = cum[idx + 1] - cum[idx]
    with np.errstate(invalid='ignore', divide='ignore'):
        t = np.where(seg_len > 0, (targets - cum[idx]) / seg_len, 0.0)
    t = np.clip(t, 0.0, 1.0)[..., None]
    out = pts[idx] * (1.0 - t) + pts[idx + 1] * t  # (L, n_points, 2)
    # Exact end points, as shapely's interpolate returns them.
    out[:, 0] = pts[starts]
    out[:, -1] = pts[starts + counts - 1]
    assert out.shape == (n_lines, n_points, 2)
    return out
