import numpy as np
import pytest

from insmapper_ros.errors import CalibrationError
from insmapper_ros.online.frame import FrameAssembler, FrameFaults
from insmapper_ros.online.sync import SyncedSet
from msg_conversions.camera_info import intrinsics_to_camera_info_msg
from msg_conversions.image import (
    encode_rgb,
    encoded_to_compressed_msg,
    rgb_to_compressed_msg,
    rgb_to_image_msg,
)
from msg_conversions.types import rosbags_types

CAMS = ('cam_front', 'cam_back')
W, H = 32, 24
K = np.array([[20.0, 0, 16], [0, 20.0, 12], [0, 0, 1]])


@pytest.fixture(scope='module')
def types():
    return rosbags_types()


def make_extrinsics(overrides=None):
    overrides = overrides or {}

    def lookup(camera):
        if camera in overrides:
            value = overrides[camera]
            if isinstance(value, Exception):
                raise value
            return value
        return np.eye(4)
    return lookup


def image(types, seed, w=W, h=H):
    rgb = np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)
    return rgb, rgb_to_compressed_msg(rgb, types, 0, 'x', fmt='png')


def synced(messages):
    return SyncedSet(stamp_ns=5, cameras=CAMS, stamps_ns=(5, 5), messages=tuple(messages),
                     receipts_ns=(0, 0))


def assembler(types, extrinsics=None, decode_threads=0):
    asm = FrameAssembler(CAMS, extrinsics or make_extrinsics(), decode_threads)
    for cam in CAMS:
        info = intrinsics_to_camera_info_msg(K, W, H, types, 0, 'x')
        assert asm.set_camera_info(cam, info) is None
    return asm


@pytest.mark.parametrize('decode_threads', [0, 2])
def test_good_set_gives_inputs_in_camera_order(types, decode_threads):
    asm = assembler(types, decode_threads=decode_threads)
    rgb0, m0 = image(types, 0)
    rgb1, m1 = image(types, 1)
    frame = asm.assemble(synced([m0, m1]))
    assert frame.stamp_ns == 5 and frame.cameras == CAMS
    np.testing.assert_array_equal(frame.images[0], rgb0)
    np.testing.assert_array_equal(frame.images[1], rgb1)
    np.testing.assert_allclose(frame.intrinsics[1], K)
    assert frame.base_from_optical[0].shape == (4, 4)


def test_raw_image_accepted(types):
    asm = assembler(types)
    rgb = np.zeros((H, W, 3), np.uint8)
    raw = rgb_to_image_msg(rgb, types, 0, 'x', 'bgr8')
    frame = asm.assemble(synced([raw, image(types, 1)[1]]))
    assert frame.images[0].shape == (H, W, 3)


def kinds(err):
    return [(f.camera, f.kind) for f in err.value.faults]


@pytest.mark.parametrize('decode_threads', [0, 2])
def test_corrupt_jpeg_names_camera(types, decode_threads):
    asm = assembler(types, decode_threads=decode_threads)
    bad = encoded_to_compressed_msg(b'\xff\xd8 not a jpeg', types, 0, 'x')
    with pytest.raises(FrameFaults) as err:
        asm.assemble(synced([image(types, 0)[1], bad]))
    assert kinds(err) == [('cam_back', 'decode')]


def test_wrong_encoding_is_a_decode_fault(types):
    asm = assembler(types)
    msg = rgb_to_image_msg(np.zeros((H, W, 3), np.uint8), types, 0, 'x')
    msg.encoding = '16UC1'
    with pytest.raises(FrameFaults) as err:
        asm.assemble(synced([msg, image(types, 1)[1]]))
    assert kinds(err) == [('cam_front', 'decode')]


def test_missing_and_invalid_camera_info(types):
    asm = FrameAssembler(CAMS, make_extrinsics())
    with pytest.raises(FrameFaults) as err:
        asm.assemble(synced([image(types, 0)[1], image(types, 1)[1]]))
    assert kinds(err) == [('cam_front', 'camera_info'), ('cam_back', 'camera_info')]
    info = intrinsics_to_camera_info_msg(K, W, H, types, 0, 'x')
    info.k = np.full(9, np.nan)
    reason = asm.set_camera_info('cam_front', info)
    assert reason is not None and 'finite' in reason
    with pytest.raises(FrameFaults) as err:  # the invalid one is kept, and named, not ignored
        asm.assemble(synced([image(types, 0)[1], image(types, 1)[1]]))
    assert kinds(err) == [('cam_front', 'camera_info'), ('cam_back', 'camera_info')]
    assert err.value.faults[0].message == reason


def test_missing_transform_and_nan_extrinsics(types):
    nan = np.full((4, 4), np.nan)
    asm = assembler(types, make_extrinsics({
        'cam_front': CalibrationError('no transform base_link <- cam_front_optical'),
        'cam_back': nan}))
    with pytest.raises(FrameFaults) as err:
        asm.assemble(synced([image(types, 0)[1], image(types, 1)[1]]))
    assert kinds(err) == [('cam_front', 'transform'), ('cam_back', 'calibration')]
    assert 'cam_front_optical' in err.value.faults[0].message


def test_image_size_disagreeing_with_camera_info(types):
    asm = assembler(types)
    with pytest.raises(FrameFaults) as err:
        asm.assemble(synced([image(types, 0)[1], image(types, 1, w=40)[1]]))
    assert kinds(err) == [('cam_back', 'size')]
    assert '40x24' in err.value.faults[0].message


def jpeg_bomb(types, width, height):
    """A valid 32x24 JPEG whose frame header claims ``width`` x ``height``."""
    data = bytearray(encode_rgb(np.zeros((H, W, 3), np.uint8)))
    sof = data.index(b'\xff\xc0')
    data[sof + 5:sof + 9] = height.to_bytes(2, 'big') + width.to_bytes(2, 'big')
    return encoded_to_compressed_msg(bytes(data), types, 0, 'x')


@pytest.mark.parametrize('decode_threads', [0, 2])
def test_jpeg_bomb_is_a_size_fault_and_never_decoded(types, monkeypatch, decode_threads):
    import insmapper_ros.online.frame as frame_module
    decoded = []
    real = frame_module.image_msg_to_rgb

    def counting(msg, max_pixels):
        decoded.append(msg)
        return real(msg, max_pixels)

    monkeypatch.setattr(frame_module, 'image_msg_to_rgb', counting)
    asm = assembler(types, decode_threads=decode_threads)
    try:
        bomb = jpeg_bomb(types, 30000, 30000)
        good = image(types, 0)[1]
        with pytest.raises(FrameFaults) as err:
            asm.assemble(synced([good, bomb]))
        assert kinds(err) == [('cam_back', 'size')]
        assert '30000x30000' in err.value.faults[0].message
        assert all(m is not bomb for m in decoded)
    finally:
        asm.close()


def test_only_checked_cameras_are_decoded(types, monkeypatch):
    import insmapper_ros.online.frame as frame_module
    decoded = []
    real = frame_module.image_msg_to_rgb
    monkeypatch.setattr(frame_module, 'image_msg_to_rgb',
                        lambda msg, max_pixels: decoded.append(msg) or real(msg, max_pixels))
    asm = FrameAssembler(CAMS, make_extrinsics())
    asm.set_camera_info('cam_front', intrinsics_to_camera_info_msg(K, W, H, types, 0, 'x'))
    m0, m1 = image(types, 0)[1], image(types, 1)[1]
    with pytest.raises(FrameFaults) as err:
        asm.assemble(synced([m0, m1]))
    assert kinds(err) == [('cam_back', 'camera_info')]
    assert decoded == [m0]  # cam_back has no CameraInfo: checked, never decoded


def test_camera_info_over_the_pixel_limit_is_refused(types):
    asm = FrameAssembler(CAMS, make_extrinsics(), max_pixels=W * H - 1)
    reason = asm.set_camera_info('cam_front',
                                 intrinsics_to_camera_info_msg(K, W, H, types, 0, 'x'))
    assert reason is not None and 'over the limit' in reason
