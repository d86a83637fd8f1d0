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
def test_jpeg_bomb_is_a_size_fault_and_never_decoded(types, decoded, decode_threads):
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


def test_only_checked_cameras_are_decoded(types, decoded):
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


# Reduced decoding. A 409x233 rig: not a multiple of 2, 4 or 8, so the decode factor and the
# decoded / CameraInfo size ratio differ (205 / 409 = 0.5012), which the intrinsics must not use.
RW, RH = 409, 233
RK = np.array([[300.0, 0, 204.3], [0, 290.0, 116.1], [0, 0, 1]])
# Pixel targets (full image) of the 3D points, 25+ px from the edges and 40+ px apart.
TARGETS = np.array([[40.2, 35.7], [370.8, 200.4], [200.1, 110.9], [300.3, 60.6]])
SIGMA = 5.0


def blob_message(types, fmt='jpeg'):
    """Gaussian blobs where 3D points at depths 4-10 m project with RK; the points (optical).

    The blobs are centred at continuous pixel positions with the origin at the image's top-left
    corner (pixel i spans [i, i + 1)), the convention the pipeline scales K in.
    """
    depth = np.array([4.0, 7.0, 10.0, 5.5])
    points = np.linalg.solve(RK, np.column_stack([TARGETS, np.ones(4)]).T).T * depth[:, None]
    x, y = np.arange(RW) + 0.5, np.arange(RH) + 0.5
    grey = np.full((RH, RW), 40.0)
    for u, v in TARGETS:
        grey += 200.0 * np.exp(-((x[None] - u) ** 2 + (y[:, None] - v) ** 2) / (2 * SIGMA ** 2))
    rgb = np.repeat(np.round(grey)[..., None], 3, axis=2).astype(np.uint8)
    if fmt == 'raw':
        return rgb_to_image_msg(rgb, types, 0, 'x', 'bgr8'), points
    return rgb_to_compressed_msg(rgb, types, 0, 'x', fmt=fmt, quality=95), points


def centroid(rgb, near_uv, radius):
    """Intensity centroid (top-left-corner convention) of the blob within ``radius`` of a point."""
    grey = np.clip(rgb[..., 1].astype(np.float64) - 40.0, 0.0, None)
    ys, xs = np.mgrid[0:grey.shape[0], 0:grey.shape[1]] + 0.5
    window = (xs - near_uv[0]) ** 2 + (ys - near_uv[1]) ** 2 <= radius ** 2
    weight = grey * window
    return np.array([(weight * xs).sum(), (weight * ys).sum()]) / weight.sum()


def reduced_assembler(types, decode_min_size):
    asm = FrameAssembler(CAMS, make_extrinsics(), decode_min_size=decode_min_size)
    for cam in CAMS:
        assert asm.set_camera_info(
            cam, intrinsics_to_camera_info_msg(RK, RW, RH, types, 0, 'x')) is None
    return asm


@pytest.mark.parametrize(('min_size', 'factor'), [(None, 1), ((200, 110), 2), ((100, 55), 4)])
def test_reduced_decode_keeps_where_a_3d_point_lands(types, min_size, factor):
    """A 3D point's projection with the returned K is where its blob is in the decoded image.

    Measured (quality 95): at most 0.013 pixels of the decoded image at factors 1, 2 and 4.
    K scaled by the decoded / CameraInfo size ratio instead misses the bottom-right blob by 0.45
    (1/2) and 0.68 (1/4) pixels, K in the pixel-centre convention ((cx + 0.5) / f - 0.5) every
    blob by 0.25 (1/2) and 0.37 (1/4): the bound, 0.08, lies 3x below either.
    """
    msg, points = blob_message(types)
    frame = reduced_assembler(types, min_size).assemble(synced([msg, msg]))
    rgb, k = frame.images[0], frame.intrinsics[0]
    assert rgb.shape[1::-1] == (-(-RW // factor), -(-RH // factor))
    for point, target in zip(points, TARGETS, strict=True):
        projected = (k @ point)[:2] / point[2]
        found = centroid(rgb, projected, 4 * SIGMA / factor)
        assert np.abs(found - projected).max() < 0.08, (factor, target, found, projected)
        # the same place as in the full image, in its pixels
        assert np.abs(found * factor - target).max() < 0.08 * factor


def test_the_network_input_keeps_where_a_3d_point_lands_after_a_reduced_decode(types):
    """Through preprocess_frame's letterbox resize, full and reduced decoding alike.

    The network's projection matrix puts each 3D point on its blob in the network image.
    Measured: at most 0.015 (full decode, then a 4.3x bilinear downscale) and 0.03 (1/4, then
    1.07x) network pixels; either alternative K of the test above would be 0.3-0.6 off here.
    """
    from insmapper_ros.model.config import InputConfig
    from insmapper_ros.model.preprocess import preprocess_frame

    msg, points = blob_message(types)
    config = InputConfig(num_cameras=2, height=56, width=96)
    for min_size in (None, (100, 55)):
        frame = reduced_assembler(types, min_size).assemble(synced([msg, msg]))
        images, projections = preprocess_frame(frame.images, frame.intrinsics,
                                               frame.base_from_optical, config)
        # green channel back to grey levels: (N, 3, H, W) normalised -> (H, W, 3)
        green = images[0, 1].numpy() * config.std[1] + config.mean[1]
        network = np.repeat(green[..., None], 3, axis=2)
        for point in points:
            uvw = projections[0].numpy().astype(np.float64) @ np.append(point, 1.0)
            projected = uvw[:2] / uvw[2]
            found = centroid(network, projected, 4 * SIGMA * 96 / RW)
            assert np.abs(found - projected).max() < 0.1, (min_size, found, projected)


@pytest.mark.parametrize('fmt', ['png', 'raw'])
def test_png_and_raw_images_are_decoded_at_full_size_with_a_min_size(types, fmt):
    msg, _ = blob_message(types, fmt)
    frame = reduced_assembler(types, (100, 55)).assemble(synced([msg, msg]))
    assert frame.images[0].shape == (RH, RW, 3)
    np.testing.assert_array_equal(frame.intrinsics[0], RK)


@pytest.mark.parametrize('decode_threads', [0, 2])
def test_a_decoded_size_other_than_the_reduced_camera_info_size_is_a_size_fault(
        types, monkeypatch, decode_threads):
    import insmapper_ros.online.frame as frame_module
    real = frame_module.image_msg_to_rgb
    # a decoder that ignores the reduction (the full 409x233 image where 205x117 is due)
    monkeypatch.setattr(frame_module, 'image_msg_to_rgb',
                        lambda msg, max_pixels, min_size=None: real(msg, max_pixels))
    msg, _ = blob_message(types)
    asm = FrameAssembler(CAMS, make_extrinsics(), decode_threads, decode_min_size=(200, 110))
    try:
        for cam in CAMS:
            asm.set_camera_info(cam, intrinsics_to_camera_info_msg(RK, RW, RH, types, 0, 'x'))
        with pytest.raises(FrameFaults) as err:
            asm.assemble(synced([msg, msg]))
    finally:
        asm.close()
    assert kinds(err) == [('cam_front', 'size'), ('cam_back', 'size')]
    message = err.value.faults[0].message
    assert 'decoded image is 409x233' in message and '1/2: 205x117' in message


def test_reduced_decode_size_is_twice_the_letterbox_input_and_none_for_fixed_scale():
    from insmapper_ros.model.config import InputConfig, preset
    from insmapper_ros.online.frame import reduced_decode_size

    assert reduced_decode_size(InputConfig(height=176, width=320)) == (640, 352)
    assert reduced_decode_size(preset('small_lite').input) == (640, 352)
    assert reduced_decode_size(preset('maptr_nano').input) is None
    assert reduced_decode_size(None) is None
