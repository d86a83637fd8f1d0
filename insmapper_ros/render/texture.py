"""Top-down ground texture around the ego: the image the renderer drapes onto the ground.

The local map is rasterised into an axis-aligned RGB image in the ``map`` frame: asphalt inside
the union of the drivable areas, a kerb band just outside it, an optional sidewalk, then a verge;
lane paint as solid or dashed white / yellow strokes of real width (double lines as two strokes);
zebra stripes inside crossings. Shade noise, repaired patches, paint wear and shadows are
*world-anchored* (hashed from integer cells of the ``map`` frame), so one point of the road looks
the same from every frame of a drive.

Texture pixel convention: pixel ``(row, col)`` has its centre at map
``x = origin_x + col * resolution_m``, ``y = origin_y + row * resolution_m`` (so the image is the
map seen from below; only the renderer reads it). The origin is a whole multiple of the
resolution, which keeps the texture grid itself anchored to the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from insmapper_ros.render.appearance import SceneAppearance
from insmapper_ros.render.noise import grain_tile, world_noise
from insmapper_ros.render.paint import (
    clean_polyline,
    crossing_axis,
    dash_pattern,
    dash_segments,
    line_pattern_rng,
    offset_polyline,
)
from insmapper_ros.vector_map import VectorMap

_SHIFT = 3  # cv2 fixed-point bits: sub-pixel accurate drawing (1/8 px)
_LOW = 4  # downsampling of the smooth shade fields
_TRACK_OFFSET_M = 0.85  # wheel paths either side of a lane centre (half a car's track width)
_TRACK_WIDTH_M = 0.6  # width of a worn wheel path
_CROSSING_LINE_M = 0.3  # width of the transverse lines of a line-style crossing


@dataclass(frozen=True)
class GroundTexture:
    """An RGB ground texture on an axis-aligned grid of the ``map`` frame.

    Attributes:
        image: (Ht, Wt, 3) uint8 RGB.
        origin_xy: (2,) float64 map x, y (metres) of the centre of pixel (row 0, col 0).
        resolution_m: metres per pixel along both axes.
        road_distance_m: (Ht, Wt) float32 signed distance to the edge of the drivable area in
            metres (positive outside, negative on it), or None; used to place objects.
    """

    image: np.ndarray
    origin_xy: np.ndarray
    resolution_m: float
    road_distance_m: np.ndarray | None = None

    def road_distance_at(self, points_xy: np.ndarray) -> np.ndarray:
        """(N,) signed road distance at (N, 2) map points; inf outside the texture or unknown."""
        out = np.full(len(points_xy), np.inf, dtype=np.float32)
        if self.road_distance_m is None or len(points_xy) == 0:
            return out
        cr = np.round(self.map_to_pixel(points_xy)).astype(np.int64)
        rows, cols = self.road_distance_m.shape
        inside = (cr[:, 0] >= 0) & (cr[:, 0] < cols) & (cr[:, 1] >= 0) & (cr[:, 1] < rows)
        out[inside] = self.road_distance_m[cr[inside, 1], cr[inside, 0]]
        return out

    @property
    def texture_from_map(self) -> np.ndarray:
        """(3, 3) affine map x, y (metres, homogeneous) -> texture col, row (pixels)."""
        r = self.resolution_m
        return np.array([[1.0 / r, 0.0, -self.origin_xy[0] / r],
                         [0.0, 1.0 / r, -self.origin_xy[1] / r],
                         [0.0, 0.0, 1.0]])

    def map_to_pixel(self, points_xy: np.ndarray) -> np.ndarray:
        """(N, 2) map x, y metres -> (N, 2) float64 texture col, row."""
        points = np.asarray(points_xy, dtype=np.float64)[:, :2]
        return (points - self.origin_xy) / self.resolution_m


def _in_view(points_px: np.ndarray, shape: tuple[int, int], margin: float) -> bool:
    """True when the bounding box of (N, 2) col, row points overlaps the texture."""
    lo, hi = points_px.min(axis=0), points_px.max(axis=0)
    return bool(hi[0] >= -margin and hi[1] >= -margin
                and lo[0] <= shape[1] + margin and lo[1] <= shape[0] + margin)


def _fixed(points_px: np.ndarray) -> np.ndarray:
    """(N, 2) float pixel coordinates -> int32 cv2 fixed-point coordinates."""
    return np.round(points_px * (1 << _SHIFT)).astype(np.int32)


def _stroke_outline(points: np.ndarray, width_m: float) -> np.ndarray:
    """Closed outline (2N, 2) of a stroke of the given width along an (N, 2) polyline."""
    return np.concatenate([offset_polyline(points, 0.5 * width_m),
                           offset_polyline(points, -0.5 * width_m)[::-1]])


def _draw_dividers(vector_map: VectorMap, texture: GroundTexture, style: SceneAppearance,
                   scene_seed: int, alpha: np.ndarray, colour: np.ndarray) -> None:
    """Draw every divider's strokes into the paint alpha and colour layers (in place).

    Strokes are filled outlines rather than thick cv2 lines: cv2 rounds line thickness to odd
    pixel counts and adds round caps, while an outline keeps the paint width to the sub-pixel
    and gives dashes their square ends.
    """
    res = texture.resolution_m
    width = style.paint_width_m
    half_spacing = 0.5 * (width + style.double_gap_m)
    margin = 2.0 * (width + style.double_gap_m) / res
    for line in vector_map.dividers:
        pts = clean_polyline(line.points)
        if len(pts) < 2 or not _in_view(texture.map_to_pixel(pts), alpha.shape, margin):
            continue
        strokes = ([offset_polyline(pts, half_spacing), offset_polyline(pts, -half_spacing)]
                   if line.double else [pts])
        if line.style == 'dashed':
            dash, gap, phase = dash_pattern(pts, scene_seed)
            strokes = [d for s in strokes for d in dash_segments(s, dash, gap, phase)]
        strokes = [s for s in strokes if len(s) >= 2]
        if not strokes:
            continue
        rgb = tuple(float(c) for c in (style.yellow_rgb if line.color == 'yellow'
                                       else style.white_rgb))
        outlines = [_fixed(texture.map_to_pixel(_stroke_outline(s, width))) for s in strokes]
        cv2.fillPoly(alpha, outlines, 255, cv2.LINE_AA, _SHIFT)
        # The colour layer is drawn wider than the alpha so the anti-aliased fringe of the
        # alpha never blends towards the layer's unpainted black.
        centres = [_fixed(texture.map_to_pixel(s)) for s in strokes]
        cv2.polylines(colour, centres, False, rgb, max(1, round(width / res)) + 2, cv2.LINE_8,
                      _SHIFT)


def _draw_crossings(vector_map: VectorMap, texture: GroundTexture, style: SceneAppearance,
                    scene_seed: int, alpha: np.ndarray, colour: np.ndarray) -> None:
    """Draw each crossing, clipped to its polygon (in place).

    Most crossings are zebras (bars along the long axis); a scene-dependent share are two
    transverse lines along the long sides, the other common marking (e.g. in US cities).
    """
    res = texture.resolution_m
    rows, cols = alpha.shape
    period = style.zebra_bar_m + style.zebra_gap_m
    for ring in vector_map.crossings:
        pts = clean_polyline(ring)
        if len(pts) < 3:
            continue
        px = texture.map_to_pixel(pts)
        if not _in_view(px, alpha.shape, 1.0):
            continue
        c0, r0 = np.maximum(np.floor(px.min(axis=0)).astype(int), 0)
        c1, r1 = np.minimum(np.ceil(px.max(axis=0)).astype(int) + 1, [cols, rows])
        if c1 <= c0 or r1 <= r0:
            continue
        mask = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
        cv2.fillPoly(mask, [_fixed(px - [c0, r0])], 255, cv2.LINE_AA, _SHIFT)
        axis, start = crossing_axis(pts)
        # Position of each ROI pixel centre along the long axis, metres.
        xs = texture.origin_xy[0] + (c0 + np.arange(c1 - c0)) * res
        ys = texture.origin_xy[1] + (r0 + np.arange(r1 - r0)) * res
        if line_pattern_rng(pts, scene_seed).random() < style.crossing_lines:
            normal = np.array([-axis[1], axis[0]])
            across = ys[:, None] * normal[1] + xs[None, :] * normal[0]
            sides = pts @ normal
            edge = np.minimum(across - sides.min(), sides.max() - across)
            bar = np.clip((_CROSSING_LINE_M - edge) / res + 0.5, 0.0, 1.0)
        else:
            along = ys[:, None] * axis[1] + xs[None, :] * axis[0] - start
            phase = np.mod(along - 0.5 * style.zebra_gap_m, period)
            # Anti-aliased bar edges: a one-pixel ramp at both sides of each bar.
            bar = np.clip(np.minimum(phase, style.zebra_bar_m - phase) / res + 0.5, 0.0, 1.0)
        stripes = (mask.astype(np.float32) * bar).astype(np.uint8)
        roi = alpha[r0:r1, c0:c1]
        np.maximum(roi, stripes, out=roi)
        colour[r0:r1, c0:c1][stripes > 0] = style.white_rgb.astype(np.uint8)


def _tyre_tracks(vector_map: VectorMap, origin: np.ndarray, shape: tuple[int, int],
                 resolution_m: float) -> np.ndarray:
    """(rows, cols) float32 in [0, 1]: worn wheel paths 0.85 m either side of lane centres."""
    tracks = np.zeros(shape, dtype=np.float32)
    thickness = max(1, round(_TRACK_WIDTH_M / resolution_m))
    for lane in vector_map.lanes:
        pts = clean_polyline(lane.centerline)
        if len(pts) < 2:
            continue
        px = (pts - origin) / resolution_m
        if not _in_view(px, shape, thickness):
            continue
        for side in (-_TRACK_OFFSET_M, _TRACK_OFFSET_M):
            path = (offset_polyline(pts, side) - origin) / resolution_m
            cv2.polylines(tracks, [_fixed(path)], False, 1.0, thickness, cv2.LINE_AA, _SHIFT)
    return cv2.GaussianBlur(tracks, (0, 0), 1.0)


def _zones(vector_map: VectorMap, texture: GroundTexture, style: SceneAppearance,
           shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Material zones of the texture.

    Returns:
        ``(zone, distance, coverage)``: (rows, cols) uint8 zone (0 road, 1 kerb, 2 sidewalk,
        3 verge), float32 signed distance to the road edge in metres (negative on the road),
        uint8 anti-aliased road coverage.
    """
    road = np.zeros(shape, dtype=np.uint8)
    rows, cols = shape
    for ring in vector_map.drivable_areas:
        pts = clean_polyline(ring)
        if len(pts) < 3:
            continue
        px = texture.map_to_pixel(pts)
        if not _in_view(px, shape, 1.0):
            continue
        # Each polygon separately, into its bounding box: fillPoly of a list uses even-odd
        # filling, which would cut holes where neighbouring drivable polygons overlap.
        c0, r0 = np.maximum(np.floor(px.min(axis=0)).astype(int) - 1, 0)
        c1, r1 = np.minimum(np.ceil(px.max(axis=0)).astype(int) + 2, [cols, rows])
        cover = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
        cv2.fillPoly(cover, [_fixed(px - [c0, r0])], 255, cv2.LINE_AA, _SHIFT)
        np.maximum(road[r0:r1, c0:c1], cover, out=road[r0:r1, c0:c1])
    # Distance to the road in metres outside it, from the union of all drivable polygons (so
    # seams between adjacent polygons get no kerb). Computed at half resolution and
    # interpolated: 4x cheaper, and the interpolation smooths the staircase of the iso-lines.
    half = ((cols + 1) // 2, (rows + 1) // 2)
    outside = np.where(cv2.resize(road, half, interpolation=cv2.INTER_AREA) >= 128, 0, 255)
    outside = outside.astype(np.uint8)
    # Signed: positive outside the road, negative inside (distance to the road's edge).
    dist = (cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_5)
            - cv2.distanceTransform(255 - outside, cv2.DIST_L2, cv2.DIST_MASK_5))
    dist = cv2.resize(dist, (cols, rows), interpolation=cv2.INTER_LINEAR)
    dist *= 2.0 * texture.resolution_m
    on_road = road >= 128
    dist[on_road] = np.minimum(dist[on_road], 0.0)
    zone = (road < 128).astype(np.uint8)
    zone += dist > style.kerb_width_m
    zone += dist > style.kerb_width_m + style.sidewalk_width_m
    return zone, dist, road


def _soften_edges(image: np.ndarray, colours: np.ndarray, coverage: np.ndarray,
                  dist: np.ndarray, style: SceneAppearance, resolution_m: float) -> None:
    """Blend the material edges over about one texel (in place).

    Without it the staircase of the raster shows where the texture is magnified near the camera.

    Args:
        image: (rows, cols, 3) uint8 zone colours.
        colours: (4, 3) float zone colours (road, kerb, sidewalk, verge).
        coverage: (rows, cols) uint8 anti-aliased road coverage.
        dist: (rows, cols) float32 signed road distance, metres.
        style: scene materials (band widths).
        resolution_m: metres per texel.
    """
    flat = image.reshape(-1, 3)
    # Bands outside the road, skipping those of zero width: (outer distance, colour).
    bands = [(w, c) for w, c in ((style.kerb_width_m, colours[1]),
                                 (style.sidewalk_width_m, colours[2])) if w > 0]
    bands.append((np.inf, colours[3]))
    # Road edge: the anti-aliased coverage mixes asphalt and the first band outside.
    edge = np.flatnonzero(cv2.inRange(coverage, 1, 254))
    frac = (coverage.ravel()[edge].astype(np.float32) / 255.0)[:, None]
    first = bands[0][1]
    flat[edge] = np.round(first + frac * (colours[0] - first)).astype(np.uint8)
    # Between bands: a one-texel ramp of the distance around each threshold (only texels
    # near the road can be on one; one scan finds them).
    last = sum(w for w, _ in bands[:-1]) + resolution_m
    near = np.flatnonzero(cv2.inRange(dist, 1e-6, last))
    near_dist = dist.ravel()[near]
    threshold = 0.0
    for (width, inner), (_, outer) in zip(bands[:-1], bands[1:], strict=True):
        threshold += width
        sel = np.abs(near_dist - threshold) < 0.5 * resolution_m
        frac = np.clip((near_dist[sel] - threshold) / resolution_m + 0.5, 0.0, 1.0)
        flat[near[sel]] = np.round(inner + frac[:, None] * (outer - inner)).astype(np.uint8)


def rasterise_ground(vector_map: VectorMap, center_xy: np.ndarray, half_size_m: float,
                     resolution_m: float, style: SceneAppearance, scene_seed: int,
                     align_px: int = 8) -> GroundTexture:
    """Rasterise the map around a point into a ground texture.

    Args:
        vector_map: the map, ``map`` frame.
        center_xy: (2,) map x, y the texture is centred on (the ego), metres.
        half_size_m: half the side of the square texture, metres.
        resolution_m: metres per texture pixel.
        style: scene materials.
        scene_seed: seed of the world-anchored noise and dash patterns.
        align_px: the origin is a multiple of this many pixels (a multiple of 4), so that
            textures drawn around different points agree pixel for pixel, including after
            ``align_px``-fold downsampling (the renderer's mip pyramid).

    Returns:
        A :class:`GroundTexture` of about ``2 * half_size_m / resolution_m`` pixels a side.

    Raises:
        ValueError: when the size or resolution is not positive.
    """
    if resolution_m <= 0 or half_size_m <= 0:
        raise ValueError(f'invalid texture size {half_size_m} m / resolution {resolution_m} m')
    if align_px < 1 or align_px % _LOW and _LOW % align_px:
        raise ValueError(f'align_px must divide or be a multiple of {_LOW}, got {align_px}')
    center = np.asarray(center_xy, dtype=np.float64)[:2]
    origin_px = tuple(int(np.floor((c - half_size_m) / resolution_m / align_px)) * align_px
                      for c in center)
    side = int(np.ceil((2.0 * half_size_m / resolution_m + align_px) / align_px)) * align_px + 1
    shape = (side, side)
    origin = np.array(origin_px, dtype=np.float64) * resolution_m
    texture = GroundTexture(np.empty(0), origin, resolution_m)

    zone, road_distance, coverage = _zones(vector_map, texture, style, shape)
    colours = np.stack([style.asphalt_rgb, style.kerb_rgb, style.sidewalk_rgb, style.verge_rgb])
    lut = np.zeros((1, 256, 3), dtype=np.uint8)
    lut[0, :4] = colours.round()
    image = cv2.LUT(cv2.cvtColor(zone, cv2.COLOR_GRAY2RGB), lut)  # (rows, cols, 3) uint8 materials
    _soften_edges(image, colours, coverage, road_distance, style, resolution_m)

    # Smooth fields at 1/4 resolution (their features are >= 2 m = 40 px), upsampled.
    low_shape = ((side + _LOW - 1) // _LOW, (side + _LOW - 1) // _LOW)
    low_res = resolution_m * _LOW
    coarse = world_noise(origin, low_shape, low_res, 8.0, scene_seed + 1)
    medium = world_noise(origin, low_shape, low_res, 2.0, scene_seed + 2)
    patches = world_noise(origin, low_shape, low_res, 4.0, scene_seed + 3)
    road_low = cv2.resize(zone, low_shape[::-1], interpolation=cv2.INTER_NEAREST) == 0
    shade = 1.0 + style.asphalt_variation * (coarse + 0.5 * medium)
    shade += style.patch_amount * np.clip((patches - 0.55) * 5.0, 0.0, 1.0) * road_low
    if style.tyre_tracks:
        tracks = _tyre_tracks(vector_map, origin, low_shape, low_res)
        shade -= style.tyre_tracks * tracks * road_low
    if style.shadow_strength > 0:
        shadow_noise = world_noise(origin, low_shape, low_res, 6.0, scene_seed + 4)
        threshold = 1.0 - 2.0 * style.shadow_coverage
        shade *= 1.0 - style.shadow_strength * np.clip((shadow_noise - threshold) * 6.0, 0, 1)
    medium_full = cv2.resize(medium, (side, side), interpolation=cv2.INTER_LINEAR)
    grain = grain_tile(origin_px, shape, scene_seed)

    alpha = np.zeros(shape, dtype=np.uint8)
    colour = np.zeros(shape + (3,), dtype=np.uint8)
    _draw_dividers(vector_map, texture, style, scene_seed, alpha, colour)
    _draw_crossings(vector_map, texture, style, scene_seed, alpha, colour)
    painted = np.flatnonzero(alpha)  # paint covers a few percent of the texture: blend there
    if len(painted):
        # Paint wear: blotchy loss of paint, worse where the medium noise is high.
        wear = 1.0 - style.paint_wear * (0.6 + 0.6 * medium_full.ravel()[painted]
                                         + 0.3 * grain.ravel()[painted])
        a = (alpha.ravel()[painted] * (1.0 / 255.0) * np.clip(wear, 0.35, 1.0))[:, None]
        flat, paint = image.reshape(-1, 3), colour.reshape(-1, 3)
        under = flat[painted].astype(np.float32)
        flat[painted] = np.round(under + a * (paint[painted] - under)).astype(np.uint8)

    shade_full = cv2.resize(shade, (side, side), interpolation=cv2.INTER_LINEAR)
    shade_full += style.grain * grain
    # Shade in 1/128 steps as uint8 (factors up to 2): 8-bit channel operations are several
    # times faster than float32 ones on a texture of millions of pixels.
    shade_u8 = np.clip(shade_full * 128.0, 0.0, 255.0).astype(np.uint8)
    image = cv2.multiply(image, cv2.cvtColor(shade_u8, cv2.COLOR_GRAY2RGB), scale=1.0 / 128.0)
    return GroundTexture(image, origin, resolution_m, road_distance)
