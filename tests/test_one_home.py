"""Each shared fact has one home, and every user of it agrees with that home.

Topic layout and camera parsing (``topics``), the default camera order and calibration
validity (``rig``), device and precision names (``devices``).
"""

import numpy as np
import pytest

from insmapper_ros import devices, topics
from insmapper_ros.errors import CalibrationError
from insmapper_ros.rig import (
    AV2_RING_CAMERAS,
    NUSCENES_CAMERAS,
    CameraModel,
    check_extrinsics,
    check_intrinsics,
    default_camera_order,
)

K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])


def test_camera_of_topic_reads_only_per_camera_topics():
    assert topics.camera_of_topic('/cameras/cam_front/camera_info') == 'cam_front'
    assert topics.camera_of_topic('/cameras/cam_front/image_rect/compressed') == 'cam_front'
    for topic in ('/tf', '/cameras/cam_front', '/cameras//image_rect', 'cameras/a/image_rect',
                  '/ground_truth/map_elements'):
        assert topics.camera_of_topic(topic) is None, topic


def test_image_cameras_takes_exactly_the_two_layout_transports():
    layout = [topics.image_topic('a', compressed=True), topics.image_topic('b', compressed=False)]
    others = ['/cameras/a/camera_info', '/cameras/a/image_rect/theora',
              '/cameras/a/image_rect_color', '/tf_static']
    assert topics.image_cameras(layout + others) == {layout[0]: 'a', layout[1]: 'b'}
    assert layout == ['/cameras/a/image_rect/compressed', '/cameras/b/image_rect']


def test_node_parameter_defaults_format_the_layout_topics():
    from insmapper_ros.node.params import NodeParams

    for transport, compressed in (('compressed', True), ('raw', False)):
        params = NodeParams.from_values({'image_transport': transport})
        assert params.image_topic('cam_x') == topics.image_topic('cam_x', compressed)
        assert params.camera_info_topic('cam_x') == topics.camera_info_topic('cam_x')


def test_default_camera_order_puts_the_builtin_rigs_in_model_order():
    rng = np.random.default_rng(0)
    for rig in (NUSCENES_CAMERAS, AV2_RING_CAMERAS):
        shuffled = list(rng.permutation(rig))
        assert default_camera_order(shuffled) == rig
    mixed = ['zeta', 'ring_side_right', 'alpha', 'cam_back', 'ring_front_center', 'cam_back']
    assert default_camera_order(mixed) == ('cam_back', 'ring_front_center', 'ring_side_right',
                                           'alpha', 'zeta')


def test_optical_frame_name_has_one_home():
    camera = CameraModel('cam_x', K, 100, 80, np.eye(4))
    assert camera.optical_frame == topics.optical_frame('cam_x') == 'cam_x_optical'


def _rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    return t


BAD_INTRINSICS = {
    'invalid intrinsics': np.diag([0.0, 100.0, 1.0]),
    'last row': np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0.5, 1]]),
}
BAD_EXTRINSICS = {
    'nan': np.full((4, 4), np.nan),
    'scaled': np.diag([2.0, 1.0, 1.0, 1.0]),
    'reflection': np.diag([-1.0, 1.0, 1.0, 1.0]),
}


@pytest.mark.parametrize('fragment', sorted(BAD_INTRINSICS))
def test_camera_model_and_model_input_refuse_the_same_intrinsics(fragment):
    from insmapper_ros.model.preprocess import validate_frame

    bad = BAD_INTRINSICS[fragment]
    with pytest.raises(CalibrationError, match=f"camera 'cam_x': .*{fragment}"):
        CameraModel('cam_x', bad, 100, 80, np.eye(4))
    with pytest.raises(CalibrationError, match=f'camera 0: .*{fragment}'):
        validate_frame([np.zeros((80, 100, 3), np.uint8)], [bad], [np.eye(4)], 1)
    with pytest.raises(CalibrationError, match=fragment):
        check_intrinsics('cam_x', bad)


@pytest.mark.parametrize('case', sorted(BAD_EXTRINSICS))
def test_camera_model_and_model_input_refuse_the_same_extrinsics(case):
    from insmapper_ros.model.preprocess import validate_frame

    bad = BAD_EXTRINSICS[case]
    fragment = 'invalid' if case == 'nan' else 'not a rigid transform'
    with pytest.raises(CalibrationError, match=f"camera 'cam_x': .*{fragment}"):
        CameraModel('cam_x', K, 100, 80, bad)
    with pytest.raises(CalibrationError, match=f'camera 0: .*{fragment}'):
        validate_frame([np.zeros((80, 100, 3), np.uint8)], [K], [bad], 1)
    with pytest.raises(CalibrationError, match=f'camera 3: .*{fragment}'):
        check_extrinsics(3, bad)


def test_rigid_extrinsics_pass_both_checks():
    from insmapper_ros.model.preprocess import validate_frame

    t = _rotation_z(0.3)
    t[:3, 3] = [1.0, -2.0, 1.5]
    camera = CameraModel('cam_x', K, 100, 80, t)
    ks, ts = validate_frame([np.zeros((80, 100, 3), np.uint8)], [K], [t], 1)
    np.testing.assert_array_equal(ts[0], camera.base_from_optical)
    np.testing.assert_array_equal(ks[0], camera.intrinsics)


def test_device_and_precision_names_have_one_home():
    from insmapper_ros.model import mapper
    from insmapper_ros.node.params import validate
    from insmapper_ros.training import config as train_config

    assert set(mapper.PRECISIONS) == set(devices.PRECISIONS)  # the dtype table covers them
    assert mapper.DEVICES is devices.DEVICES
    assert set(train_config.PRECISIONS) == {'auto', *devices.PRECISIONS}
    for device in devices.DEVICES:
        assert validate({'model.device': device}, running=False) is None
    for precision in devices.PRECISIONS:
        assert validate({'model.precision': precision}, running=False) is None
    assert 'model.device' in validate({'model.device': 'tpu'}, running=False)
    assert 'model.precision' in validate({'model.precision': 'int8'}, running=False)
