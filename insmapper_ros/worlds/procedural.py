"""Procedural worlds: random road layouts with a lane graph and an ego drive (ROS-free).

Layouts (``kind``):

- ``straight``: one straight road, 1-3 lanes a side (sometimes one-way), mid-block crossings.
- ``curved``: the same along bends of 40-320 m radius.
- ``junction4`` / ``junction3``: a 4-way or T junction of two-way roads whose arms may bend
  further out; crossings across the arms, rounded kerbs, and turning connectors (straight
  through from every lane, right turn from the right-most, left turn from the left-most lane)
  so that the centerline graph branches and splits at the junction.
- ``corridor``: a main road through two junctions (T or 4-way each) 30-110 m apart.

Every road has 2.8-3.8 m lanes, optional paved verges (0.3-2.5 m; with edge lines often bike
lanes, which are lanes of the graph as in Argoverse 2), often driveway notches in the kerbs
(Pittsburgh streets are full of them), sometimes a painted median that becomes a left-turn
pocket lane before a junction (a branch of the centerline graph mid-road), and paint drawn
from solid / dashed white lane lines, solid / dashed / double yellow or no centre line and
optional edge lines; paint stops at crossings and before the junction. Lanes are split into
25-60 m segments like Argoverse 2 lane segments, linked through successors / predecessors.

Not modelled: hills (the ground is flat), one-way junction arms, lane drops, roundabouts,
stop lines, parked cars.

The ego follows a lane centre (a random route through the lane graph, with a small smooth
lateral wander) at 5-15 m/s; base_link is at ground level (z = 0), flat ground. Junction drives
cross the junction. The whole layout is rotated and shifted at random in the map frame so that
absolute coordinates carry no information. Everything is deterministic from ``seed``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from insmapper_ros.errors import ConfigError
from insmapper_ros.geometry import make_transform
from insmapper_ros.polyline import resample_by_spacing
from insmapper_ros.rig import Rig
from insmapper_ros.vector_map import Lane, PaintedLine, VectorMap
from insmapper_ros.world import EgoPose, World
from insmapper_ros.worlds.procedural_junction import (
    Arm,
    connect_junction,
    core_radius,
    junction_core,
)
from insmapper_ros.worlds.procedural_road import Road, reference_curve, sample_spec, segment_breaks

KINDS: tuple[str, ...] = ('straight', 'curved', 'junction4', 'junction3', 'corridor')
KIND_WEIGHTS: tuple[float, ...] = (0.1, 0.2, 0.25, 0.2, 0.25)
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
    for _ in range(int(rng.choice([0, 1, 2], p=[0.2, 0.45, 0.35]))):
        s0 = float(rng.uniform(0.2, 0.8) * length_m)
        layout.crossings.append(road.add_crossing(s0, float(rng.uniform(3.0, 5.0))))
    layout.drivable.append(road.drivable_area())
    if rng.random() < 0.6:
        layout.drivable.extend(road.driveways(rng))
    layout.dividers.extend(road.markings())
    lanes, fwd, bwd = road.lanes(segment_breaks(rng, road.length))
    layout.add_lanes(lanes)
    layout.starts = [ids[0] for ids in fwd + bwd]
    return layout


def _add_road(rng: np.random.Generator, layout: _Layout, road: Road, junction_start: bool,
              junction_end: bool) -> tuple[list[list[str]], list[list[str]], dict[bool, str]]:
    """Add a road's surface, paint and lanes; junction ends get crossings and a paint gap.

    On roads with a median, junction ends usually get a left-turn pocket lane.

    Returns:
        (forward_ids, backward_ids) of :meth:`Road.lanes` and the pocket lane id per junction
        end (key: ``at_start``).
    """
    s0, s1 = 0.0, road.length
    if junction_start:
        s0 = float(rng.uniform(0.5, 2.5))
        if rng.random() < 0.8:
            c0, width = float(rng.uniform(0.5, 3.0)), float(rng.uniform(3.0, 5.0))
            layout.crossings.append(road.add_crossing(c0, width))
            s0 = c0 + width + float(rng.uniform(1.0, 3.0))
    if junction_end:
        s1 = road.length - float(rng.uniform(0.5, 2.5))
        if rng.random() < 0.8:
            c1, width = road.length - float(rng.uniform(0.5, 3.0)), float(rng.uniform(3.0, 5.0))
            layout.crossings.append(road.add_crossing(c1 - width, width))
            s1 = c1 - width - float(rng.uniform(1.0, 3.0))
    layout.drivable.append(road.drivable_area())
    if rng.random() < 0.6:
        layout.drivable.extend(road.driveways(rng))
    layout.dividers.extend(road.markings(s0=s0, s1=s1))
    breaks = segment_breaks(rng, road.length)
    pockets = {}
    spec = road.spec
    for at_start, wanted, n_in in ((True, junction_start, spec.n_backward),
                                   (False, junction_end, spec.n_forward)):
        length, taper = float(rng.uniform(20.0, 40.0)), float(rng.uniform(8.0, 15.0))
        if (wanted and spec.median_m > 0 and n_in > 0 and rng.random() < 0.8
                and length + taper < road.length / 2 - 5.0):
            pockets[at_start] = road.pocket(at_start, length, taper)
            breaks = np.unique(np.append(breaks, pockets[at_start][0]))
    lanes, fwd, bwd = road.lanes(breaks)
    layout.add_lanes(lanes)
    pocket_ids = {at_start: _link_pocket(layout, road, at_start, path, bwd if at_start else fwd)
                  for at_start, (_, path) in pockets.items()}
    return fwd, bwd, pocket_ids


def _link_pocket(layout: _Layout, road: Road, at_start: bool, path: np.ndarray,
                 entering: list[list[str]]) -> str:
    """Add a pocket lane branching off the segment of entering lane 0 that ends at its start."""
    branch_from = min(entering[0],
                      key=lambda i: np.linalg.norm(layout.lanes[i].centerline[-1] - path[0]))
    pid = f'{road.name}_pocket_{"start" if at_start else "end"}'
    layout.lanes[pid] = Lane(id=pid, centerline=resample_by_spacing(path, 1.0),
                             predecessors=(branch_from,))
    lane = layout.lanes[branch_from]
    layout.lanes[branch_from] = dataclasses.replace(lane, successors=lane.successors + (pid,))
    return pid


def _junction_layout(rng: np.random.Generator, n_arms: int, drive_m: float) -> _Layout:
    """One junction; arms leave the centre, their forward lanes leave and backward lanes enter.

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
    r0 = core_radius(rng, specs, angles)
    layout = _Layout()
    arms = []
    for i, (angle, spec) in enumerate(zip(angles, specs, strict=True)):
        u = np.array([np.cos(angle), np.sin(angle)])
        bend = float(rng.uniform(120.0, 400.0)) if rng.random() < 0.4 else None
        ref = reference_curve(rng, r0 * u, float(angle), arm_length_m, bend,
                              straight_start_m=25.0)
        road = Road(f'arm{i}', ref, spec)
        fwd, bwd, pockets = _add_road(rng, layout, road, junction_start=True, junction_end=False)
        arms.append(Arm(road, fwd, bwd, pocket_id=pockets.get(True)))
    layout.drivable.append(junction_core(arms))
    connect_junction('j0', arms, layout.lanes)
    layout.starts = [ids[0] for arm in arms for ids in arm.backward_ids]
    layout.start_distance_m = float(arm_length_m - rng.uniform(0.2, 0.7) * drive_m)
    return layout


def _corridor_layout(rng: np.random.Generator, drive_m: float) -> _Layout:
    """A main road through two junctions (each a T or a 4-way) 30-110 m apart kerb to kerb.

    The drive enters from either end and reaches the first junction after 10-35 % of it.
    """
    arm_length_m = drive_m + 60.0
    main = sample_spec(rng)
    sides, side_specs = [], []
    for _ in range(2):
        choice = rng.choice(['north', 'south', 'both'])
        angles = [a for a, keep in ((90.0, choice != 'south'), (270.0, choice != 'north'))
                  if keep]
        sides.append(np.radians([a + rng.uniform(-15, 15) for a in angles]))
        side_specs.append([sample_spec(rng) for _ in angles])
    radii = [core_radius(rng, [main, *side_specs[j]], np.concatenate([[0.0, np.pi], sides[j]]))
             for j in range(2)]
    centers = [np.zeros(2), np.array([radii[0] + radii[1] + rng.uniform(30.0, 110.0), 0.0])]
    layout = _Layout()
    west = Road('west', reference_curve(rng, centers[0] - [radii[0], 0.0], np.pi, arm_length_m,
                                        _maybe_bend(rng), straight_start_m=25.0),
                main.reversed())
    middle_ref = np.linspace(centers[0] + [radii[0], 0.0], centers[1] - [radii[1], 0.0],
                             int((centers[1][0] - radii[0] - radii[1]) / 0.5) + 2)
    middle = Road('mid', middle_ref, main)
    east = Road('east', reference_curve(rng, centers[1] + [radii[1], 0.0], 0.0, arm_length_m,
                                        _maybe_bend(rng), straight_start_m=25.0), main)
    junctions: list[list[Arm]] = [[], []]
    for j, road in enumerate((west, east)):
        fwd, bwd, pockets = _add_road(rng, layout, road, True, False)
        junctions[j].append(Arm(road, fwd, bwd, pocket_id=pockets.get(True)))
    mid_fwd, mid_bwd, pockets = _add_road(rng, layout, middle, True, True)
    junctions[0].append(Arm(middle, mid_fwd, mid_bwd, True, pockets.get(True)))
    junctions[1].append(Arm(middle, mid_fwd, mid_bwd, False, pockets.get(False)))
    for j in range(2):
        for k, (angle, spec) in enumerate(zip(sides[j], side_specs[j], strict=True)):
            u = np.array([np.cos(angle), np.sin(angle)])
            road = Road(f'side{j}{k}', reference_curve(rng, centers[j] + radii[j] * u,
                                                       float(angle), arm_length_m, None), spec)
            fwd, bwd, pockets = _add_road(rng, layout, road, True, False)
            junctions[j].append(Arm(road, fwd, bwd, pocket_id=pockets.get(True)))
        layout.drivable.append(junction_core(junctions[j]))
        connect_junction(f'j{j}', junctions[j], layout.lanes)
    layout.starts = [ids[0] for arm in (junctions[0][0], junctions[1][0])
                     for ids in arm.backward_ids]
    layout.start_distance_m = float(arm_length_m - rng.uniform(0.1, 0.35) * drive_m)
    return layout


def _maybe_bend(rng: np.random.Generator) -> float | None:
    return float(rng.uniform(120.0, 400.0)) if rng.random() < 0.4 else None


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
    elif kind == 'corridor':
        layout = _corridor_layout(rng, drive_m)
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
