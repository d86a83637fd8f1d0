"""Ground truth on hand-built maps with known answers (docs/spec/model.md section 4)."""

import numpy as np
import pytest
from shapely.geometry import LinearRing, LineString, Polygon

from insmapper_ros.data.ground_truth import (
    PADDING_VALUE_M,
    GroundTruthBuilder,
    build_ground_truth,
    permutation_targets,
    planar_base_from_map,
)
from insmapper_ros.data.lane_graph import split_lane_graph, touching_chains
from insmapper_ros.errors import DataError
from insmapper_ros.geometry import make_transform, quaternion_to_rotation
from insmapper_ros.map_element import Category, MapElement
from insmapper_ros.polyline import resample_polyline
from insmapper_ros.vector_map import Lane, PaintedLine, VectorMap


def by_class(elements, category):
    return [e for e in elements if e.category == category]


def yaw_pose(x, y, yaw, z=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    return make_transform(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), [x, y, z])


def straight_road():
    """Two-lane road along x, kerbs at y = +-7, dashed centre divider, a crossing at x 10-14."""
    return VectorMap(
        name='straight',
        dividers=(PaintedLine(np.array([[-100.0, 0.0], [100.0, 0.0]]), style='dashed'),),
        crossings=(np.array([[10.0, -7.0], [14.0, -7.0], [14.0, 7.0], [10.0, 7.0]]),),
        drivable_areas=(np.array([[-100.0, -7.0], [100.0, -7.0], [100.0, 7.0], [-100.0, 7.0]]),),
        lanes=(Lane('east', np.array([[-100.0, -3.5], [100.0, -3.5]])),
               Lane('west', np.array([[100.0, 3.5], [-100.0, 3.5]]))),
    )


def endpoints(element):
    return {tuple(np.round(element.points_m[0], 6)), tuple(np.round(element.points_m[-1], 6))}


def test_straight_road_gives_exactly_the_expected_instances():
    elements = build_ground_truth(straight_road(), np.eye(4), n_points=None)
    assert [len(by_class(elements, c)) for c in Category] == [1, 1, 2, 2]
    (divider,) = by_class(elements, Category.DIVIDER)
    assert endpoints(divider) == {(-30.0, 0.0), (30.0, 0.0)}
    assert not divider.closed
    (crossing,) = by_class(elements, Category.PED_CROSSING)
    assert crossing.closed
    np.testing.assert_array_equal(crossing.points_m[0], crossing.points_m[-1])
    assert {tuple(p) for p in crossing.points_m[:-1]} == {(10, -7), (14, -7), (14, 7), (10, 7)}
    assert not LinearRing(crossing.points_m).is_ccw  # exterior rings are clockwise
    bounds = by_class(elements, Category.BOUNDARY)
    # shrunk patch: the kerbs end 0.2 m inside the patch; clockwise exterior -> y=+7 runs +x
    assert {tuple(map(tuple, np.round(b.points_m, 6))) for b in bounds} == {
        ((-29.8, 7.0), (29.8, 7.0)), ((29.8, -7.0), (-29.8, -7.0))}
    assert not any(b.closed for b in bounds)
    centers = by_class(elements, Category.CENTERLINE)
    assert sorted(map(sorted, map(endpoints, centers))) == sorted(
        [sorted({(-30.0, -3.5), (30.0, -3.5)}), sorted({(-30.0, 3.5), (30.0, 3.5)})])


def test_resampled_instances_have_n_points_evenly_spaced():
    raw = build_ground_truth(straight_road(), np.eye(4), n_points=None)
    elements = build_ground_truth(straight_road(), np.eye(4), n_points=20)
    assert [e.category for e in raw] == [e.category for e in elements]
    for r, e in zip(raw, elements, strict=True):
        assert e.points_m.shape == (20, 2)
        assert e.score == 1.0 and e.frame_id == 'base_link' and e.closed == r.closed
        line = LineString(r.points_m)
        expected = [line.interpolate(d).coords[0] for d in np.linspace(0, line.length, 20)]
        np.testing.assert_allclose(e.points_m, expected, atol=1e-9)
    (crossing,) = by_class(elements, Category.PED_CROSSING)
    np.testing.assert_array_equal(crossing.points_m[0], crossing.points_m[-1])


def test_rotated_ego_pose_transforms_to_base_link():
    # road along map +y through x = 100; ego at (100, 50) heading +y (yaw 90 deg)
    vm = VectorMap(
        name='rotated',
        dividers=(PaintedLine(np.array([[100.0, 0.0], [100.0, 200.0]])),),
        crossings=(np.array([[95.0, 60.0], [105.0, 60.0], [105.0, 64.0], [95.0, 64.0]]),),
    )
    pose = yaw_pose(100.0, 50.0, np.pi / 2)
    elements = build_ground_truth(vm, pose, n_points=None)
    (divider,) = by_class(elements, Category.DIVIDER)
    np.testing.assert_allclose(sorted(divider.points_m[:, 0]), [-30.0, 30.0], atol=1e-9)
    np.testing.assert_allclose(divider.points_m[:, 1], 0.0, atol=1e-9)
    (crossing,) = by_class(elements, Category.PED_CROSSING)
    # map x 95..105 is base y 5..-5 (left of the ego is map -x), map y 60..64 is base x 10..14
    np.testing.assert_allclose(crossing.points_m[:, 0].min(), 10.0, atol=1e-9)
    np.testing.assert_allclose(crossing.points_m[:, 0].max(), 14.0, atol=1e-9)
    np.testing.assert_allclose(sorted({round(v, 9) for v in crossing.points_m[:, 1]}),
                               [-5.0, 5.0], atol=1e-9)
    # a point at map (95, 60) is 10 m ahead and 5 m to the left
    rot, origin = planar_base_from_map(pose)
    np.testing.assert_allclose((np.array([95.0, 60.0]) - origin) @ rot, [10.0, 5.0], atol=1e-12)


def test_pose_height_roll_and_pitch_are_ignored():
    vm = straight_road()
    yaw = 0.3
    q_yaw = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    q_pitch = np.array([np.cos(0.02), 0, np.sin(0.02), 0])
    w1, v1 = q_yaw[0], q_yaw[1:]
    w2, v2 = q_pitch[0], q_pitch[1:]
    q = np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])
    tilted = make_transform(quaternion_to_rotation(q), [5.0, 1.0, 66.0])
    flat = yaw_pose(5.0, 1.0, yaw)
    a = build_ground_truth(vm, tilted)
    b = build_ground_truth(vm, flat)
    assert len(a) == len(b)
    for ea, eb in zip(a, b, strict=True):
        np.testing.assert_allclose(ea.points_m, eb.points_m, atol=1e-9)


def test_junction_centerline_splits_at_the_degree_three_vertex():
    lanes = (Lane('a', np.array([[-50.0, 0.0], [0.0, 0.0]]), successors=('b', 'c')),
             Lane('b', np.array([[0.0, 0.0], [50.0, 0.0]]), predecessors=('a',)),
             Lane('c', np.array([[0.0, 0.0], [0.0, 50.0]]), predecessors=('a',)))
    elements = build_ground_truth(VectorMap('junction', lanes=lanes), np.eye(4), n_points=None)
    centers = by_class(elements, Category.CENTERLINE)
    assert len(centers) == 3
    for c in centers:
        assert (0.0, 0.0) in endpoints(c)
    assert sorted(map(sorted, map(endpoints, centers))) == sorted(
        [sorted({(-30.0, 0.0), (0.0, 0.0)}), sorted({(0.0, 0.0), (30.0, 0.0)}),
         sorted({(0.0, 0.0), (0.0, 15.0)})])


def test_degree_two_chain_becomes_one_polyline_and_unknown_links_are_ignored():
    lanes = (Lane('a', np.array([[-50.0, 0.0], [-10.0, 0.0]]), successors=('b', 'ghost')),
             Lane('b', np.array([[-10.0, 0.0], [10.0, 0.0]]), successors=('c',)),
             Lane('c', np.array([[10.0, 0.0], [50.0, 0.0]]), predecessors=('b',)))
    chains = split_lane_graph(lanes)
    assert len(chains) == 1
    np.testing.assert_allclose(chains[0], [[-50, 0], [-10, 0], [10, 0], [50, 0]])
    elements = build_ground_truth(VectorMap('chain', lanes=lanes), np.eye(4), n_points=None)
    (center,) = by_class(elements, Category.CENTERLINE)
    assert endpoints(center) == {(-30.0, 0.0), (30.0, 0.0)}


def test_merging_lanes_and_a_loop():
    # two lanes merge into one: the merge vertex has degree 3
    merge = (Lane('l', np.array([[-20.0, 5.0], [0.0, 0.0]]), successors=('m',)),
             Lane('r', np.array([[-20.0, -5.0], [0.0, 0.0]]), successors=('m',)),
             Lane('m', np.array([[0.0, 0.0], [20.0, 0.0]])))
    assert len(split_lane_graph(merge)) == 3
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], dtype=float)
    loop = tuple(Lane(str(i), np.stack([square[i], square[(i + 1) % 4]]),
                      successors=(str((i + 1) % 4),)) for i in range(4))
    (ring,) = split_lane_graph(loop)
    assert len(ring) == 5
    np.testing.assert_allclose(ring[0], ring[-1])


def test_rings_inside_the_patch_stay_closed_and_cut_rings_become_polylines():
    inner = np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])
    overlapping = inner + [3.0, 0.0]  # unioned with inner into one ring
    big = np.array([[20.0, -40.0], [60.0, -40.0], [60.0, 40.0], [20.0, 40.0]])  # cut by x=30
    vm = VectorMap('rings', drivable_areas=(inner, overlapping, big))
    bounds = by_class(build_ground_truth(vm, np.eye(4), n_points=None), Category.BOUNDARY)
    closed = [b for b in bounds if b.closed]
    cut = [b for b in bounds if not b.closed]
    assert len(closed) == 1 and len(cut) == 1
    ring = closed[0].points_m
    np.testing.assert_allclose(ring[:, 0].min(), -5.0)
    np.testing.assert_allclose(ring[:, 0].max(), 8.0)
    assert not LinearRing(ring).is_ccw
    # the cut piece: y=+-14.8 edges plus the x=20 edge, ending at the shrunk patch border
    piece = cut[0].points_m
    assert np.abs(piece[[0, -1], 1]).tolist() == [14.8, 14.8]
    np.testing.assert_allclose(piece[:, 0].min(), 20.0)


def test_interior_rings_are_counter_clockwise():
    outer = np.array([[-100.0, -100.0], [100.0, -100.0], [100.0, 100.0], [-100.0, 100.0]])
    hole = np.array([[-3.0, -2.0], [-3.0, 2.0], [3.0, 2.0], [3.0, -2.0]])
    vm = VectorMap('hole', drivable_areas=(outer,))
    # a polygon with a hole comes out of the union of two C-shaped halves
    left = np.array([[-100, -100], [0, -100], [0, -2], [-3, -2], [-3, 2], [0, 2], [0, 100],
                     [-100, 100]], dtype=float)
    right = np.array([[0, -100], [100, -100], [100, 100], [0, 100], [0, 2], [3, 2], [3, -2],
                      [0, -2]], dtype=float)
    vm_hole = VectorMap('hole', drivable_areas=(left, right))
    assert by_class(build_ground_truth(vm, np.eye(4)), Category.BOUNDARY) == []
    bounds = by_class(build_ground_truth(vm_hole, np.eye(4), n_points=None), Category.BOUNDARY)
    assert len(bounds) == 1 and bounds[0].closed
    assert LinearRing(bounds[0].points_m).is_ccw
    assert Polygon(bounds[0].points_m).equals(Polygon(hole))  # union may keep collinear points


def test_crossing_cut_by_the_patch_edge_stays_a_closed_polygon():
    vm = VectorMap('edge', crossings=(np.array([[25.0, -4.0], [35.0, -4.0], [35.0, 4.0],
                                                 [25.0, 4.0]]),))
    (crossing,) = by_class(build_ground_truth(vm, np.eye(4), n_points=None),
                           Category.PED_CROSSING)
    assert crossing.closed
    np.testing.assert_allclose(crossing.points_m[:, 0].max(), 30.0)


def test_far_away_geometry_is_ignored_and_invalid_args_raise():
    vm = straight_road()
    assert build_ground_truth(vm, yaw_pose(0.0, 500.0, 0.0)) == []
    with pytest.raises(DataError, match='n_points'):
        build_ground_truth(vm, np.eye(4), n_points=1)
    with pytest.raises(DataError, match='4x4'):
        build_ground_truth(vm, np.eye(3))


def test_builder_equals_function_for_many_poses():
    vm = straight_road()
    builder = GroundTruthBuilder(vm)
    for x in (-20.0, 0.0, 13.0):
        pose = yaw_pose(x, 1.0, 0.1)
        a, b = builder.build(pose), build_ground_truth(vm, pose)
        assert [e.category for e in a] == [e.category for e in b]
        for ea, eb in zip(a, b, strict=True):
            np.testing.assert_array_equal(ea.points_m, eb.points_m)


def element(points, closed=False, category=Category.DIVIDER):
    return MapElement(category=int(category), points_m=np.asarray(points, dtype=float),
                      closed=closed)


def test_permutation_targets_counts_and_padding():
    line = element([[0.0, 0.0], [10.0, 0.0]])
    square = element([[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]], closed=True,
                     category=Category.PED_CROSSING)
    points, valid = permutation_targets([line, square], n_points=20, max_shifts=19)
    assert points.shape == (2, 19, 20, 2) and valid.shape == (2, 19)
    assert valid.sum(axis=1).tolist() == [2, 4]
    np.testing.assert_allclose(points[0, 1], points[0, 0][::-1])
    np.testing.assert_allclose(points[0, 0, 0], [0, 0])
    assert np.all(points[~valid] == PADDING_VALUE_M)
    starts = {tuple(points[1, s, 0]) for s in range(4)}
    assert starts == {(0, 0), (4, 0), (4, 4), (0, 4)}
    for s in range(4):
        np.testing.assert_array_equal(points[1, s, 0], points[1, s, -1])
        # every shift is the same ring: same point set up to the sampling
        ring = resample_polyline(np.roll(square.points_m[:-1], s, axis=0)[
            list(range(4)) + [0]], 20)
        np.testing.assert_allclose(points[1, s], ring)


def test_permutation_targets_random_subset_is_deterministic_with_rng():
    angles = np.linspace(0, 2 * np.pi, 31)[:-1]
    ring = np.stack([5 * np.cos(angles), 5 * np.sin(angles)], axis=1)
    poly = element(np.concatenate([ring, ring[:1]]), closed=True)
    a, va = permutation_targets([poly], rng=np.random.default_rng(3))
    b, _ = permutation_targets([poly], rng=np.random.default_rng(3))
    c, _ = permutation_targets([poly], rng=np.random.default_rng(4))
    assert va.sum() == 19
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # a 20-point resampled polygon has 19 distinct vertices -> 19 shifts
    resampled = element(resample_polyline(poly.points_m, 20), closed=True)
    assert permutation_targets([resampled])[1].sum() == 19


def test_permutation_targets_clamp_to_the_range():
    crossing = element([[29.0, 0], [30.2, 0], [30.2, 2], [29.0, 2], [29.0, 0]], closed=True)
    points, valid = permutation_targets([crossing])
    assert points[valid][..., 0].max() == pytest.approx(30.0)
    unclamped, _ = permutation_targets([crossing], bev_range=None)
    assert unclamped[valid][..., 0].max() == pytest.approx(30.2)


def test_touching_polylines_chain_through_degree_two_points_only():
    a = np.array([[0.0, 0.0], [10.0, 0.0]])
    b = np.array([[20.0, 0.0], [10.0, 0.0]])  # reversed, touches a at (10, 0)
    c = np.array([[20.0, 0.0], [30.0, 0.0]])
    (chain,) = touching_chains([a, b, c])
    assert sorted(e for e, _ in chain) == [0, 1, 2]
    # Walking the chain with the reversal flags gives one continuous line.
    lines = [a, b, c]
    walked = [lines[e][::-1] if rev else lines[e] for e, rev in chain]
    for first, second in zip(walked, walked[1:], strict=False):
        np.testing.assert_allclose(first[-1], second[0])
    spur = np.array([[10.0, 0.0], [10.0, 5.0]])  # a third line at (10, 0) splits there
    assert len(touching_chains([a, b, c, spur])) == 3
    apart = np.array([[30.5, 0.0], [40.0, 0.0]])  # 0.5 m gap: not touching
    assert len(touching_chains([a, b, c, apart])) == 2
