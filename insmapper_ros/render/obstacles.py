"""Upright boxes (poles, trees, buildings, parked cars) that occlude the ground behind them.

Placement is world-anchored: the ``map`` plane is cut into square cells, each cell hashes (with
the scene seed) to one candidate position and kind, and a candidate is kept only where the
ground texture's road distance allows it (poles and trees on the verge close to the kerb,
buildings well back from the road, cars parked along the kerb on the drivable area). The same
scene therefore shows the same objects from every frame. Only parked cars stand on the road;
they hide the kerb, edge lines and whatever lies behind them, as parked cars do.

Boxes are drawn with the painter's algorithm (far to near, back faces culled), clipped at the
camera's near plane and hazed with distance like the ground. On request the same pass writes
each drawn face's exact depth into a depth image, z-buffered (:func:`draw_boxes`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from insmapper_ros.render.noise import cell_values
from insmapper_ros.render.texture import GroundTexture

_CELL_M = 8.0  # one candidate object per cell of this size
_NEAR_M = 0.1  # near clipping plane, metres in front of the camera
_SHIFT = 3  # cv2 fixed-point bits

_CAR_COLOURS = np.array([
    [225.0, 225.0, 225.0], [35.0, 35.0, 38.0], [165.0, 168.0, 172.0], [110.0, 112.0, 115.0],
    [150.0, 30.0, 30.0], [40.0, 60.0, 130.0],
])
_BUILDING_COLOURS = np.array([
    [150.0, 90.0, 70.0], [185.0, 170.0, 145.0], [150.0, 150.0, 150.0], [110.0, 105.0, 100.0],
    [200.0, 195.0, 185.0],
])


@dataclass(frozen=True)
class Box:
    """An upright box standing on (or floating above, for a tree crown) the ground.

    Attributes:
        center_xy: (2,) map x, y of the footprint centre, metres.
        yaw: heading of the length axis in the ``map`` frame, radians.
        length_m: extent along the heading, metres.
        width_m: extent across the heading, metres.
        height_m: vertical extent, metres.
        base_m: height of the bottom face above the ground, metres.
        rgb: (3,) base colour in [0, 255].
    """

    center_xy: np.ndarray
    yaw: float
    length_m: float
    width_m: float
    height_m: float
    base_m: float
    rgb: np.ndarray


def _footprint(center: np.ndarray, yaw: float, length: float, width: float) -> np.ndarray:
    """(4, 2) footprint corners, counter-clockwise seen from above."""
    c, s = np.cos(yaw), np.sin(yaw)
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [0.5 * length, 0.5 * width]
    return center + half @ np.array([[c, s], [-s, c]])


def _car(center: np.ndarray, yaw: float, u: np.ndarray) -> list[Box]:
    """A parked car: dark wheel block, body and a narrower cabin."""
    length, width = 4.2 + 0.6 * u[5], 1.75 + 0.15 * u[6]
    paint = _CAR_COLOURS[int(u[7] * len(_CAR_COLOURS)) % len(_CAR_COLOURS)] * (0.9 + 0.2 * u[4])
    return [Box(center, yaw, length - 0.5, width - 0.2, 0.3, 0.0, np.array([30.0, 30.0, 32.0])),
            Box(center, yaw, length, width, 0.75, 0.3, paint),
            Box(center, yaw, 0.55 * length, 0.9 * width, 0.5, 1.05,
                np.array([55.0, 62.0, 70.0]))]  # glass-dark cabin


def _candidate(u: np.ndarray, center: np.ndarray, distance: float, edge_yaw: float,
               density: np.ndarray) -> list[Box]:
    """The object(s) one cell's uniforms ``u`` (8,) give at a point this far from the road.

    ``distance`` is signed (negative on the road), ``edge_yaw`` the direction of the nearby
    road edge, and ``density`` (4,) the scene's probability of a pole, tree, building and
    parked car per cell.
    """
    yaw = float(u[3] * np.pi)
    if -2.3 <= distance <= -1.0 and u[2] < density[3]:  # car parked along the kerb
        return _car(center, edge_yaw + (np.pi if u[3] < 0.5 else 0.0), u)
    if 0.6 <= distance <= 2.5 and u[2] < density[0]:  # pole (street light, sign post)
        grey = 80.0 + 70.0 * u[4]
        return [Box(center, yaw, 0.22, 0.22, 4.0 + 4.0 * u[5], 0.0, np.full(3, grey))]
    if 1.0 <= distance <= 4.0 and u[2] < density[1]:  # tree: trunk and crown
        trunk = 2.2 + 1.5 * u[5]
        crown = 2.0 + 2.5 * u[6]
        green = np.array([55.0, 85.0, 40.0]) * (0.7 + 0.6 * u[4])
        return [Box(center, yaw, 0.35, 0.35, trunk, 0.0, np.array([90.0, 70.0, 55.0])),
                Box(center, yaw, crown, crown, 1.5 + 2.5 * u[7], trunk, green)]
    if distance >= 12.0 and u[2] < density[2]:  # building
        length, width = 8.0 + 14.0 * u[5], 6.0 + 8.0 * u[6]
        if distance < 0.5 * np.hypot(length, width) + 2.0:
            return []
        colour = _BUILDING_COLOURS[int(u[4] * len(_BUILDING_COLOURS)) % len(_BUILDING_COLOURS)]
        return [Box(center, yaw, length, width, 4.0 + 16.0 * u[7], 0.0,
                    colour * (0.8 + 0.4 * u[0]))]
    return []


def place_boxes(texture: GroundTexture, scene_seed: int, center_xy: np.ndarray,
                radius_m: float, parked_cars: bool = True) -> list[Box]:
    """World-anchored roadside objects within ``radius_m`` of a point.

    Args:
        texture: ground texture with ``road_distance_m``; objects are placed only where it
            knows the distance to the road.
        scene_seed: scene seed.
        center_xy: (2,) map x, y (the ego), metres.
        radius_m: placement radius, metres.
        parked_cars: also park cars along the kerbs, on the drivable area.

    Returns:
        Boxes; poles, trees and buildings stay off the drivable area, parked cars stay within
        2.3 m of its edge.
    """
    if texture.road_distance_m is None:
        return []
    lo = np.floor((np.asarray(center_xy) - radius_m) / _CELL_M).astype(int)
    hi = np.floor((np.asarray(center_xy) + radius_m) / _CELL_M).astype(int)
    ix, iy = np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1)
    # (8, ny, nx) uniforms per cell, from 8 hash streams.
    u = np.stack([0.5 * (cell_values(ix, iy, scene_seed * 16 + k + 11) + 1.0)
                  for k in range(8)])
    gx, gy = np.meshgrid(ix, iy)
    points = np.stack([(gx + u[0]) * _CELL_M, (gy + u[1]) * _CELL_M], axis=-1).reshape(-1, 2)
    u = u.reshape(8, -1)
    distance = texture.road_distance_at(points)
    # Road edge direction: perpendicular to the gradient of the distance.
    step = np.array([[0.5, 0.0], [0.0, 0.5]])
    with np.errstate(invalid='ignore'):  # inf - inf off the texture: NaN, skipped below
        grad = np.stack([texture.road_distance_at(points + d)
                         - texture.road_distance_at(points - d) for d in step], axis=1)
    edge_yaw = np.arctan2(grad[:, 0], -grad[:, 1])
    # Per scene: rural (few objects) to dense urban.
    density = 0.5 * (cell_values(np.arange(4), np.zeros(1), scene_seed * 16 + 7)[0] + 1.0)
    density *= np.array([0.35, 0.45, 0.5, 0.6 if parked_cars else 0.0])
    boxes = []
    for i in np.flatnonzero(np.isfinite(distance) & np.all(np.isfinite(grad), axis=1)):
        for box in _candidate(u[:, i], points[i], float(distance[i]), float(edge_yaw[i]),
                              density):
            corners = texture.road_distance_at(
                _footprint(box.center_xy, box.yaw, box.length_m, box.width_m))
            if distance[i] < 0:
                ok = np.all((corners > -4.0) & (corners < 0.5))
            else:
                ok = np.all(corners > 0.3)
            if ok:
                boxes.append(box)
    return boxes


def _clip_near(points: np.ndarray) -> np.ndarray:
    """Clip a convex polygon (N, 3) in optical coordinates to z >= _NEAR_M."""
    out = []
    for a, b in zip(points, np.roll(points, -1, axis=0), strict=True):
        a_in, b_in = a[2] >= _NEAR_M, b[2] >= _NEAR_M
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (_NEAR_M - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


def _face_depth(depth: np.ndarray, fixed: np.ndarray, optical: np.ndarray,
                normal_optical: np.ndarray, intrinsics: np.ndarray) -> None:
    """Write one drawn face's depth into ``depth`` (in place) where it is the nearer surface.

    A z-buffer test against what ``depth`` holds (the ground, earlier faces; 0 = nothing):
    the rasteriser also fills pixels whose centre lies just outside the polygon, where the
    face's plane, extended, would lie behind the ground that is really seen there.

    Args:
        depth: (H, W) float32 metres along the optical axis.
        fixed: (M, 2) int32 polygon pixels with :data:`_SHIFT` fractional bits, as drawn.
        optical: (M, 3) the polygon in optical coordinates (clipped at the near plane).
        normal_optical: (3,) the face's unit normal in optical coordinates.
        intrinsics: (3, 3) camera K (pinhole, no skew: the renderer's rays).
    """
    height, width = depth.shape
    lo = np.maximum(fixed.min(axis=0) >> _SHIFT, 0)
    hi = np.minimum((fixed.max(axis=0) >> _SHIFT) + 2, [width, height])
    if np.any(hi <= lo):
        return
    # The pixels fillConvexPoly colours without anti-aliasing (pixel centres inside).
    mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), dtype=np.uint8)
    cv2.fillConvexPoly(mask, fixed - (lo << _SHIFT).astype(np.int32), 1, cv2.LINE_8, _SHIFT)
    rows, cols = np.nonzero(mask)
    if not len(rows):
        return
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    # The ray (a, b, 1) z meets the face's plane n . p = n . p0 at z = n . p0 / n . (a, b, 1).
    a = (cols + lo[0] - cx) / fx
    b = (rows + lo[1] - cy) / fy
    denom = normal_optical[0] * a + normal_optical[1] * b + normal_optical[2]
    with np.errstate(divide='ignore', invalid='ignore'):
        z = float(normal_optical @ optical[0]) / denom
    rows, cols = rows + lo[1], cols + lo[0]
    current = depth[rows, cols]
    ok = np.isfinite(z) & (z >= _NEAR_M) & ((current <= 0) | (z < current))
    depth[rows[ok], cols[ok]] = z[ok]


def draw_boxes(image: np.ndarray, boxes: list[Box], intrinsics: np.ndarray,
               map_from_optical: np.ndarray, ground_normal: np.ndarray, ground_offset: float,
               haze_rgb: np.ndarray, fade_m: tuple[float, float],
               sun_direction: np.ndarray, depth: np.ndarray | None = None) -> None:
    """Draw boxes into one camera image (in place).

    Args:
        image: (H, W, 3) uint8 RGB, modified in place.
        boxes: boxes to draw.
        intrinsics: (3, 3) camera K.
        map_from_optical: (4, 4) camera pose.
        ground_normal: (3,) unit normal of the camera's ground plane (``map`` frame).
        ground_offset: plane offset, ``normal . p = offset``.
        haze_rgb: (3,) colour objects fade into with distance.
        fade_m: (start, end) of the haze, metres; boxes beyond the end are skipped.
        sun_direction: (3,) unit vector towards the sun (``map`` frame) for face shading.
        depth: optional (H, W) float32 depth image (metres along the optical axis, 0 = none),
            modified in place: every pixel a face covers takes the face's depth where that is
            nearer than the depth already there (a z-buffer; the image's painter's order shows
            the same surface except where it sorts two boxes wrongly); a face's anti-aliased
            rim, blended into the image, is not counted.
    """
    origin = map_from_optical[:3, 3]
    optical_from_map = np.linalg.inv(map_from_optical)
    distances = [float(np.linalg.norm(b.center_xy - origin[:2])) for b in boxes]
    for dist, box in sorted(zip(distances, boxes, strict=True), key=lambda p: -p[0]):
        if dist - 0.5 * np.hypot(box.length_m, box.width_m) > fade_m[1]:
            continue
        foot = _footprint(box.center_xy, box.yaw, box.length_m, box.width_m)
        # Ground height under the centre on the camera's plane n . p = offset.
        cx, cy = box.center_xy
        z0 = (ground_offset - ground_normal[0] * cx - ground_normal[1] * cy) / ground_normal[2]
        bottom = np.column_stack([foot, np.full(4, z0 + box.base_m)])
        top = bottom + [0.0, 0.0, box.height_m]
        faces = [(np.array([bottom[i], bottom[(i + 1) % 4], top[(i + 1) % 4], top[i]]))
                 for i in range(4)] + [top]
        fog = float(np.clip((dist - fade_m[0]) / max(fade_m[1] - fade_m[0], 1e-6), 0.0, 1.0))
        for face in faces:
            normal = np.cross(face[1] - face[0], face[2] - face[0])
            normal /= np.linalg.norm(normal)
            if normal @ (face.mean(axis=0) - origin) >= 0:
                continue  # back face
            light = 0.55 + 0.45 * max(0.0, float(normal @ sun_direction))
            colour = box.rgb * light
            colour = colour + fog * (haze_rgb - colour)
            optical = _clip_near(face @ optical_from_map[:3, :3].T + optical_from_map[:3, 3])
            if len(optical) < 3:
                continue
            pixels = optical @ intrinsics.T
            pixels = pixels[:, :2] / pixels[:, 2:3]
            fixed = np.round(pixels * (1 << _SHIFT)).astype(np.int64)
            fixed = np.clip(fixed, -(2 ** 28), 2 ** 28).astype(np.int32)
            cv2.fillConvexPoly(image, fixed, tuple(float(c) for c in colour), cv2.LINE_AA,
                               _SHIFT)
            if depth is not None:
                _face_depth(depth, fixed, optical, optical_from_map[:3, :3] @ normal,
                            intrinsics)
