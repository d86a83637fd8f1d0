"""Argoverse 2 source: synthetic files in the real layout, and the real logs when present.

Without the real logs, the whole-log test runs on the stand-in log :mod:`av2_fixture` makes
from the repository's own data.
"""

import collections
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest
from av2_fixture import write_av2_log

from insmapper_ros.data.av2 import (
    lane_center,
    load_av2_ground_height,
    load_av2_log,
    load_av2_map,
    load_av2_poses,
    load_av2_rig,
    mark_style,
    sample_poses,
)
from insmapper_ros.data.ground_truth import GroundTruthBuilder
from insmapper_ros.errors import CalibrationError, DataError
from insmapper_ros.map_element import CLASS_NAMES

AV2_ROOT = Path(__file__).resolve().parents[3] / 'shared' / 'data' / 'av2'
LOGS = sorted(p for p in AV2_ROOT.glob('*') if p.is_dir()) if AV2_ROOT.is_dir() else []
needs_av2 = pytest.mark.skipif(not LOGS, reason=f'real AV2 logs not present at {AV2_ROOT}')


def pts(*xy):
    return [{'x': x, 'y': y, 'z': 1.0} for x, y in xy]


def tiny_map(tmp_path):
    """Lanes 1 and 2 side by side share a dashed boundary; lane 3 continues lane 1.

    Lane 1's dashed left boundary continues as lane 3's dashed left boundary (one line, 0-40
    m); lane 1's dashed right boundary becomes lane 3's solid one at x = 20 (two lines).
    """
    data = {
        'lane_segments': {
            '1': {'id': 1, 'left_lane_boundary': pts((0, 3.5), (20, 3.5)),
                  'right_lane_boundary': pts((0, 0), (10, 0), (20, 0)),
                  'left_lane_mark_type': 'DASHED_WHITE', 'right_lane_mark_type': 'DASHED_WHITE',
                  'successors': [3], 'predecessors': [], 'is_intersection': False,
                  'lane_type': 'VEHICLE'},
            '2': {'id': 2, 'left_lane_boundary': pts((0, 7), (20, 7)),
                  'right_lane_boundary': pts((0, 3.5), (20, 3.5)),
                  'left_lane_mark_type': 'DOUBLE_SOLID_YELLOW',
                  'right_lane_mark_type': 'DASHED_WHITE', 'successors': [],
                  'predecessors': [], 'is_intersection': False, 'lane_type': 'VEHICLE'},
            '3': {'id': 3, 'left_lane_boundary': pts((20, 3.5), (40, 3.5)),
                  'right_lane_boundary': pts((20, 0), (40, 0)),
                  'left_lane_mark_type': 'DASHED_WHITE', 'right_lane_mark_type': 'SOLID_WHITE',
                  'successors': [], 'predecessors': [1], 'is_intersection': False,
                  'lane_type': 'BIKE'},
        },
        'pedestrian_crossings': {
            '9': {'id': 9, 'edge1': pts((5, 0), (5, 7)), 'edge2': pts((8, 0), (8, 7))}},
        'drivable_areas': {
            '5': {'id': 5, 'area_boundary': pts((0, 0), (40, 0), (40, 7), (0, 7), (0, 0))}},
    }
    path = tmp_path / 'log_map_archive_tiny.json'
    path.write_text(json.dumps(data))
    return path


def test_map_layers_from_the_json(tmp_path):
    vm = load_av2_map(tiny_map(tmp_path))
    # shared boundary 1-left / 2-right kept once, joined with 3-left; paint change cuts y = 0
    lines = sorted(((d.style, d.color, d.double), d.points[0, 1], d.points[:, 0].min(),
                    d.points[:, 0].max()) for d in vm.dividers)
    assert lines == [(('dashed', 'white', False), 0.0, 0.0, 20.0),
                     (('dashed', 'white', False), 3.5, 0.0, 40.0),
                     (('solid', 'white', False), 0.0, 20.0, 40.0),
                     (('solid', 'yellow', True), 7.0, 0.0, 20.0)]
    (joined,) = [d for d in vm.dividers if d.points[0, 1] == 3.5]
    assert len(joined.points) == 3  # the joint point is not repeated
    (crossing,) = vm.crossings
    np.testing.assert_allclose(crossing, [[5, 0], [5, 7], [8, 7], [8, 0]])
    (area,) = vm.drivable_areas
    assert len(area) == 4  # closing duplicate dropped
    lanes = {lane.id: lane for lane in vm.lanes}
    assert set(lanes) == {'1', '2', '3'}
    assert lanes['1'].successors == ('3',) and lanes['3'].predecessors == ('1',)
    np.testing.assert_allclose(lanes['1'].centerline[:, 1], 1.75)
    np.testing.assert_allclose(lanes['1'].centerline[[0, -1], 0], [0, 20])


def test_lane_center_resamples_unequal_boundaries():
    left = np.array([[0.0, 2.0], [10.0, 2.0]])
    right = np.array([[0.0, 0.0], [2.0, 0.0], [3.0, 0.0], [10.0, 0.0]])
    center = lane_center(left, right)
    np.testing.assert_allclose(center[:, 1], 1.0)
    steps = np.diff(center[:, 0])
    np.testing.assert_allclose(steps, steps[0])


def test_mark_types():
    assert mark_style('DOUBLE_SOLID_YELLOW') == ('solid', 'yellow', True)
    assert mark_style('DASHED_WHITE') == ('dashed', 'white', False)
    assert mark_style('SOLID_YELLOW') == ('solid', 'yellow', False)
    assert mark_style('DOUBLE_DASH_WHITE') == ('dashed', 'white', True)
    assert mark_style('DASH_SOLID_YELLOW') == ('solid', 'yellow', True)
    assert mark_style('SOLID_BLUE') == ('solid', 'white', False)


def test_ground_truth_of_the_tiny_map(tmp_path):
    vm = load_av2_map(tiny_map(tmp_path))
    pose = np.eye(4)
    pose[:2, 3] = [20.0, 3.5]
    elements = GroundTruthBuilder(vm).build(pose, n_points=None)
    counts = collections.Counter(e.class_name for e in elements)
    assert counts == {'divider': 4, 'ped_crossing': 1, 'boundary': 1, 'centerline': 2}
    (boundary,) = [e for e in elements if e.class_name == 'boundary']
    assert boundary.closed  # the 40 x 7 m area lies inside the patch around (20, 3.5)


def write_table(path, columns):
    feather.write_feather(pa.table(columns), str(path))


def test_poses_rig_and_errors(tmp_path):
    write_table(tmp_path / 'poses.feather', {
        'timestamp_ns': [2_000_000_000, 1_000_000_000], 'qw': [1.0, np.cos(0.25)],
        'qx': [0.0, 0.0], 'qy': [0.0, 0.0], 'qz': [0.0, np.sin(0.25)],
        'tx_m': [1.0, 2.0], 'ty_m': [0.0, 0.0], 'tz_m': [5.0, 5.0]})
    poses = load_av2_poses(tmp_path / 'poses.feather')
    assert [p.stamp_ns for p in poses] == [1_000_000_000, 2_000_000_000]
    np.testing.assert_allclose(np.arctan2(poses[0].map_from_base[1, 0],
                                          poses[0].map_from_base[0, 0]), 0.5)
    with pytest.raises(DataError, match='missing.feather'):
        load_av2_poses(tmp_path / 'missing.feather')
    write_table(tmp_path / 'bad.feather', {'timestamp_ns': [1]})
    with pytest.raises(DataError, match='qw'):
        load_av2_poses(tmp_path / 'bad.feather')
    (tmp_path / 'broken.json').write_text('{not json')
    with pytest.raises(DataError, match='broken.json'):
        load_av2_map(tmp_path / 'broken.json')
    (tmp_path / 'nolanes.json').write_text('{"drivable_areas": {}}')
    with pytest.raises(DataError, match='nolanes.json'):
        load_av2_map(tmp_path / 'nolanes.json')
    calib = tmp_path / 'calibration'
    calib.mkdir()
    write_table(calib / 'intrinsics.feather', {
        'sensor_name': ['ring_front_center'], 'fx_px': [1000.0], 'fy_px': [1000.0],
        'cx_px': [500.0], 'cy_px': [400.0], 'k1': [0.0], 'k2': [0.0], 'k3': [0.0],
        'height_px': [800], 'width_px': [1000]})
    write_table(calib / 'egovehicle_SE3_sensor.feather', {
        'sensor_name': ['ring_front_center'], 'qw': [0.5], 'qx': [-0.5], 'qy': [0.5],
        'qz': [-0.5], 'tx_m': [1.5], 'ty_m': [0.0], 'tz_m': [1.4]})
    rig = load_av2_rig(calib, cameras=('ring_front_center',))
    cam = rig.cameras[0]
    assert (cam.width, cam.height) == (1000, 800)
    np.testing.assert_allclose(cam.base_from_optical[:3, 2], [1, 0, 0], atol=1e-12)
    with pytest.raises(CalibrationError, match='ring_side_left'):
        load_av2_rig(calib, cameras=('ring_side_left',))
    with pytest.raises(DataError, match='no log_map_archive'):
        load_av2_log(calib)


def test_sample_poses_picks_the_nearest_at_each_interval():
    from insmapper_ros.world import EgoPose

    stamps = [0, 90_000_000, 210_000_000, 480_000_000, 520_000_000, 1_010_000_000]
    poses = [EgoPose(stamp_ns=s, map_from_base=np.eye(4)) for s in stamps]
    picked = sample_poses(poses, 0.5)
    assert [p.stamp_ns for p in picked] == [0, 480_000_000, 1_010_000_000]


def test_ground_height_fills_holes_and_clamps(tmp_path):
    raster = np.array([[1.0, 2.0, np.nan], [4.0, 5.0, 6.0]], dtype=np.float16)
    np.save(tmp_path / 'log_ground_height_surface____PIT.npy', raster)
    (tmp_path / 'log___img_Sim2_city.json').write_text(
        json.dumps({'R': [1.0, 0.0, 0.0, 1.0], 't': [-10.0, -20.0], 's': 2.0}))
    height = load_av2_ground_height(tmp_path)
    # city (10, 20) -> pixel (0, 0); (10.5, 20) -> col 1; (11, 20.5) -> row 1, col 2
    out = height(np.array([[10.0, 20.0], [10.5, 20.0], [11.0, 20.5], [11.0, 20.0],
                           [-100.0, 900.0]]))
    assert out[[0, 1, 2, 4]].tolist() == [1.0, 2.0, 6.0, 4.0]  # off the raster: nearest border
    assert out[3] in (2.0, 6.0)  # the NaN cell takes a nearest valid neighbour
    with pytest.raises(DataError, match='no ground height'):
        load_av2_ground_height(tmp_path / 'nowhere')


@pytest.mark.parametrize('log_dir', [*LOGS, None],
                         ids=[*(p.name[:8] for p in LOGS), 'repository-fixture'])
def test_logs_give_ground_truth_for_every_sampled_pose(log_dir, tmp_path):
    if log_dir is None:
        log_dir = write_av2_log(tmp_path)
    world = load_av2_log(log_dir)
    assert len(world.poses) >= 20
    assert len(world.rig.cameras) == 7
    stamps = np.array([p.stamp_ns for p in world.poses])
    np.testing.assert_allclose(np.diff(stamps) / 1e9, 0.5, atol=0.02)
    builder = GroundTruthBuilder(world.vector_map)
    counts = collections.Counter()
    for pose in world.poses:
        elements = builder.build(pose.map_from_base)
        assert elements, f'{log_dir.name}: no ground truth at {pose.stamp_ns}'
        assert {e.class_name for e in elements} >= {'boundary', 'centerline'}
        counts.update(e.class_name for e in elements)
    print(f'\n{log_dir.name}: {len(world.poses)} poses, '
          + ', '.join(f'{name} {counts[name]}' for name in CLASS_NAMES))
    assert all(counts[name] > 0 for name in CLASS_NAMES)
    if world.ground_height is not None:
        xyz = np.array([p.map_from_base[:3, 3] for p in world.poses])
        # the AV2 egovehicle origin (rear axle) is about 0.3 m above the ground raster
        np.testing.assert_allclose(xyz[:, 2] - world.ground_height(xyz[:, :2]), 0.32, atol=0.2)


@needs_av2
def test_scenario_log_heading_follows_the_track():
    (log_dir,) = [p for p in LOGS if any(p.glob('scenario_*.parquet'))]
    world = load_av2_log(log_dir)
    xy = np.array([p.map_from_base[:2, 3] for p in world.poses])
    heading = np.array([p.map_from_base[:2, 0] for p in world.poses[:-1]])
    motion = np.diff(xy, axis=0)
    motion /= np.linalg.norm(motion, axis=1)[:, None]
    assert np.all(np.sum(heading * motion, axis=1) > np.cos(np.radians(15)))
    assert world.ground_height is None
    assert all(p.map_from_base[2, 3] == 0.0 for p in world.poses)
