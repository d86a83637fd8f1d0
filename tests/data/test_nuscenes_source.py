"""Reading a nuScenes dataroot: scenes, samples, sweeps, rig, and the errors for bad inputs."""

import shutil

import numpy as np
import pytest
from tiny_nuscenes import write_tiny_dataset

from insmapper_ros.data.nuscenes_source import (
    find_scene,
    iter_samples,
    iter_sweep_images,
    load_nuscenes_map,
    open_nuscenes,
    scene_location,
)
from insmapper_ros.errors import DataError
from insmapper_ros.rig import NUSCENES_CAMERAS


@pytest.fixture(scope='module')
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp('nusc_src')
    write_tiny_dataset(root, num_scenes=2, sweeps_per_sample=1, num_poses=6)
    return root


def test_samples_carry_images_stamps_and_poses(root):
    nusc = open_nuscenes(root, 'v1.0-mini')
    scene = find_scene(nusc, 'scene-0002')
    assert scene_location(nusc, scene) == 'boston-seaport'
    samples = list(iter_samples(nusc, scene))
    assert len(samples) == 3
    for sample in samples:
        assert [im.camera for im in sample.images] == list(NUSCENES_CAMERAS)
        offsets = {im.camera: (im.stamp_ns - sample.stamp_ns) // 1_000_000 for im in sample.images}
        assert offsets == {'cam_front_left': 7, 'cam_front': 15, 'cam_front_right': 22,
                           'cam_back_right': 31, 'cam_back': 40, 'cam_back_left': 49}
        for im in sample.images:
            assert im.path.is_file() and im.is_key_frame
            assert not np.allclose(im.map_from_base, sample.map_from_base)  # own, later pose


def test_sweeps_are_all_camera_images_in_time_order(root):
    nusc = open_nuscenes(root, 'v1.0-mini')
    scene = find_scene(nusc, 'scene-0001')
    images = iter_sweep_images(nusc, scene)
    assert len(images) == 3 * 6 + 2 * 6  # keyframes + one sweep per interval and camera
    assert sum(not im.is_key_frame for im in images) == 12
    stamps = [im.stamp_ns for im in images]
    assert stamps == sorted(stamps)


def test_wrong_dataroot_version_and_scene(tmp_path, root):
    with pytest.raises(DataError, match='not a directory'):
        open_nuscenes(tmp_path / 'nope', 'v1.0-mini')
    with pytest.raises(DataError, match=r"v1.0-trainval.*\['v1.0-mini'\]"):
        open_nuscenes(root, 'v1.0-trainval')
    nusc = open_nuscenes(root, 'v1.0-mini')
    with pytest.raises(DataError, match="scene-9999.*scene-0001"):
        find_scene(nusc, 'scene-9999')


def test_missing_table_and_map(tmp_path, root):
    copy = tmp_path / 'copy'
    shutil.copytree(root / 'v1.0-mini', copy / 'v1.0-mini')
    (copy / 'v1.0-mini' / 'sample_data.json').unlink()
    with pytest.raises(DataError, match='sample_data.json'):
        open_nuscenes(copy, 'v1.0-mini')
    with pytest.raises(DataError, match='singapore-onenorth.json'):
        load_nuscenes_map(root, 'singapore-onenorth')


def test_map_reader_tolerates_real_map_quirks(tmp_path, root):
    """Real maps have segment types such as NIL and lanes without an arcline path."""
    import json

    shutil.copytree(root / 'maps', tmp_path / 'maps')
    path = tmp_path / 'maps' / 'expansion' / 'boston-seaport.json'
    data = json.loads(path.read_text())
    solid = [d for d in data['lane_divider']
             if d['lane_divider_segments'][0]['segment_type'] == 'SINGLE_SOLID_WHITE']
    for segment in solid[0]['lane_divider_segments']:
        segment['segment_type'] = 'NIL'
    dropped = data['lane'][0]['token']
    del data['arcline_path_3'][dropped]
    path.write_text(json.dumps(data))
    loaded = load_nuscenes_map(tmp_path, 'boston-seaport')
    styles = sorted((d.style, d.color, d.double) for d in loaded.dividers)
    assert styles == [('dashed', 'white', False)] * 2 + [('solid', 'yellow', True)]
    assert dropped not in {lane.id for lane in loaded.lanes}
    assert len(loaded.lanes) == len(data['lane']) + len(data['lane_connector']) - 1
    path.write_text('{"version": "1.3"')  # truncated JSON
    with pytest.raises(DataError, match='boston-seaport.json'):
        load_nuscenes_map(tmp_path, 'boston-seaport')
