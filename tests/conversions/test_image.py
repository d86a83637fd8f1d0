import cv2
import numpy as np
import pytest

from msg_conversions import ConversionError
from msg_conversions.image import (
    encode_rgb,
    encoded_to_compressed_msg,
    image_msg_reduction,
    image_msg_to_rgb,
    jpeg_reduction,
    reduced_intrinsics,
    reduced_size,
    rgb_to_compressed_msg,
    rgb_to_image_msg,
)
from msg_conversions.time import stamp_to_ns


def _rgb(h=12, w=20, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'rgba8', 'bgra8'])
def test_raw_round_trip_is_exact(types, encoding):
    rgb = _rgb()
    msg = rgb_to_image_msg(rgb, types, 1_500_000_000_123_456_789, 'cam_front_optical', encoding)
    assert msg.encoding == encoding
    assert stamp_to_ns(msg.header.stamp) == 1_500_000_000_123_456_789
    np.testing.assert_array_equal(image_msg_to_rgb(msg), rgb)


def test_mono8_becomes_grey_rgb(types):
    rgb = _rgb()
    out = image_msg_to_rgb(rgb_to_image_msg(rgb, types, 0, 'f', 'mono8'))
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    for channel in range(3):
        np.testing.assert_array_equal(out[..., channel], grey)


def test_row_padding_via_step_is_dropped(types):
    rgb = _rgb(5, 7)
    step = 7 * 3 + 11
    padded = np.full((5, step), 255, dtype=np.uint8)
    padded[:, :21] = rgb.reshape(5, 21)
    data = padded.reshape(-1) if types.backend == 'rosbags' else padded.tobytes()
    msg = types.make('sensor_msgs/msg/Image', height=5, width=7, encoding='rgb8', step=step,
                     data=data)
    np.testing.assert_array_equal(image_msg_to_rgb(msg), rgb)


def test_jpeg_round_trip_is_close_and_png_exact(types):
    rgb = np.tile(np.linspace(0, 255, 32, dtype=np.uint8)[None, :, None], (16, 1, 3))
    jpeg = image_msg_to_rgb(rgb_to_compressed_msg(rgb, types, 0, 'f', 'jpeg', quality=95))
    assert jpeg.shape == rgb.shape
    assert np.abs(jpeg.astype(int) - rgb).mean() < 3
    png = image_msg_to_rgb(rgb_to_compressed_msg(rgb, types, 0, 'f', 'png'))
    np.testing.assert_array_equal(png, rgb)


@pytest.mark.parametrize(('size', 'min_size', 'factor'), [
    ((1600, 900), (320, 176), 4),  # 400x225 still covers the small presets' input
    ((1600, 900), (640, 360), 2),
    ((800, 450), (320, 176), 2),
    ((801, 451), (401, 226), 2),  # libjpeg rounds up: 401x226
    ((801, 451), (402, 226), 1),
    ((1600, 900), (100, 50), 8),
    ((1600, 900), None, 1),
    ((300, 200), (320, 176), 1),  # smaller than the network input: full size
])
def test_jpeg_reduction_is_the_largest_that_covers_min_size(size, min_size, factor):
    assert jpeg_reduction(*size, min_size) == factor


def test_reduced_decode_has_reduced_size_and_png_stays_full(types):
    rgb = _rgb(57, 101)
    jpeg = rgb_to_compressed_msg(rgb, types, 0, 'f', 'jpeg')
    out = image_msg_to_rgb(jpeg, min_size=(20, 10))
    assert out.shape == (15, 26, 3) and (26, 15) == reduced_size(101, 57, 4)
    png = rgb_to_compressed_msg(rgb, types, 0, 'f', 'png')
    np.testing.assert_array_equal(image_msg_to_rgb(png, min_size=(20, 10)), rgb)
    with pytest.raises(ConversionError, match='reduction 3'):
        reduced_size(101, 57, 3)


def test_reduced_decode_of_a_sample_bag_frame_matches_full_decode_and_resize():
    """Half-size decode, then the network's bilinear resize, against two full-size paths.

    The frame is the front camera of bags/sample_nuscenes (800x450, JPEG quality 85, rendered).
    Measured (OpenCV 5.1): mean |difference| 0.71 grey levels against full decode + INTER_AREA,
    1.30 against full decode + INTER_LINEAR (what preprocess_frame does to a full image; that
    path itself is 1.02 from INTER_AREA); at the decoded size 0.28 against full decode +
    INTER_AREA to 400x225. The bounds leave a 2x margin or more.
    """
    from insmapper_ros.bags.reader import iter_messages

    topic = '/cameras/cam_front/image_rect/compressed'
    msg = next(iter(iter_messages('bags/sample_nuscenes', [topic]))).msg
    full = image_msg_to_rgb(msg)
    reduced = image_msg_to_rgb(msg, min_size=(320, 176))
    assert full.shape == (450, 800, 3) and reduced.shape == (225, 400, 3)
    network = (313, 176)  # the letterboxed size of 800x450 in a 320x176 input
    ours = cv2.resize(reduced, network, interpolation=cv2.INTER_LINEAR).astype(int)
    area = cv2.resize(full, network, interpolation=cv2.INTER_AREA)
    linear = cv2.resize(full, network, interpolation=cv2.INTER_LINEAR)
    assert np.abs(ours - area).mean() < 2.0
    assert np.abs(ours - linear).mean() < 3.0
    # at the decoded size itself the reduction is an area average of the full image
    half_area = cv2.resize(full, (400, 225), interpolation=cv2.INTER_AREA)
    assert np.abs(reduced.astype(int) - half_area).mean() < 2.0


def test_jpeg_quality_changes_size():
    rgb = _rgb(64, 64)
    assert len(encode_rgb(rgb, 'jpeg', 20)) < len(encode_rgb(rgb, 'jpeg', 95))


def test_encoded_bytes_pass_through_unchanged(types):
    data = encode_rgb(_rgb(), 'jpeg', 80)
    msg = encoded_to_compressed_msg(data, types, 7, 'f')
    assert bytes(msg.data) == data
    assert msg.format == 'jpeg'


def _raw(types, **fields):
    base = dict(height=2, width=2, encoding='rgb8', step=6, data=bytes(12))
    base.update(fields)
    if types.backend == 'rosbags':
        base['data'] = np.frombuffer(base['data'], np.uint8)
    return types.make('sensor_msgs/msg/Image', **base)


@pytest.mark.parametrize(('fields', 'match'), [
    (dict(encoding='yuv422'), 'yuv422'),
    (dict(encoding='mono16', is_bigendian=1, step=4, data=bytes(8)), 'big-endian'),
    (dict(step=5), 'step 5'),
    (dict(data=bytes(11)), '11 bytes'),
    (dict(height=0, data=b''), 'zero size'),
])
def test_raw_rejections(types, fields, match):
    with pytest.raises(ConversionError, match=match):
        image_msg_to_rgb(_raw(types, **fields))


def test_compressed_rejections(types):
    good = encode_rgb(_rgb(), 'jpeg', 80)
    with pytest.raises(ConversionError, match='could not be decoded'):
        image_msg_to_rgb(encoded_to_compressed_msg(good[:40], types, 0, 'f'))
    with pytest.raises(ConversionError, match='could not be decoded'):
        image_msg_to_rgb(encoded_to_compressed_msg(b'not an image at all', types, 0, 'f'))
    with pytest.raises(ConversionError, match='empty'):
        image_msg_to_rgb(encoded_to_compressed_msg(b'', types, 0, 'f'))
    msg = encoded_to_compressed_msg(good, types, 0, 'f')
    msg.format = 'tiff'
    with pytest.raises(ConversionError, match='tiff'):
        image_msg_to_rgb(msg)


def test_builders_reject_bad_arrays(types):
    with pytest.raises(ConversionError, match='uint8'):
        rgb_to_image_msg(np.zeros((4, 4, 3), np.float32), types, 0, 'f')
    with pytest.raises(ConversionError, match='quality'):
        encode_rgb(_rgb(), 'jpeg', 0)


def test_reduced_intrinsics_divide_the_first_two_rows_by_the_factor():
    k = np.array([[300.0, 0.5, 204.3], [0.0, 290.0, 116.1], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(reduced_intrinsics(k, 4),
                                  [[75.0, 0.125, 51.075], [0.0, 72.5, 29.025], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(reduced_intrinsics(k, 1), k)
    with pytest.raises(ConversionError, match='reduction 3'):
        reduced_intrinsics(k, 3)


def test_image_msg_reduction_is_the_factor_the_decode_uses(types):
    rgb = _rgb(h=48, w=80)
    jpeg = rgb_to_compressed_msg(rgb, types, 0, 'f', 'jpeg')
    for min_size in (None, (40, 24), (20, 12), (10, 6), (41, 10)):
        factor = image_msg_reduction(jpeg, min_size)
        assert factor == (1 if min_size is None else jpeg_reduction(80, 48, min_size))
        assert image_msg_to_rgb(jpeg, min_size=min_size).shape[1::-1] == \
            reduced_size(80, 48, factor)
    assert image_msg_reduction(rgb_to_compressed_msg(rgb, types, 0, 'f', 'png'), (10, 6)) == 1
    assert image_msg_reduction(rgb_to_image_msg(rgb, types, 0, 'f'), (10, 6)) == 1
    jpeg.format = 'theora'
    with pytest.raises(ConversionError, match="unsupported CompressedImage format 'theora'"):
        image_msg_reduction(jpeg, (10, 6))
