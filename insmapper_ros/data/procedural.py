"""Procedural worlds: random road layouts with a lane graph and an ego drive (ROS-free).

Layouts (``kind``):

- ``straight``: one straight road, 1-3 lanes a side (sometimes one-way), mid-block crossings.
- ``curved``: the same along bends of 40-320 m radius.
- ``junction4`` / ``junction3``: a 4-way or T junction of two-way roads whose arms may bend
  further out; crossings across the arms, rounded kerbs, and turning connectors (straight
  through from every lane, right turn from the right-most, left turn from the left-most lane)
  so that the centerline graph branches and splits at the junction.

Every road has 2.8-3.8 m lanes, optional paved verges (0.3-2.5 m), and paint drawn from solid /
dashed white lane lines, solid / dashed / double yellow or no centre line and optional edge
lines; paint stops at crossings and before the junction. Lanes are split into 25-60 m segments
like Argoverse 2 lane segments, linked through successors / predecessors.

The ego follows a lane centre (a random route through the lane graph, with a small smooth
lateral wander) at 5-15 m/s; base_link is at ground level (z = 0), flat ground. Junction drives
cross the junction. The whole layout is rotated and shifted at random in the map frame so that
absolute coordinates carry no information. Everything is deterministic from ``seed``.
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict

import numpy as np

from insmapper_ros.data.polyline import resample_by_spacing
from insmapper_ros.data.procedural_road import Road, reference_curve, sample_spec, segment_breaks
from insmapper_ros.data.world import EgoPose, World
from insmapper_ros.errors import ConfigError
from insmapper_ros.geometry import make_transform
from insmapper_ros.rig import Rig
from insmapper_ros.vector_map import Lane, PaintedLine, VectorMap

KINDS: tuple[str, ...] = ('straight', 'curved', 'junction4', 'junction3')
KIND_WEIGHTS: tuple[float, ...] = (0.15, 0.25, 0.35, 0.25)
BASE_STAMP_NS = 1_600_000_000_000_000_000
SEED_STAMP_STEP_NS = 100_000_000_000  # 100 s between the base times of consecutive seeds
SPEED_RANGE_MPS = (5.0, 15.0)


@dataclasses.dataclass
class _Layout:
    """Geometry being assembled in the layout's local frame."""

    dividers: list[PaintedLine] = dataclasses.field(default_factory=list)
    crossings: list[np.ndarray] = dataclasses.field(default_factory=list)
    drivable: list[np.ndarray] = dataclasses.field(default_factory=list)
    lanes: dict[str, Lane] = dataclasses.field(default_factory=dict)
    starts: list[str] = dataclasses.field(default_factory=list)
    start_distance_m: float = 20.0

    def add_lanes(self, lanes: list[Lane]) -> None:
        for lane in lanes:
            self.lanes[lane.id] = lane


def _straight_layout(rng: np.random.Generator, drive_m: float, curved: bool) -> _Layout:
    """One road; the drive starts 35-50 m after its start and ends 40+ m before its end."""
    start_m = float(rng.uniform(35.0, 50.0))
    length_m = start_m + drive_m + 45.0
    spec = sample_spec(rng, one_way_p=0.15)
    ref = reference_curve(rng, np.zeros(2), 0.0, length_m,
                          min_radius_m=float(rng.uniform(40.0, 80.0)) if curved else None)
    road = Road('r0', ref, spec)
    layout = _Layout(start_distance_m=start_m)
    for _ in range(int(rng.choice([0, 1, 2], p=[0.3, 0.45, 0.25]))):
        s0 = float(rng.uniform(0.2, 0.8) * length_m)
        layout.crossings.append(road.add_crossing(s0, float(rng.uniform(3.0, 5.0))))
    layout.drivable.append(road.drivable_area())
    layout.dividers.extend(road.markings())
    lanes, fwd, bwd = road.lanes(segment_breaks(rng, road.length))
    layout.add_lanes(lanes)
    layout.starts = [ids[0] for ids in fwd + bwd]
    return layout


def _bezier(p0: np.ndarray, h0: np.ndarray, p3: np.ndarray, h3: np.ndarray,
            scale: float = 0.4) -> np.ndarray:
    """Cubic Bezier from p0 leaving along h0 to p3 arriving along h3, (M, 2) points."""
    d = scale * float(np.linalg.norm(p3 - p0))
    p1, p2 = p0 + d * h0, p3 - d * h3
    t = np.linspace(0.0, 1.0, max(8, int(np.linalg.norm(p3 - p0) / 0.25)))[:, None]
    return ((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2
            + t ** 3 * p3)


def _junction_layout(rng: np.random.Generator, n_arms: int, drive_m: float) -> _Layout:
    """Arms leave the centre outwards; an arm's forward lanes leave, its backward lanes enter.

    The drive reaches the junction after 20-70 % of ``drive_m``.
    """
    arm_length_m = drive_m + 60.0
    through = sample_spec(rng)
    if n_arms == 4:
        angles = np.radians([0.0, 90.0 + rng.uniform(-15, 15), 180.0 + rng.uniform(-8, 8),
                             270.0 + rng.uniform(-15, 15)])
        cross = sample_spec(rng)
        specs = [through, cross, through.reversed(), cross.reversed()]
    else:
        angles = np.radians([0.0, 90.0 + rng.uniform(-20, 20), 180.0 + rng.uniform(-8, 8)])
        specs = [through, sample_spec(rng), through.reversed()]
    half_width = max(max(-s.right_edge_m, s.left_edge_m) for s in specs)
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi]))
    r0 = half_width / np.tan(gaps.min() / 2) + float(rng.uniform(1.0, 5.0))
    roads = []
    for i, (angle, spec) in enumerate(zip(angles, specs, strict=True)):
        u = np.array([np.cos(angle), np.sin(angle)])
        bend = float(rng.uniform(120.0, 400.0)) if rng.random() < 0.4 else None
        ref = reference_curve(rng, r0 * u, float(angle), arm_length_m, bend,
                              straight_start_m=25.0)
        roads.append(Road(f'arm{i}', ref, spec))
    layout = _Layout()
    fwd_ids, bwd_ids = [], []
    for road in roads:
        paint_from = float(rng.uniform(0.5, 2.5))
        if rng.random() < 0.7:
            crossing = road.add_crossing(float(rng.uniform(0.5, 3.0)), float(rng.uniform(3, 5)))
            layout.crossings.append(crossing)
            paint_from = road.crossings[-1][1] + float(rng.uniform(1.0, 3.0))
        layout.drivable.append(road.drivable_area())
        layout.dividers.extend(road.markings(s0=paint_from))
        lanes, fwd, bwd = road.lanes(segment_breaks(rng, road.length))
        layout.add_lanes(lanes)
        fwd_ids.append(fwd)
        bwd_ids.append(bwd)
    layout.drivable.append(_junction_core(roads))
    succ: dict[str, list[str]] = defaultdict(list)
    pred: dict[str, list[str]] = defaultdict(list)
    for i, road_in in enumerate(roads):
        heading_in = -road_in.direction(0.0)
        for j, road_out in enumerate(roads):
            if i == j:
                continue
            turn = np.angle(np.exp(1j * (angles[j] - angles[i] - np.pi)))
            n_in, n_out = road_in.spec.n_backward, road_out.spec.n_forward
            if abs(turn) < np.radians(45):
                pairs = [(k, min(k, n_out - 1)) for k in range(n_in)]
            elif turn < 0:
                pairs = [(n_in - 1, n_out - 1)]
            else:
                pairs = [(0, 0)]
            for k, m in pairs:
                p0 = road_in.point(0.0, road_in.backward_offset(k))
                p3 = road_out.point(0.0, road_out.forward_offset(m))
                line = _bezier(p0, heading_in, p3, road_out.direction(0.0))
                cid = f'conn_{i}{k}_{j}{m}'
                in_id, out_id = bwd_ids[i][k][-1], fwd_ids[j][m][0]
                layout.lanes[cid] = Lane(id=cid, centerline=resample_by_spacing(line, 1.0),
                                         successors=(out_id,), predecessors=(in_id,))
                succ[in_id].append(cid)
                pred[out_id].append(cid)
    for lane_id in list(layout.lanes):
        lane = layout.lanes[lane_id]
        layout.lanes[lane_id] = dataclasses.replace(
            lane, successors=lane.successors + tuple(succ[lane_id]),
            predecessors=lane.predecessors + tuple(pred[lane_id]))
    layout.starts = [ids[0] for arm in bwd_ids for ids in arm]
    layout.start_distance_m = float(arm_length_m - rng.uniform(0.2, 0.7) * drive_m)
    return layout


def _junction_core(roads: list[Road]) -> np.ndarray:
    """Paved junction area: the arms' end edges joined by rounded kerbs (counter-clockwise)."""
    ring = []
    for i, road in enumerate(roads):
        nxt = roads[(i + 1) % len(roads)]
        right = road.point(0.0, road.spec.right_edge_m)
        left = road.point(0.0, road.spec.left_edge_m)
        nxt_right = nxt.point(0.0, nxt.spec.right_edge_m)
        ring.append(right)
        fillet = _bezier(left, -road.direction(0.0), nxt_right, nxt.direction(0.0), scale=0.3)
        ring.extend(fillet[:-1])
    return np.array(ring)


def _route(layout: _Layout, rng: np.random.Generator, start: str, min_length_m: float,
           ) -> np.ndarray:
    """Concatenated centre path from lane ``start`` along random successors."""
    parts, length, lane_id, seen = [], 0.0, start, set()
    while lane_id is not None and lane_id not in seen and length < min_length_m:
        seen.add(lane_id)
        lane = layout.lanes[lane_id]
        parts.append(lane.centerline if not parts else lane.centerline[1:])
        length += float(np.linalg.norm(np.diff(lane.centerline, axis=0), axis=1).sum())
        options = [s for s in lane.successors if s in layout.lanes]
        lane_id = str(rng.choice(options)) if options else None
    return np.concatenate(parts, axis=0)


def _speed_profile(rng: np.random.Generator, num_poses: int, interval_s: float) -> np.ndarray:
    """(num_poses,) ego speed in m/s, a slow wave around a cruise speed within 5-15 m/s."""
    t = np.arange(num_poses) * interval_s
    v0 = rng.uniform(*SPEED_RANGE_MPS)
    wave = rng.uniform(0.5, 2.0) * np.sin(t / rng.uniform(3.0, 8.0) + rng.uniform(0, 2 * np.pi))
    return np.clip(v0 + wave, *SPEED_RANGE_MPS)


def _ego_poses(rng: np.random.Generator, path: np.ndarray, start_m: float, speed: np.ndarray,
               interval_s: float, base_stamp_ns: int) -> tuple[EgoPose, ...]:
    path = resample_by_spacing(path, 0.25)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    t = np.arange(len(speed)) * interval_s
    s = start_m + np.concatenate([[0.0], np.cumsum(speed[:-1] * interval_s)])
    s = np.clip(s, 0.0, cum[-1] - 1.0)
    amp, wavelength, phase = rng.uniform(0.0, 0.3), rng.uniform(40.0, 120.0), rng.uniform(0, 6.3)
    poses = []
    for i, si in enumerate(s):
        p0 = np.array([np.interp(si, cum, path[:, 0]), np.interp(si, cum, path[:, 1])])
        p1 = np.array([np.interp(si + 1.0, cum, path[:, 0]),
                       np.interp(si + 1.0, cum, path[:, 1])])
        tangent = (p1 - p0) / max(float(np.linalg.norm(p1 - p0)), 1e-9)
        normal = np.array([-tangent[1], tangent[0]])
        lateral = amp * np.sin(2 * np.pi * si / wavelength + phase)
        slope = amp * 2 * np.pi / wavelength * np.cos(2 * np.pi * si / wavelength + phase)
        yaw = float(np.arctan2(tangent[1], tangent[0]) + np.arctan(slope))
        c, sn = np.cos(yaw), np.sin(yaw)
        xy = p0 + lateral * normal
        pose = make_transform(np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]]),
                              [xy[0], xy[1], 0.0])
        stamp = base_stamp_ns + int(round(t[i] * 1e9))
        poses.append(EgoPose(stamp_ns=stamp, map_from_base=pose))
    return tuple(poses)


def _place(layout: _Layout, rotation: np.ndarray, offset: np.ndarray) -> VectorMap:
    def f(points: np.ndarray) -> np.ndarray:
        return np.asarray(points) @ rotation.T + offset

    return VectorMap(
        name='procedural',
        dividers=tuple(dataclasses.replace(d, points=f(d.points)) for d in layout.dividers),
        crossings=tuple(f(c) for c in layout.crossings),
        drivable_areas=tuple(f(a) for a in layout.drivable),
        lanes=tuple(dataclasses.replace(lane, centerline=f(lane.centerline))
                    for lane in layout.lanes.values()))


def generate_world(seed: int, rig: Rig, num_poses: int = 40, interval_s: float = 0.5,
                   kind: str | None = None) -> World:
    """A random world, deterministic from ``seed``.

    Args:
        seed: random seed (any int >= 0).
        rig: camera rig mounted on the ego vehicle.
        num_poses: number of keyframe poses.
        interval_s: time between poses, seconds.
        kind: one of :data:`KINDS`, or ``None`` to draw it from the seed.

    Returns:
        A :class:`World` named ``procedural-<seed>-<kind>``; poses have ``stamp_ns`` from
        ``BASE_STAMP_NS + (seed % 1e6) * 100 s`` on, base_link at z = 0, flat ground
        (``ground_height`` is None).

    Raises:
        ConfigError: for an unknown kind, a negative seed or non-positive counts.
    """
    if kind is not None and kind not in KINDS:
        raise ConfigError(f'unknown procedural world kind {kind!r}; known: {list(KINDS)}')
    if seed < 0 or num_poses < 1 or interval_s <= 0:
        raise ConfigError(f'generate_world: invalid seed={seed}, num_poses={num_poses} or '
                          f'interval_s={interval_s}')
    rng = np.random.default_rng(seed)
    kind = kind if kind is not None else str(rng.choice(KINDS, p=KIND_WEIGHTS))
    speed = _speed_profile(rng, num_poses, interval_s)
    drive_m = float(np.sum(speed[:-1]) * interval_s)
    if kind in ('straight', 'curved'):
        layout = _straight_layout(rng, drive_m, curved=kind == 'curved')
    else:
        layout = _junction_layout(rng, 4 if kind == 'junction4' else 3, drive_m)
    start = str(rng.choice(layout.starts))
    path = _route(layout, rng, start, layout.start_distance_m + drive_m + 40.0)
    stamp = BASE_STAMP_NS + (seed % 1_000_000) * SEED_STAMP_STEP_NS
    poses = _ego_poses(rng, path, layout.start_distance_m, speed, interval_s, stamp)
    angle = rng.uniform(-np.pi, np.pi)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    offset = rng.uniform(-300.0, 300.0, size=2)
    vector_map = _place(layout, rotation, offset)
    placed = []
    for pose in poses:
        m = pose.map_from_base.copy()
        m[:2, :2] = rotation @ m[:2, :2]
        m[:2, 3] = rotation @ m[:2, 3] + offset
        placed.append(EgoPose(stamp_ns=pose.stamp_ns, map_from_base=m))
    return World(name=f'procedural-{seed}-{kind}', vector_map=vector_map, poses=tuple(placed),
                 rig=rig)
