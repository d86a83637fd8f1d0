"""The converters' building blocks: one function per message type, and the shared scene loop."""

import numpy as np
import pytest

from insmapper_ros.bags import BagWriter, bag_topics, iter_messages, read_rig
from insmapper_ros.bags.layout import SceneBagWriter, image_format, jpeg_problem
from insmapper_ros.convert.scene_bag import SceneImage, SceneSample, write_scene_bag
from insmapper_ros.data.builtin_rigs import nuscenes_rig
from insmapper_ros.errors import DataError
from insmapper_ros.geometry import make_transform
from insmapper_ros.map_element import Category, MapElement
from msg_conversions.image import encode_rgb, image_msg_to_rgb
from msg_conversions.map_elements import msg_to_elements
from msg_conversions.time import stamp_to_ns
from msg_conversions.transform import transform_to_matrix

T0 = 1_650_000_000_000_000_000
_Y, _X = np.mgrid[0:18, 0:32]
RGB = np.stack([_X * 8, _Y * 14, 255 - _X * 8], axis=-1).astype(np.uint8)  # smooth gradient


def test_jpeg_problem_and_format():
    jpeg, png = encode_rgb(RGB, 'jpeg'), encode_rgb(RGB, 'png')
    assert jpeg_problem(jpeg) is None and jpeg_problem(png) is None
    assert image_format(jpeg) == 'jpeg' and image_format(png) == 'png'
    assert 'truncated' in jpeg_problem(jpeg[: len(jpeg) // 2])
    assert 'not a JPEG or PNG' in jpeg_problem(b'GIF89a....')
    assert 'cannot decode' in jpeg_problem(b'\xff\xd8' + b'\x00' * 50 + b'\xff\xd9')


def test_each_message_function(tmp_path):
    rig = nuscenes_rig(32, 18)
    cam = rig.camera('cam_back')
    pose = make_transform(np.eye(3), [3.0, -2.0, 0.1])
    element = MapElement(Category.PED_CROSSING, np.array([[0, 0], [1, 0], [1, 1], [0, 0.0]]),
                         closed=True)
    jpeg = encode_rgb(RGB)
    with BagWriter(tmp_path / 'bag') as writer:
        layout = SceneBagWriter(writer, rig.camera_names)
        layout.static_tf(rig, T0)
        assert layout.pose(T0 + 1, pose) and not layout.pose(T0 + 1, pose)  # once per stamp
        layout.camera_info(cam, T0 + 2)
        layout.image(cam.name, T0 + 2, jpeg)
        layout.ground_truth(T0 + 1, [element])
    msgs = {m.topic: m for m in iter_messages(tmp_path / 'bag')}
    tf = msgs['/tf'].msg.transforms[0]
    assert stamp_to_ns(tf.header.stamp) == T0 + 1
    np.testing.assert_allclose(transform_to_matrix(tf), pose, atol=1e-12)
    image = msgs['/cameras/cam_back/image_rect/compressed'].msg
    assert bytes(image.data) == jpeg and image.header.frame_id == 'cam_back_optical'
    assert np.abs(image_msg_to_rgb(image).astype(int) - RGB).mean() < 6  # lossy JPEG
    info = msgs['/cameras/cam_back/camera_info'].msg
    assert (info.width, info.height, info.header.frame_id) == (32, 18, 'cam_back_optical')
    (got,) = msg_to_elements(msgs['/ground_truth/map_elements'].msg)
    assert got.closed and got.category == Category.PED_CROSSING
    np.testing.assert_allclose(got.points_m, element.points_m)
    markers = msgs['/ground_truth/markers'].msg.markers
    assert len(markers) == 2  # DELETEALL + one LINE_STRIP
    static = read_rig(tmp_path / 'bag')
    np.testing.assert_allclose(static.camera('cam_back').base_from_optical,
                               cam.base_from_optical, atol=1e-12)


def test_scene_loop_orders_events_and_counts_bad_images(tmp_path):
    rig = nuscenes_rig(32, 18)
    pose = make_transform(np.eye(3), [0.0, 0.0, 0.0])
    jpeg = encode_rgb(RGB)
    samples = [SceneSample(T0 + 100, pose)]
    images = [SceneImage(c, T0 + 100 + (i * 7 if i else 0), pose, lambda: jpeg, c.name)
              for i, c in enumerate(rig.cameras)]
    images.append(SceneImage(rig.cameras[0], T0 + 200, pose, lambda: b'junk', 'junk image'))

    def missing():
        raise FileNotFoundError(2, 'No such file or directory')
    images.append(SceneImage(rig.cameras[1], T0 + 300, pose, missing, 'gone.jpg'))
    summary = write_scene_bag('s', tmp_path / 'bag', rig, samples, images,
                              lambda m: [MapElement(Category.DIVIDER, np.zeros((2, 2)))])
    assert summary.images == 6 and len(summary.skipped) == 2
    assert 'junk image' in summary.skipped[0] and 'gone.jpg' in summary.skipped[1]
    order = [(m.topic, m.log_time_ns) for m in iter_messages(tmp_path / 'bag')]
    assert order[0] == ('/tf_static', T0 + 100)
    # At the sample's stamp the pose and ground truth come before the image there.
    at_sample = [t for t, s in order if s == T0 + 100]
    assert at_sample.index('/ground_truth/map_elements') < at_sample.index(
        '/cameras/cam_front/image_rect/compressed')
    assert bag_topics(tmp_path / 'bag')['/tf'].count == 6  # one per distinct stamp
    with pytest.raises(DataError, match='junk image'):
        write_scene_bag('s', tmp_path / 'strict', rig, samples, images, None, strict=True)
    with pytest.raises(DataError, match='no samples and no images'):
        write_scene_bag('empty', tmp_path / 'empty', rig, [], [], None)
