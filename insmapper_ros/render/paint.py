"""Road-marking geometry: dash patterns, parallel strokes and crossing stripes, in metres.

Pure polyline maths on (N, 2) arrays in any metric frame; :mod:`insmapper_ros.render.texture`
rasterises the result. Dash patterns are derived from the line's own geometry and a scene seed,
so the dashes of one line stay put from frame to frame of a drive, as painted dashes do.

Dash dimensions follow common practice (e.g. US MUTCD 3 m dash / 9 m gap on highways, shorter
gaps in cities): dash 2.5-3.5 m, gap 5-9 m, varied per line.
"""

from __future__ import annotations

import numpy as np


def clean_polyline(points: np.ndarray) -> np.ndarray:
    """Drop non-finite and consecutive duplicate vertices of an (N, 2) polyline.

    Returns:
        (M, 2) float64 polyline, M <= N (possibly fewer than 2 vertices).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 2:
        return pts
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6
    return pts[keep]


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (N,) of an (N, 2) polyline, starting at 0."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def dash_segments(points: np.ndarray, dash_m: float, gap_m: float,
                  phase_m: float) -> list[np.ndarray]:
    """Cut a polyline into painted dashes.

    Dash k covers arc length ``[phase_m + k * (dash_m + gap_m), ... + dash_m]``, for every k that
    overlaps the line; dashes are clipped at both ends of the line.

    Args:
        points: (N, 2) polyline, metres.
        dash_m: painted length of one dash, > 0.
        gap_m: unpainted length between dashes, >= 0.
        phase_m: arc length at which a dash starts.

    Returns:
        One (M, 2) polyline per dash, in order along the line.

    Raises:
        ValueError: when ``dash_m <= 0`` or ``gap_m < 0``.
    """
    if dash_m <= 0 or gap_m < 0:
        raise ValueError(f'invalid dash pattern: dash {dash_m} m, gap {gap_m} m')
    pts = clean_polyline(points)
    if len(pts) < 2:
        return []
    s = arc_length(pts)
    total = s[-1]
    period = dash_m + gap_m
    first = phase_m - np.ceil(phase_m / period) * period  # the last dash start <= 0
    dashes = []
    for start in np.arange(first, total, period):
        a, b = max(start, 0.0), min(start + dash_m, total)
        if b - a < 1e-3:
            continue
        inner = (s > a) & (s < b)
        stations = np.concatenate([[a], s[inner], [b]])
        dashes.append(np.stack([np.interp(stations, s, pts[:, 0]),
                                np.interp(stations, s, pts[:, 1])], axis=1))
    return dashes


def offset_polyline(points: np.ndarray, offset_m: float) -> np.ndarray:
    """A parallel polyline at a signed distance (positive = left of the direction of travel).

    Uses mitred vertex normals with the mitre length capped at 2x the offset, which is exact on
    straight parts and close on the gentle curves of lane markings.

    Args:
        points: (N, 2) polyline, metres, N >= 2 after :func:`clean_polyline`.
        offset_m: signed offset in metres.

    Returns:
        (N', 2) float64 offset polyline (N' = vertices kept by :func:`clean_polyline`).
    """
    pts = clean_polyline(points)
    if len(pts) < 2:
        return pts
    seg = np.diff(pts, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    seg_normal = np.stack([-seg[:, 1], seg[:, 0]], axis=1)
    normal = np.empty_like(pts)
    normal[0], normal[-1] = seg_normal[0], seg_normal[-1]
    mid = seg_normal[:-1] + seg_normal[1:]
    norm = np.linalg.norm(mid, axis=1, keepdims=True)
    # A hairpin (opposite segments) has no mitre: fall back to the incoming normal.
    mid = np.where(norm > 1e-6, mid / np.maximum(norm, 1e-12), seg_normal[:-1])
    cos_half = np.clip(np.sum(mid * seg_normal[:-1], axis=1, keepdims=True), 0.5, 1.0)
    normal[1:-1] = mid / cos_half
    return pts + offset_m * normal


def line_pattern_rng(points: np.ndarray, scene_seed: int) -> np.random.Generator:
    """A generator keyed by a line's end points (to 1 cm) and the scene seed.

    The same line in the same scene always gets the same dash pattern, whatever the frame.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    ends = np.concatenate([pts[0], pts[-1]]) if len(pts) else np.zeros(4)
    keys = [int(v) % (2 ** 32) for v in np.round(ends * 100.0)]
    return np.random.default_rng(np.random.SeedSequence([scene_seed % (2 ** 32), *keys]))


def dash_pattern(points: np.ndarray, scene_seed: int) -> tuple[float, float, float]:
    """Dash length, gap and phase (metres) of one dashed line.

    Returns:
        ``(dash_m, gap_m, phase_m)`` with dash 2.5-3.5 m, gap 5-9 m, phase within one period.
    """
    rng = line_pattern_rng(points, scene_seed)
    dash = rng.uniform(2.5, 3.5)
    gap = rng.uniform(5.0, 9.0)
    return float(dash), float(gap), float(rng.uniform(0.0, dash + gap))


def crossing_axis(ring: np.ndarray) -> tuple[np.ndarray, float]:
    """Long axis of a crossing polygon, along which zebra bars are spaced.

    Zebra bars run with the traffic, i.e. across the crossing's short side, and repeat along its
    long side (the pedestrians' walking direction).

    Args:
        ring: (N, 2) exterior ring, metres, N >= 3.

    Returns:
        ``(axis, start)``: unit (2,) direction of the long axis and the smallest projection of
        the ring onto it (the arc position where the first bar starts).
    """
    pts = clean_polyline(ring)
    centred = pts - pts.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axis = vt[0] / np.linalg.norm(vt[0])
    return axis, float(np.min(pts @ axis))
