"""Built-in rigs: physically sane nuScenes values, scaling, the AV2 copy equals the files."""

from pathlib import Path

import numpy as np
import pytest

from insmapper_ros.data.builtin_rigs import av2_ring_rig, nuscenes_rig
from insmapper_ros.errors import CalibrationError
from insmapper_ros.rig import AV2_RING_CAMERAS, NUSCENES_CAMERAS

AV2_CALIBRATION = (Path(__file__).resolve().parents[3] / 'shared' / 'data' / 'av2'
                   / '7fab2350-7eaf-3b7e-a39d-6937a4c1bede' / 'calibration')


def yaw_deg(camera):
    z = camera.base_from_optical[:3, 2]
    return np.degrees(np.arctan2(z[1], z[0]))


def hfov_deg(camera):
    return np.degrees(2 * np.arctan(camera.width / 2 / camera.intrinsics[0, 0]))


def angle_diff(a, b):
    return abs((a - b + 180.0) % 360.0 - 180.0)


def check_rotations(rig):
    for cam in rig.cameras:
        r = cam.base_from_optical[:3, :3]
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) == pytest.approx(1.0)
        # optical z looks out horizontally, optical y points down, optical x to the right
        assert abs(r[2, 2]) < 0.1, cam.name  # pitched by at most ~6 deg
        assert r[2, 1] < -0.99, cam.name


def test_nuscenes_rig_is_physically_sane():
    rig = nuscenes_rig()
    assert rig.camera_names == NUSCENES_CAMERAS
    expected_yaw = {'cam_front': 0, 'cam_front_right': -55, 'cam_front_left': 55,
                    'cam_back': 180, 'cam_back_left': 110, 'cam_back_right': -110}
    check_rotations(rig)
    for cam in rig.cameras:
        assert (cam.width, cam.height) == (1600, 900)
        assert angle_diff(yaw_deg(cam), expected_yaw[cam.name]) < 6, cam.name
        assert 1.45 < cam.base_from_optical[2, 3] < 1.65, cam.name
        assert 750 < cam.intrinsics[0, 2] < 850 and 450 < cam.intrinsics[1, 2] < 520
        if cam.name == 'cam_back':
            assert 85 < hfov_deg(cam) < 125
            assert cam.base_from_optical[0, 3] < 0.1  # at the rear axle
        else:
            assert 60 < hfov_deg(cam) < 72
            assert cam.base_from_optical[0, 3] > 1.0  # ahead of the rear axle
        # left cameras sit on the left (y > 0), right ones on the right
        if 'left' in cam.name:
            assert cam.base_from_optical[1, 3] > 0.4
        if 'right' in cam.name:
            assert cam.base_from_optical[1, 3] < -0.4


def test_nuscenes_rig_scales_intrinsics_with_the_image():
    full, half = nuscenes_rig(), nuscenes_rig(800, 450)
    for a, b in zip(full.cameras, half.cameras, strict=True):
        assert (b.width, b.height) == (800, 450)
        np.testing.assert_allclose(b.intrinsics[:2], a.intrinsics[:2] / 2)
        assert hfov_deg(b) == pytest.approx(hfov_deg(a))
        np.testing.assert_array_equal(a.base_from_optical, b.base_from_optical)
    with pytest.raises(CalibrationError, match='0x900'):
        nuscenes_rig(0, 900)


def test_av2_ring_rig_is_physically_sane():
    rig = av2_ring_rig()
    assert rig.camera_names == AV2_RING_CAMERAS
    check_rotations(rig)
    expected_yaw = {'ring_front_center': 0, 'ring_front_left': 45, 'ring_front_right': -45,
                    'ring_side_left': 99, 'ring_side_right': -99, 'ring_rear_left': 153,
                    'ring_rear_right': -153}
    for cam in rig.cameras:
        assert angle_diff(yaw_deg(cam), expected_yaw[cam.name]) < 3, cam.name
        assert 1.3 < cam.base_from_optical[2, 3] < 1.5
    front = rig.camera('ring_front_center')
    assert (front.width, front.height) == (1550, 2048)  # portrait
    half = av2_ring_rig(scale=0.5)
    assert (half.cameras[0].width, half.cameras[0].height) == (775, 1024)
    np.testing.assert_allclose(half.cameras[1].intrinsics[0, 0],
                               rig.cameras[1].intrinsics[0, 0] / 2)


@pytest.mark.skipif(not AV2_CALIBRATION.is_dir(),
                    reason=f'AV2 calibration not present at {AV2_CALIBRATION}')
def test_av2_constants_equal_the_calibration_files():
    from insmapper_ros.data.av2 import load_av2_rig

    from_files = load_av2_rig(AV2_CALIBRATION)
    built_in = av2_ring_rig()
    assert from_files.camera_names == built_in.camera_names
    for a, b in zip(from_files.cameras, built_in.cameras, strict=True):
        assert (a.width, a.height) == (b.width, b.height)
        np.testing.assert_allclose(a.intrinsics, b.intrinsics, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.base_from_optical, b.base_from_optical, rtol=0, atol=1e-12)
