"""The generated nuScenes-format dataset opens with nuscenes-devkit and matches its world."""

import contextlib
import io

import cv2
import numpy as np
import pytest
from nuscenes.map_expansion.map_api import NuScenesMap
from nuscenes.nuscenes import NuScenes
from shapely.geometry import LineString, Polygon
from shapely.ops import unary_union
from tiny_nuscenes import START_NS, noise_render, tiny_world, write_tiny_dataset

from insmapper_ros.data.builtin_rigs import nuscenes_rig
from insmapper_ros.data.ground_truth import build_ground_truth
from insmapper_ros.data.nuscenes_map_writer import lane_arcline_paths
from insmapper_ros.data.nuscenes_source import load_nuscenes_map, pose_matrix
from insmapper_ros.data.nuscenes_writer import (
    CAMERA_OFFSETS_US,
    interpolate_pose,
    write_nuscenes,
)
from insmapper_ros.errors import ConfigError
from insmapper_ros.geometry import make_transform, rotation_to_quaternion
from insmapper_ros.polyline import resample_polyline
from insmapper_ros.world import EgoPose
from insmapper_ros.worlds.procedural import generate_world


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp('nusc')
    world = write_tiny_dataset(root, num_scenes=2, sweeps_per_sample=2)
    with contextlib.redirect_stdout(io.StringIO()):
        nusc = NuScenes('v1.0-mini', str(root), verbose=False)
    return root, world, nusc


def test_tables_open_and_link(dataset):
    root, world, nusc = dataset
    assert [s['name'] for s in nusc.scene] == ['scene-0001', 'scene-0002']
    assert sum(s['nbr_samples'] for s in nusc.scene) == len(world.poses) == len(nusc.sample)
    for i, sample in enumerate(sorted(nusc.sample, key=lambda s: s['timestamp'])):
        assert sample['timestamp'] * 1000 == world.poses[i].stamp_ns
        assert set(sample['data']) == {c.name.upper() for c in world.rig.cameras} | {'LIDAR_TOP'}
        lidar = nusc.get('sample_data', sample['data']['LIDAR_TOP'])
        assert lidar['timestamp'] == sample['timestamp']
        np.testing.assert_allclose(pose_matrix(nusc.get('ego_pose', lidar['ego_pose_token'])),
                                   world.poses[i].map_from_base, atol=1e-12)
        for channel, offset_us in CAMERA_OFFSETS_US.items():
            sd = nusc.get('sample_data', sample['data'][channel])
            assert sd['timestamp'] == sample['timestamp'] + offset_us
            assert sd['is_key_frame'] and sd['fileformat'] == 'jpg'
    # Scene boundaries: each scene's chain of samples is closed under prev/next.
    for scene in nusc.scene:
        token, count = scene['first_sample_token'], 0
        while token:
            count += 1
            last = token
            token = nusc.get('sample', token)['next']
        assert last == scene['last_sample_token'] and count == scene['nbr_samples']


def test_calibration_equals_rig(dataset):
    _, world, nusc = dataset
    sample = nusc.sample[0]
    for cam in world.rig.cameras:
        sd = nusc.get('sample_data', sample['data'][cam.name.upper()])
        calib = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
        np.testing.assert_allclose(np.array(calib['camera_intrinsic']), cam.intrinsics)
        np.testing.assert_allclose(pose_matrix(calib), cam.base_from_optical, atol=1e-12)
        assert (sd['width'], sd['height']) == (cam.width, cam.height)


def test_camera_images_at_their_own_interpolated_pose(dataset):
    root, world, nusc = dataset
    cams = [sd for sd in nusc.sample_data if sd['fileformat'] == 'jpg']
    sweeps = [sd for sd in cams if not sd['is_key_frame']]
    # 2 sweeps per interval and camera, (3 - 1) intervals in each of the 2 scenes.
    assert len(sweeps) == 2 * 2 * 2 * 6
    assert all(sd['filename'].startswith('sweeps/') for sd in sweeps)
    for sd in cams[::7]:
        pose = pose_matrix(nusc.get('ego_pose', sd['ego_pose_token']))
        np.testing.assert_allclose(pose, interpolate_pose(world.poses, sd['timestamp'] * 1000),
                                   atol=1e-9)
        image = cv2.imread(str(root / sd['filename']))
        assert image is not None and image.shape == (sd['height'], sd['width'], 3)
    # Camera chains run through sweeps in time order.
    for sd in cams:
        if sd['next']:
            assert nusc.get('sample_data', sd['next'])['timestamp'] > sd['timestamp']


def test_interpolate_pose_translation_and_slerp():
    def yaw_pose(stamp_ns, yaw, x):
        rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        return EgoPose(stamp_ns, make_transform(rot, [x, 0.0, 0.0]))

    poses = (yaw_pose(0, 0.0, 0.0), yaw_pose(1000, np.pi / 2, 10.0))
    mid = interpolate_pose(poses, 250)
    np.testing.assert_allclose(mid[:3, 3], [2.5, 0, 0])
    np.testing.assert_allclose(rotation_to_quaternion(mid[:3, :3]),
                               [np.cos(np.pi / 16), 0, 0, np.sin(np.pi / 16)], atol=1e-12)
    after = interpolate_pose(poses, 1500)  # extrapolated from the last interval
    np.testing.assert_allclose(after[:3, 3], [15.0, 0, 0])


def test_map_expansion_opens_and_round_trips(dataset):
    root, world, _ = dataset
    nusc_map = NuScenesMap(str(root), 'boston-seaport')
    assert len(nusc_map.lane) + len(nusc_map.lane_connector) == len(world.vector_map.lanes)
    assert len(nusc_map.lane_connector) == 2  # the fork's branches
    assert len(nusc_map.road_divider) == 1 and len(nusc_map.lane_divider) == 2
    loaded = load_nuscenes_map(root, 'boston-seaport')
    source = world.vector_map
    assert sorted((d.style, d.color, d.double) for d in loaded.dividers) == sorted(
        (d.style, d.color, d.double) for d in source.dividers)
    for d in source.dividers:
        assert any(d.points.shape == e.points.shape and np.allclose(d.points, e.points)
                   for e in loaded.dividers)
    np.testing.assert_allclose(loaded.crossings[0], source.crossings[0])
    union_src = unary_union([Polygon(r) for r in source.drivable_areas])
    union_loaded = unary_union([Polygon(r) for r in loaded.drivable_areas])
    assert union_src.symmetric_difference(union_loaded).area < 1e-6
    # Lanes: same centre paths (0.5 m discretisation keeps every vertex) and the same graph.
    by_shape = {}
    for lane in source.lanes:
        match = [m for m in loaded.lanes
                 if LineString(m.centerline).hausdorff_distance(LineString(lane.centerline))
                 < 1e-6]
        assert len(match) == 1, lane.id
        by_shape[lane.id] = match[0].id
    for lane in source.lanes:
        got = next(m for m in loaded.lanes if m.id == by_shape[lane.id])
        assert set(got.successors) == {by_shape[s] for s in lane.successors}
        assert set(got.predecessors) == {by_shape[p] for p in lane.predecessors}


def test_arcline_paths_reproduce_the_polyline():
    from nuscenes.map_expansion.arcline_path_utils import discretize_lane

    line = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [10.0, 4.0]])
    points = np.array(discretize_lane(lane_arcline_paths(line), 0.5))[:, :2]
    assert np.max(np.linalg.norm(np.diff(points, axis=0), axis=1)) <= 0.5 + 1e-9
    for vertex in line:
        assert np.min(np.linalg.norm(points - vertex, axis=1)) < 1e-9
    assert LineString(points).hausdorff_distance(LineString(line)) < 1e-9


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    a, b = resample_polyline(a, 200), resample_polyline(b, 200)
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return 0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean())


def test_ground_truth_via_nuscenes_map_equals_ground_truth_from_world(dataset):
    """Same instances per class; geometry equal up to rounding (Chamfer on 200-point resamples
    below 1 um; a sweep over 24 procedural seeds gave at most 6e-14 m).

    Points are compared order-free because a ring may start at another vertex: the union of
    road segments and (inset) lane polygons equals the world's drivable union, but the union is
    computed from more polygons, so its vertex order can differ.
    """
    root, world, _ = dataset
    loaded = load_nuscenes_map(root, 'boston-seaport')
    for pose in world.poses:
        want = build_ground_truth(world.vector_map, pose.map_from_base, n_points=None)
        got = build_ground_truth(loaded, pose.map_from_base, n_points=None)
        assert sorted(e.category for e in got) == sorted(e.category for e in want)
        assert want, 'the tiny world must have ground truth in the patch'
        for w in want:
            best = min(_chamfer(w.points_m, g.points_m) for g in got
                       if g.category == w.category and g.closed == w.closed)
            assert best < 1e-6, (w.class_name, best)


def test_bad_arguments_raise_config_error(tmp_path):
    world = tiny_world(2)
    with pytest.raises(ConfigError, match='mars'):
        write_nuscenes(world, tmp_path, lambda *a: None, location='mars')
    with pytest.raises(ConfigError, match='v2'):
        write_nuscenes(world, tmp_path, lambda *a: None, version='v2-mini')
    with pytest.raises(ConfigError, match='num_scenes'):
        write_nuscenes(world, tmp_path, lambda *a: None, num_scenes=3)
    assert START_NS % 1000 == 0


@pytest.mark.parametrize('seed, kind', [(11, 'junction4'), (12, 'junction3'), (13, 'curved')])
def test_procedural_world_ground_truth_survives_the_nuscenes_map(tmp_path, seed, kind):
    world = generate_world(seed, nuscenes_rig(32, 18), num_poses=4, kind=kind)
    write_nuscenes(world, tmp_path, noise_render)
    loaded = load_nuscenes_map(tmp_path, 'boston-seaport')
    assert len(loaded.lanes) == len(world.vector_map.lanes)
    for pose in world.poses:
        want = build_ground_truth(world.vector_map, pose.map_from_base, n_points=None)
        got = build_ground_truth(loaded, pose.map_from_base, n_points=None)
        assert sorted(e.category for e in got) == sorted(e.category for e in want)
        for w in want:
            best = min(_chamfer(w.points_m, g.points_m) for g in got
                       if g.category == w.category and g.closed == w.closed)
            assert best < 1e-6, (w.class_name, best)


def test_devkit_calls_used_by_maptr_work_on_numpy_2(dataset):
    """The devkit declares numpy<2; the calls MapTR-style pipelines make still work here."""
    from nuscenes.map_expansion.map_api import NuScenesMapExplorer
    from nuscenes.utils.data_classes import LidarPointCloud

    root, world, nusc = dataset
    sample = nusc.sample[0]
    path, boxes, intrinsic = nusc.get_sample_data(sample['data']['CAM_FRONT'])
    assert path.endswith('.jpg') and boxes == [] and intrinsic.shape == (3, 3)
    cloud = LidarPointCloud.from_file(nusc.get_sample_data_path(sample['data']['LIDAR_TOP']))
    assert cloud.points.shape == (4, 0)
    nusc_map = NuScenesMap(str(root), 'boston-seaport')
    x, y = world.poses[0].map_from_base[:2, 3]
    patch = (x, y, 60.0, 30.0)
    layers = dict(nusc_map.get_map_geom(patch, 0.0, ['road_segment', 'lane', 'ped_crossing',
                                                     'lane_divider', 'road_divider']))
    assert all(layers[k] for k in ('road_segment', 'lane', 'lane_divider', 'road_divider'))
    explorer = NuScenesMapExplorer(nusc_map)
    assert explorer._get_layer_line(patch, 0.0, 'road_divider')
    mask = nusc_map.get_map_mask(patch, 0.0, ['drivable_area'], (100, 200))
    assert mask.shape == (1, 100, 200) and mask.any()
    assert nusc_map.get_closest_lane(x, y) in nusc_map.connectivity
