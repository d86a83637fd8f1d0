"""Procedural worlds: deterministic per seed, varied, drivable, with rich ground truth."""

import dataclasses

import numpy as np
import pytest
from shapely import ops
from shapely.geometry import Point, Polygon

from insmapper_ros.data.builtin_rigs import nuscenes_rig
from insmapper_ros.data.ground_truth import GroundTruthBuilder
from insmapper_ros.data.lane_graph import split_lane_graph
from insmapper_ros.errors import ConfigError
from insmapper_ros.map_element import Category
from insmapper_ros.worlds.procedural import (
    BASE_STAMP_NS,
    KINDS,
    SEED_STAMP_STEP_NS,
    generate_world,
)
from insmapper_ros.worlds.procedural_junction import _turn_pairs
from insmapper_ros.worlds.procedural_road import Road, RoadSpec, sample_spec

RIG = nuscenes_rig(160, 90)


def flatten(world):
    vm = world.vector_map
    arrays = [d.points for d in vm.dividers] + list(vm.crossings) + list(vm.drivable_areas)
    arrays += [lane.centerline for lane in vm.lanes] + [p.map_from_base for p in world.poses]
    return arrays


def test_same_seed_same_world_different_seed_different_world():
    a, b, c = generate_world(11, RIG), generate_world(11, RIG), generate_world(12, RIG)
    assert a.name == b.name
    fa, fb = flatten(a), flatten(b)
    assert len(fa) == len(fb)
    for x, y in zip(fa, fb, strict=True):
        np.testing.assert_array_equal(x, y)
    assert [p.stamp_ns for p in a.poses] == [p.stamp_ns for p in b.poses]
    assert [(d.style, d.color, d.double) for d in a.vector_map.dividers] == [
        (d.style, d.color, d.double) for d in b.vector_map.dividers]
    fc = flatten(c)
    assert len(fa) != len(fc) or any(x.shape != y.shape or not np.allclose(x, y)
                                     for x, y in zip(fa, fc, strict=True))


@pytest.mark.parametrize('kind', KINDS)
def test_every_pose_has_ground_truth_of_several_classes(kind):
    for seed in (0, 1):
        world = generate_world(seed, RIG, num_poses=20, kind=kind)
        assert world.name == f'procedural-{seed}-{kind}'
        assert len(world.poses) == 20 and world.rig is RIG and world.ground_height is None
        builder = GroundTruthBuilder(world.vector_map)
        for pose in world.poses:
            categories = {e.category for e in builder.build(pose.map_from_base)}
            assert {Category.BOUNDARY, Category.CENTERLINE} <= categories
            assert len(categories) >= 2


def test_ego_drives_on_the_road_at_a_realistic_speed():
    for seed in range(6):
        world = generate_world(seed, RIG, num_poses=30, interval_s=0.5)
        road = ops.unary_union([Polygon(a).buffer(0) for a in world.vector_map.drivable_areas])
        xy = np.array([p.map_from_base[:2, 3] for p in world.poses])
        for p in xy:
            assert road.contains(Point(p)), (world.name, p)
        speed = np.linalg.norm(np.diff(xy, axis=0), axis=1) / 0.5
        assert speed.min() > 4.5 and speed.max() < 15.5, (world.name, speed)
        for pose in world.poses:
            m = pose.map_from_base
            assert m[2, 3] == 0.0
            np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-12)
            assert m[2, 2] == 1.0  # flat: no roll or pitch
        # heading follows the motion: the chord between two poses bisects their headings
        heading = np.array([p.map_from_base[:2, 0] for p in world.poses])
        mid = heading[:-1] + heading[1:]
        mid /= np.linalg.norm(mid, axis=1)[:, None]
        motion = np.diff(xy, axis=0) / np.linalg.norm(np.diff(xy, axis=0), axis=1)[:, None]
        assert np.all(np.sum(mid * motion, axis=1) > np.cos(np.radians(10))), world.name


def test_stamps_start_at_the_seed_base_time():
    world = generate_world(7, RIG, num_poses=5, interval_s=0.25)
    base = BASE_STAMP_NS + 7 * SEED_STAMP_STEP_NS
    assert [p.stamp_ns for p in world.poses] == [base + i * 250_000_000 for i in range(5)]


def test_lane_graph_is_consistent_and_junctions_split_centerlines():
    for kind in ('junction4', 'junction3', 'corridor'):
        vm = generate_world(3, RIG, kind=kind).vector_map
        lanes = {lane.id: lane for lane in vm.lanes}
        for lane in vm.lanes:
            for succ in lane.successors:
                assert lane.id in lanes[succ].predecessors
                np.testing.assert_allclose(lane.centerline[-1], lanes[succ].centerline[0],
                                           atol=1e-6)
        branching = [lane for lane in vm.lanes if len(lane.successors) > 1]
        assert branching, kind
        # splitting yields more polylines than there are entry / exit lanes chained through
        chains = split_lane_graph(vm.lanes)
        connectors = [lane for lane in vm.lanes if lane.id.startswith('conn_')]
        assert len(chains) > len(connectors)


def test_worlds_vary_widely():
    specs = [sample_spec(np.random.default_rng(s)) for s in range(200)]
    widths = np.array([s.lane_width_m for s in specs])
    assert widths.min() >= 2.8 and widths.max() <= 3.8 and widths.std() > 0.2
    assert {s.n_forward for s in specs} == {1, 2, 3}
    assert {s.center_marking for s in specs} == {'double_yellow', 'solid_yellow',
                                                  'dashed_yellow', 'none'}
    assert {s.lane_marking for s in specs} == {'dashed', 'solid'}
    worlds = [generate_world(s, RIG, num_poses=4) for s in range(12)]
    assert len({w.name.split('-')[-1] for w in worlds}) >= 3
    paint = {(d.style, d.color, d.double) for w in worlds for d in w.vector_map.dividers}
    assert {('dashed', 'white', False), ('solid', 'yellow', True)} <= paint
    assert sum(len(w.vector_map.crossings) for w in worlds) > 5


def test_invalid_arguments_raise_config_errors():
    with pytest.raises(ConfigError, match='roundabout'):
        generate_world(0, RIG, kind='roundabout')
    with pytest.raises(ConfigError, match='num_poses=0'):
        generate_world(0, RIG, num_poses=0)


def test_wide_verges_with_edge_lines_carry_bike_lanes():
    spec = RoadSpec(n_forward=1, n_backward=1, lane_width_m=3.0, shoulder_right_m=1.8,
                    shoulder_left_m=0.5, edge_lines=True, bike_lanes=True)
    road = Road('r', np.stack([np.linspace(0, 100, 201), np.zeros(201)], axis=1), spec)
    lanes, fwd, bwd = road.lanes(np.array([0.0, 50.0, 100.0]))
    bike = [lane for lane in lanes if 'bike' in lane.id]
    assert len(bike) == 2  # two segments on the right verge; the left one is too narrow
    assert all('bike' not in i for ids in fwd + bwd for i in ids)
    np.testing.assert_allclose(bike[0].centerline[:, 1], -3.0 - 0.9)  # middle of the verge
    assert bike[0].centerline[-1, 0] > bike[0].centerline[0, 0]  # with the traffic
    assert bike[0].successors == (bike[1].id,)
    plain = Road('r', road.reference, dataclasses.replace(spec, bike_lanes=False))
    assert not [lane for lane in plain.lanes(np.array([0.0, 100.0]))[0] if 'bike' in lane.id]


def test_left_turn_pockets_branch_off_lane_zero_and_turn_left():
    worlds = (generate_world(s, RIG, num_poses=30) for s in range(60))
    world = next(w for w in worlds if any('pocket' in lane.id for lane in w.vector_map.lanes))
    lanes = {lane.id: lane for lane in world.vector_map.lanes}
    for pocket in (lane for lane in lanes.values() if 'pocket' in lane.id):
        (parent,) = pocket.predecessors
        assert pocket.id in lanes[parent].successors and len(lanes[parent].successors) == 2
        np.testing.assert_allclose(pocket.centerline[0], lanes[parent].centerline[-1],
                                   atol=1e-6)
        (turn,) = pocket.successors
        path = lanes[turn].centerline
        heading_in = pocket.centerline[-1] - pocket.centerline[-3]
        heading_out = path[-1] - path[-3]
        cross = heading_in[0] * heading_out[1] - heading_in[1] * heading_out[0]
        assert cross > 0, 'the pocket feeds a left turn'


def test_every_entering_lane_gets_a_connector():
    # a T seen from the side arm: left and right exits only, three entering lanes
    exits = [(0, np.radians(90.0), 2), (2, np.radians(-90.0), 1)]
    pairs = _turn_pairs(3, exits, pocket=False)
    assert {k for _, k, _, _ in pairs} == {0, 1, 2}
    assert (0, 0, 0, False) in pairs and (2, 2, 0, False) in pairs
    with_pocket = _turn_pairs(2, exits, pocket=True)
    assert (0, 0, 0, True) in with_pocket and {k for _, k, _, p in with_pocket if not p} == {0, 1}
    for seed in range(40):
        lanes = generate_world(seed, RIG, num_poses=30).vector_map.lanes
        starts = np.array([lane.centerline[0] for lane in lanes if '_conn_' in lane.id])
        if len(starts) == 0:  # no junction
            continue
        for lane in lanes:
            if not lane.successors and 'bike' not in lane.id:
                gap = np.linalg.norm(starts - lane.centerline[-1], axis=1).min()
                assert gap > 30.0, f'seed {seed}: {lane.id} dead-ends at a junction'
