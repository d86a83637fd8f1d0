"""nuScenes -> bag: layout, QoS, frames, stamps, bytes, calibration, ground truth, bad inputs."""

import contextlib
import io
import shutil

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.interfaces import QosDurability, QosReliability
from tiny_nuscenes import write_tiny_dataset

from insmapper_ros.bags import bag_topics, iter_messages, read_frames, read_ground_truth, read_rig
from insmapper_ros.convert.convert_nuscenes import main
from insmapper_ros.data.ground_truth import GroundTruthBuilder
from insmapper_ros.data.nuscenes_source import (
    find_scene,
    iter_samples,
    load_nuscenes_map,
    open_nuscenes,
)
from insmapper_ros.rig import NUSCENES_CAMERAS
from msg_conversions.camera_info import camera_info_to_intrinsics
from msg_conversions.time import stamp_to_ns
from msg_conversions.transform import transform_to_matrix


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope='module')
def converted(tmp_path_factory):
    root = tmp_path_factory.mktemp('nusc_conv')
    write_tiny_dataset(root / 'data', num_scenes=2, sweeps_per_sample=1)
    code, out, err = _run(['--dataroot', str(root / 'data'), '--out', str(root / 'bags'),
                           '--quiet'])
    assert code == 0, err
    return root, out


def test_every_topic_type_and_qos(converted):
    root, out = converted
    assert 'scene-0001' in out and 'scene-0002' in out and ' 0 skipped,' in out
    topics = bag_topics(root / 'bags' / 'scene-0001')
    want = {'/tf_static': 'tf2_msgs/msg/TFMessage', '/tf': 'tf2_msgs/msg/TFMessage',
            '/ground_truth/map_elements': 'insmapper_msgs/msg/MapElementArray',
            '/ground_truth/markers': 'visualization_msgs/msg/MarkerArray'}
    for cam in NUSCENES_CAMERAS:
        want[f'/cameras/{cam}/image_rect/compressed'] = 'sensor_msgs/msg/CompressedImage'
        want[f'/cameras/{cam}/camera_info'] = 'sensor_msgs/msg/CameraInfo'
    assert {t: i.msgtype for t, i in topics.items()} == want
    for topic, info in topics.items():
        qos = info.qos[0]
        if topic.startswith('/cameras/'):
            assert qos.reliability == QosReliability.BEST_EFFORT
            assert info.count == 3  # keyframes only by default
        else:
            assert qos.reliability == QosReliability.RELIABLE
        assert (qos.durability == QosDurability.TRANSIENT_LOCAL) == (topic == '/tf_static')
    assert topics['/tf_static'].count == 1 and topics['/ground_truth/map_elements'].count == 3
    with open(next((root / 'bags' / 'scene-0001').glob('*.mcap')), 'rb') as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == sum(
            i.count for i in topics.values())


def test_stamps_frames_bytes_and_poses(converted):
    root, _ = converted
    nusc = open_nuscenes(root / 'data', 'v1.0-mini')
    samples = list(iter_samples(nusc, find_scene(nusc, 'scene-0001')))
    by_stamp = {(im.camera, im.stamp_ns): im for s in samples for im in s.images}
    poses = {s.stamp_ns: s.map_from_base for s in samples}
    poses.update({im.stamp_ns: im.map_from_base for s in samples for im in s.images})
    seen_images, seen_info, first = 0, 0, None
    for m in iter_messages(root / 'bags' / 'scene-0001'):
        first = m.log_time_ns if first is None else first
        if m.topic in ('/tf', '/tf_static'):
            for t in m.msg.transforms:
                assert stamp_to_ns(t.header.stamp) == m.log_time_ns
            if m.topic == '/tf':
                (t,) = m.msg.transforms
                assert (t.header.frame_id, t.child_frame_id) == ('map', 'base_link')
                np.testing.assert_allclose(transform_to_matrix(t), poses[m.log_time_ns],
                                           atol=1e-9)
            else:
                assert m.log_time_ns == first  # /tf_static comes first, once
            continue
        if m.topic == '/ground_truth/markers':
            assert {stamp_to_ns(mk.header.stamp) for mk in m.msg.markers} == {m.log_time_ns}
            assert {mk.header.frame_id for mk in m.msg.markers} == {'base_link'}
            continue
        assert stamp_to_ns(m.msg.header.stamp) == m.log_time_ns
        if m.topic == '/ground_truth/map_elements':
            assert m.log_time_ns in {s.stamp_ns for s in samples}
            assert m.msg.header.frame_id == 'base_link'
            continue
        cam = m.topic.split('/')[2]
        image = by_stamp[(cam, m.log_time_ns)]
        assert m.msg.header.frame_id == f'{cam}_optical'
        if m.topic.endswith('/compressed'):
            assert m.msg.format == 'jpeg'
            assert bytes(m.msg.data) == image.path.read_bytes()
            seen_images += 1
        else:
            intr = camera_info_to_intrinsics(m.msg)
            np.testing.assert_allclose(intr.matrix, image.camera_model.intrinsics)
            seen_info += 1
    assert seen_images == seen_info == 18


def test_tf_static_composes_to_source_calibration(converted):
    root, _ = converted
    nusc = open_nuscenes(root / 'data', 'v1.0-mini')
    sample = next(iter_samples(nusc, find_scene(nusc, 'scene-0002')))
    rig = read_rig(root / 'bags' / 'scene-0002')
    assert rig.camera_names == NUSCENES_CAMERAS
    for image in sample.images:
        cam = rig.camera(image.camera)
        np.testing.assert_allclose(cam.base_from_optical, image.camera_model.base_from_optical,
                                   atol=1e-12)


def test_ground_truth_round_trips(converted):
    root, _ = converted
    nusc = open_nuscenes(root / 'data', 'v1.0-mini')
    builder = GroundTruthBuilder(load_nuscenes_map(root / 'data', 'boston-seaport'))
    gt = read_ground_truth(root / 'bags' / 'scene-0002')
    samples = list(iter_samples(nusc, find_scene(nusc, 'scene-0002')))
    assert sorted(gt) == [s.stamp_ns for s in samples]
    for s in samples:
        want = builder.build(s.map_from_base, n_points=None)
        got = gt[s.stamp_ns]
        assert len(got) == len(want) > 0
        for a, b in zip(got, want, strict=True):
            assert (a.category, a.closed) == (b.category, b.closed)
            np.testing.assert_allclose(a.points_m, b.points_m, atol=1e-6)  # float64 points
    frames = [f for f in read_frames(root / 'bags' / 'scene-0002') if f.ground_truth]
    assert [f.stamp_ns for f in frames] == [s.stamp_ns for s in samples]


def test_scene_selection_and_sweeps(tmp_path, converted):
    root, _ = converted
    code, out, _ = _run(['--dataroot', str(root / 'data'), '--out', str(tmp_path),
                         '--scene', 'scene-0002', '--sweeps', '--quiet', '--no-ground-truth'])
    assert code == 0
    assert [p.name for p in tmp_path.iterdir()] == ['scene-0002']
    topics = bag_topics(tmp_path / 'scene-0002')
    assert topics['/cameras/cam_front/image_rect/compressed'].count == 3 + 2  # + sweeps
    assert '/ground_truth/map_elements' not in topics
    assert ', 30 images, ' in out  # 5 per camera (3 keyframes + 2 sweeps)


def test_bad_inputs(tmp_path, converted):
    root, _ = converted
    data = root / 'data'
    code, _, err = _run(['--dataroot', str(tmp_path / 'nope'), '--out', str(tmp_path / 'o')])
    assert code == 1 and 'not a directory' in err
    code, _, err = _run(['--dataroot', str(data), '--out', str(tmp_path / 'o'),
                         '--scene', 'scene-0042'])
    assert code == 1 and "unknown nuScenes scene 'scene-0042'" in err
    broken = tmp_path / 'broken'
    shutil.copytree(data / 'v1.0-mini', broken / 'v1.0-mini')
    (broken / 'v1.0-mini' / 'ego_pose.json').unlink()
    code, _, err = _run(['--dataroot', str(broken), '--out', str(tmp_path / 'o')])
    assert code == 1 and 'ego_pose.json' in err
    with pytest.raises(SystemExit) as exc, contextlib.redirect_stdout(io.StringIO()):
        main(['--help'])
    assert exc.value.code == 0


def test_corrupt_image_is_counted_or_fatal_with_strict(tmp_path):
    data = tmp_path / 'data'
    write_tiny_dataset(data, num_scenes=1, num_poses=2)
    victim = sorted((data / 'samples' / 'CAM_BACK').glob('*.jpg'))[0]
    victim.write_bytes(victim.read_bytes()[:300])  # truncated
    code, out, _ = _run(['--dataroot', str(data), '--out', str(tmp_path / 'b'), '--quiet'])
    assert code == 0 and ' 1 skipped,' in out and victim.name in out
    topics = bag_topics(tmp_path / 'b' / 'scene-0001')
    assert topics['/cameras/cam_back/image_rect/compressed'].count == 1
    assert topics['/cameras/cam_back/camera_info'].count == 1
    assert topics['/cameras/cam_front/image_rect/compressed'].count == 2
    code, _, err = _run(['--dataroot', str(data), '--out', str(tmp_path / 'b'), '--quiet',
                         '--strict', '--overwrite'])
    assert code == 1 and 'corrupt image' in err and victim.name in err
