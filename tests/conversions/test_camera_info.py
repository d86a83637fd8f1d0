import numpy as np
import pytest

from msg_conversions import ConversionError
from msg_conversions.camera_info import camera_info_to_intrinsics, intrinsics_to_camera_info_msg

K = np.array([[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]])


def test_round_trip(types):
    msg = intrinsics_to_camera_info_msg(K, 1600, 900, types, 10, 'cam_front_optical')
    out = camera_info_to_intrinsics(msg)
    np.testing.assert_array_equal(out.matrix, K)
    assert (out.width, out.height) == (1600, 900)
    assert msg.header.frame_id == 'cam_front_optical'
    np.testing.assert_array_equal(np.asarray(msg.p).reshape(3, 4)[:, :3], K)


def _msg(types, **changes):
    msg = intrinsics_to_camera_info_msg(K, 1600, 900, types, 0, 'f')
    for key, value in changes.items():
        if key in ('k', 'd') and types.backend == 'rosbags':
            value = np.asarray(value, dtype=np.float64)
        setattr(msg, key, value)
    return msg


@pytest.mark.parametrize(('changes', 'match'), [
    (dict(k=[np.nan, 0, 1, 0, 1, 1, 0, 0, 1]), 'not finite'),
    (dict(k=[0.0, 0, 1, 0, 1, 1, 0, 0, 1]), 'positive'),
    (dict(k=[100.0, 0, 1, 0, -5, 1, 0, 0, 1]), 'positive'),
    (dict(width=0), 'zero'),
    (dict(height=0), 'zero'),
    (dict(d=[0.1, 0.0, 0.0, 0.0, 0.0]), 'distortion'),
    (dict(distortion_model='fisheye_magic'), 'fisheye_magic'),
])
def test_rejections(types, changes, match):
    with pytest.raises(ConversionError, match=match):
        camera_info_to_intrinsics(_msg(types, **changes))


def test_model_none_without_coefficients_is_accepted(types):
    out = camera_info_to_intrinsics(_msg(types, distortion_model='none', d=[]))
    assert out.width == 1600
