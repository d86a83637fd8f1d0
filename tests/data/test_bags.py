"""Bag I/O: write-then-read round trips, QoS recording, frame grouping and malformed bags."""

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.interfaces import QosDurability, QosReliability

from insmapper_ros.bags import (
    QOS_PROFILES,
    BagWriter,
    bag_topics,
    iter_messages,
    iter_serialized,
    read_frames,
    read_ground_truth,
    read_rig,
)
from insmapper_ros.bags.layout import SceneBagWriter
from insmapper_ros.data.builtin_rigs import nuscenes_rig
from insmapper_ros.errors import CalibrationError, ConfigError, DataError
from insmapper_ros.geometry import make_transform
from insmapper_ros.map_element import Category, MapElement
from msg_conversions.image import encode_rgb
from msg_conversions.time import ns_to_stamp, stamp_to_ns
from msg_conversions.types import rosbags_types

T0 = 1_700_000_000_000_000_000


def _string(types, text):
    return types.make('std_msgs/msg/String', data=text)


def test_round_trip_order_qos_and_mcap(tmp_path):
    types = rosbags_types()
    path = tmp_path / 'bag'
    with BagWriter(path) as writer:
        writer.add_topic('/a', 'std_msgs/msg/String', 'sensor')
        writer.add_topic('/tf_static', 'tf2_msgs/msg/TFMessage', 'latched')
        writer.write('/a', T0 + 2, _string(types, 'second'))
        writer.write('/a', T0 + 1, _string(types, 'first'))
        raw = types.typestore.serialize_cdr(_string(types, 'raw'), 'std_msgs/msg/String')
        writer.write_serialized('/a', T0 + 3, raw)
        writer.write('/tf_static', T0, types.make('tf2_msgs/msg/TFMessage', transforms=[]))
    info = bag_topics(path)
    assert info['/a'].count == 3 and info['/a'].msgtype == 'std_msgs/msg/String'
    assert info['/a'].qos[0].reliability == QosReliability.BEST_EFFORT
    assert info['/tf_static'].qos[0].durability == QosDurability.TRANSIENT_LOCAL
    assert info['/tf_static'].qos[0].reliability == QosReliability.RELIABLE
    messages = list(iter_messages(path, ['/a']))
    assert [m.msg.data for m in messages] == ['first', 'second', 'raw']
    assert [m.log_time_ns for m in messages] == [T0 + 1, T0 + 2, T0 + 3]
    assert [r for _, _, _, r in iter_serialized(path, ['/a'])][2] == raw
    # metadata.yaml records the offered QoS, so ros2 bag play latches /tf_static.
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in meta['topics_with_message_count']}
    assert topics['/tf_static']['offered_qos_profiles'][0]['durability'] == 'transient_local'
    assert meta['storage_identifier'] == 'mcap'
    # The plain mcap reader sees the same messages with ROS 2 schemas.
    with open(next(path.glob('*.mcap')), 'rb') as f:
        seen = [(ch.topic, schema.name) for schema, ch, _ in make_reader(f).iter_messages()]
    assert seen.count(('/a', 'std_msgs/msg/String')) == 3


def test_writer_errors(tmp_path):
    path = tmp_path / 'bag'
    with BagWriter(path) as writer:
        with pytest.raises(ConfigError, match='loud'):
            writer.add_topic('/a', 'std_msgs/msg/String', 'loud')
        writer.add_topic('/a', 'std_msgs/msg/String')
        with pytest.raises(DataError, match='added twice'):
            writer.add_topic('/a', 'std_msgs/msg/String')
        with pytest.raises(DataError, match='/b'):
            writer.write_serialized('/b', T0, b'')
    with pytest.raises(DataError, match='already exists'):
        BagWriter(path)
    BagWriter(path, overwrite=True).close()
    assert set(QOS_PROFILES) == {'sensor', 'reliable', 'latched'}


def test_malformed_bags_raise_data_error(tmp_path):
    with pytest.raises(DataError, match='does not exist'):
        bag_topics(tmp_path / 'missing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(DataError, match='empty'):
        bag_topics(tmp_path / 'empty')
    path = tmp_path / 'bag'
    types = rosbags_types()
    with BagWriter(path) as writer:
        writer.add_topic('/a', 'std_msgs/msg/String')
        for i in range(50):
            writer.write('/a', T0 + i, _string(types, 'x' * 100))
    mcap = next(path.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:200])
    with pytest.raises(DataError, match='bag'):
        list(iter_messages(path))


def _write_scene(path, with_gt=True, sweeps=False):
    """Six cameras firing at nuScenes offsets; keyframes at 0.5 s, sweeps at 12 Hz."""
    rig = nuscenes_rig(32, 18)
    offsets_ms = {'cam_front_left': 7, 'cam_front': 15, 'cam_front_right': 22,
                  'cam_back_right': 31, 'cam_back': 40, 'cam_back_left': 49}
    jpeg = encode_rgb(np.zeros((18, 32, 3), np.uint8))
    cycles = [T0 + k * 83_333_333 for k in range(13)] if sweeps else [
        T0 + k * 499_999_998 for k in range(3)]
    sample_stamps = cycles[::6] if sweeps else cycles
    with BagWriter(path) as writer:
        layout = SceneBagWriter(writer, rig.camera_names, ground_truth=with_gt)
        layout.static_tf(rig, T0)
        events = []
        for c in cycles:
            if c in sample_stamps:
                events.append((c, 'sample', None))
            events += [(c + offsets_ms[cam.name] * 1_000_000, 'image', cam) for cam in rig.cameras]
        for stamp, kind, cam in sorted(events, key=lambda e: e[0]):
            if kind == 'sample':
                layout.pose(stamp, make_transform(np.eye(3), [stamp * 1e-9 - T0 * 1e-9, 0, 0]))
                if with_gt:
                    element = MapElement(Category.DIVIDER, np.array([[0.0, 1.0], [5.0, 1.0]]))
                    layout.ground_truth(stamp, [element])
            else:
                layout.camera_info(cam, stamp)
                layout.image(cam.name, stamp, jpeg)
    return rig, sample_stamps, jpeg


def test_read_frames_groups_sets_and_matches_ground_truth(tmp_path):
    rig, sample_stamps, jpeg = _write_scene(tmp_path / 'bag', sweeps=True)
    frames = list(read_frames(tmp_path / 'bag'))
    # 13 camera cycles at 12 Hz, 3 of them keyframes; no mixed-cycle set is ever formed.
    assert len(frames) == 13
    keyed = [f for f in frames if f.ground_truth is not None]
    assert [f.stamp_ns for f in keyed] == sample_stamps
    for f in frames:
        spread = max(f.image_stamps_ns.values()) - min(f.image_stamps_ns.values())
        assert spread == 42_000_000
        assert set(f.images) == set(rig.camera_names)
        assert bytes(f.images['cam_front'].data) == jpeg
        assert f.rgb('cam_back').shape == (18, 32, 3)
        for cam in rig.cameras:
            info = f.camera_infos[cam.name]
            assert stamp_to_ns(info.header.stamp) == f.image_stamps_ns[cam.name]
            np.testing.assert_allclose(f.intrinsics(cam.name), cam.intrinsics)
    np.testing.assert_allclose(keyed[1].map_from_base[:3, 3], [0.499999998, 0, 0], atol=1e-9)
    gt = read_ground_truth(tmp_path / 'bag')
    assert sorted(gt) == sample_stamps
    np.testing.assert_allclose(gt[sample_stamps[0]][0].points_m, [[0, 1], [5, 1]])


def test_read_rig_composes_tf_static_and_camera_info(tmp_path):
    rig, _, _ = _write_scene(tmp_path / 'bag', with_gt=False)
    got = read_rig(tmp_path / 'bag')
    assert got.camera_names == rig.camera_names
    for a, b in zip(got.cameras, rig.cameras, strict=True):
        np.testing.assert_allclose(a.base_from_optical, b.base_from_optical, atol=1e-12)
        np.testing.assert_allclose(a.intrinsics, b.intrinsics)
        assert (a.width, a.height) == (b.width, b.height)
    with pytest.raises(CalibrationError, match='cam_roof'):
        read_rig(tmp_path / 'bag', cameras=['cam_front', 'cam_roof'])
    with pytest.raises(DataError, match='cam_roof'):
        list(read_frames(tmp_path / 'bag', cameras=['cam_roof']))
    assert read_ground_truth(tmp_path / 'bag') == {}


def test_stamp_helpers_agree_with_log_time(tmp_path):
    types = rosbags_types()
    assert stamp_to_ns(ns_to_stamp(T0 + 123, types)) == T0 + 123


def test_read_frames_takes_one_transport_per_camera(tmp_path):
    from msg_conversions.image import rgb_to_compressed_msg, rgb_to_image_msg

    types = rosbags_types()
    rgb = np.full((6, 8, 3), 100, np.uint8)
    with BagWriter(tmp_path / 'bag') as writer:
        for topic, msgtype in [('/cameras/a/image_rect', 'sensor_msgs/msg/Image'),
                               ('/cameras/a/image_rect/compressed',
                                'sensor_msgs/msg/CompressedImage'),
                               ('/cameras/b/image_rect', 'sensor_msgs/msg/Image')]:
            writer.add_topic(topic, msgtype, 'sensor')
        for k in range(2):
            t = T0 + k * 100_000_000
            writer.write('/cameras/a/image_rect', t, rgb_to_image_msg(rgb, types, t, 'a_optical'))
            writer.write('/cameras/a/image_rect/compressed', t + 1,
                         rgb_to_compressed_msg(rgb, types, t + 1, 'a_optical'))
            writer.write('/cameras/b/image_rect', t + 2,
                         rgb_to_image_msg(rgb, types, t + 2, 'b_optical'))
    frames = list(read_frames(tmp_path / 'bag'))
    assert len(frames) == 2
    assert [f.image_stamps_ns['a'] - f.stamp_ns for f in frames] == [0, 0]
    assert all(f.image_stamps_ns['a'] % 10 == 1 for f in frames)  # the compressed ones
    assert all(f.images['b'].encoding == 'rgb8' for f in frames)
    assert frames[0].rgb('b').shape == (6, 8, 3)
    with pytest.raises(CalibrationError, match="camera 'a'"):
        frames[0].intrinsics('a')  # this bag has no camera_info
