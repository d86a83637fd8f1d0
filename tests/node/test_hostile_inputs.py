"""Hostile input without a ROS graph (issue 14 items 1, 2, 8): image headers, absurd calibration,
future, unset and jumping stamps, non-finite checkpoints."""

from pathlib import Path

import numpy as np
import pytest

from insmapper_ros.errors import ConfigError
from insmapper_ros.node.params import NodeParams, validate
from insmapper_ros.online.sync import SyncConfig, Synchronizer
from msg_conversions.camera_info import camera_info_to_intrinsics, intrinsics_to_camera_info_msg
from msg_conversions.errors import ConversionError
from msg_conversions.image import (
    encode_rgb,
    encoded_image_size,
    encoded_to_compressed_msg,
    image_msg_size,
    image_msg_to_rgb,
    rgb_to_image_msg,
)
from msg_conversions.transform import (
    StaticTransformStore,
    matrix_to_transform_stamped,
    transform_to_matrix,
)
from msg_conversions.types import rosbags_types

TINY_MODEL = Path(__file__).with_name('tiny_model.yaml')
MS = 1_000_000
S = 1_000_000_000
T0 = 1_700_000_000 * S
PERIOD_NS = 100 * MS


@pytest.fixture(scope='module')
def types():
    return rosbags_types()


def jpeg_claiming(width, height, real=(32, 24)):
    """A valid JPEG of size ``real`` whose frame header is patched to ``width`` x ``height``."""
    data = bytearray(encode_rgb(np.zeros((real[1], real[0], 3), np.uint8)))
    sof = data.index(b'\xff\xc0')
    data[sof + 5:sof + 9] = height.to_bytes(2, 'big') + width.to_bytes(2, 'big')
    return bytes(data)


# -- item 1: sizes from headers, before decoding ---------------------------------------------

@pytest.mark.parametrize('fmt', ['jpeg', 'png'])
@pytest.mark.parametrize('size', [(1, 1), (32, 24), (1600, 900), (901, 1601)])
def test_header_size_matches_the_encoded_size(fmt, size):
    w, h = size
    rgb = np.random.default_rng(w).integers(0, 255, (h, w, 3), dtype=np.uint8)
    assert encoded_image_size(encode_rgb(rgb, fmt)) == (w, h)


def test_header_size_of_progressive_jpeg_and_with_an_exif_thumbnail():
    import cv2
    ok, progressive = cv2.imencode('.jpg', np.zeros((33, 45, 3), np.uint8),
                                   [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert ok and encoded_image_size(progressive.tobytes()) == (45, 33)
    # An APP1 segment holding a 4000x3000 thumbnail's frame header must be skipped by length.
    main = encode_rgb(np.zeros((24, 32, 3), np.uint8))
    fake_thumb = b'Exif\x00\x00' + jpeg_claiming(4000, 3000)
    app1 = b'\xff\xe1' + (len(fake_thumb) + 2).to_bytes(2, 'big') + fake_thumb
    assert encoded_image_size(main[:2] + app1 + main[2:]) == (32, 24)


@pytest.mark.parametrize('data, fragment', [
    (b'', 'not a JPEG or PNG'),
    (b'GIF89a....', 'not a JPEG or PNG'),
    (b'\xff\xd8\xff', 'truncated'),
    (b'\xff\xd8 not a jpeg', 'no marker'),
    (b'\xff\xd8\xff\xda\x00\x04\x00\x00', 'no frame header before'),
    (b'\x89PNG\r\n\x1a\n\x00\x00', 'IHDR'),
])
def test_unreadable_headers_are_conversion_errors(data, fragment):
    with pytest.raises(ConversionError, match=fragment):
        encoded_image_size(data)


def test_zero_height_header_is_refused():
    with pytest.raises(ConversionError, match='zero size'):
        encoded_image_size(jpeg_claiming(32, 0))


def test_jpeg_bomb_is_refused_before_decoding(types):
    bomb = encoded_to_compressed_msg(jpeg_claiming(30000, 30000), types, 0, 'x')
    assert image_msg_size(bomb) == (30000, 30000)
    with pytest.raises(ConversionError, match='30000x30000'):
        image_msg_to_rgb(bomb)  # the default limit; would allocate 2.7 GB if decoded
    with pytest.raises(ConversionError, match='over the limit of 100'):
        image_msg_to_rgb(encoded_to_compressed_msg(jpeg_claiming(32, 24), types, 0, 'x'), 100)


def test_raw_image_size_comes_from_its_fields(types):
    raw = rgb_to_image_msg(np.zeros((24, 32, 3), np.uint8), types, 0, 'x')
    assert image_msg_size(raw) == (32, 24)


# -- item 8: absurd calibration ---------------------------------------------------------------

K = np.array([[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]])


def info_with(types, width=1600, height=900, **entries):
    k = K.copy().reshape(-1)
    for index, value in entries.items():
        k[int(index[1:])] = value
    msg = intrinsics_to_camera_info_msg(K, width, height, types, 0, 'f')
    msg.k = k
    return msg


@pytest.mark.parametrize('entries, fragment', [
    ({'k2': 1e308}, 'principal point'),
    ({'k5': -1e5}, 'principal point'),
    ({'k0': 1e-300}, 'focal lengths'),
    ({'k4': 1e9}, 'focal lengths'),
    ({'k8': 0.0}, 'last row'),
    ({'k7': 3.0}, 'last row'),
])
def test_absurd_intrinsics_are_refused(types, entries, fragment):
    with pytest.raises(ConversionError, match=fragment):
        camera_info_to_intrinsics(info_with(types, **entries))


def test_plausible_intrinsics_pass_and_size_limit_holds(types):
    # A wide lens (f = 0.2 x width) with the principal point off-centre still passes.
    assert camera_info_to_intrinsics(info_with(types, k0=320.0, k4=320.0, k2=1700.0)).width == 1600
    with pytest.raises(ConversionError, match='over the limit'):
        camera_info_to_intrinsics(info_with(types), max_pixels=1600 * 900 - 1)


def test_absurd_translation_is_refused(types):
    stamped = matrix_to_transform_stamped(np.eye(4), 'base_link', 'cam_back_optical', 0, types)
    stamped.transform.translation.y = 1e300
    with pytest.raises(ConversionError, match='cam_back_optical.*over'):
        transform_to_matrix(stamped)
    far = np.eye(4)
    far[0, 3] = 1e300
    with pytest.raises(ConversionError, match='over'):
        StaticTransformStore().add('base_link', 'cam_back_optical', far)
    utm = np.eye(4)
    utm[:2, 3] = [5e5, 5.5e6]  # a map frame in UTM coordinates is fine
    StaticTransformStore().add('utm', 'map', utm)


# -- item 2 and 8: stamps ---------------------------------------------------------------------

CAMS = ('cam_front', 'cam_back')


def make_sync(cameras=CAMS, **kwargs):
    return Synchronizer(SyncConfig(tuple(cameras), **kwargs))


class Feeder:
    """Feeds one message at a time with a receipt clock that follows the stamps."""

    def __init__(self, sync):
        self.sync = sync
        self.sets = []

    def add(self, cam, stamp, receipt=None):
        receipt = stamp - T0 if receipt is None else receipt
        out = self.sync.add(cam, stamp, (cam, stamp), receipt)
        if out is not None:
            self.sets.append(out.stamp_ns)
        return out

    def frame(self, k, cameras=CAMS, offset_ns=0, receipt=None):
        stamp = T0 + k * PERIOD_NS
        for cam in cameras:
            self.add(cam, stamp + offset_ns, receipt=k * PERIOD_NS if receipt is None else receipt)
        return stamp + offset_ns


@pytest.mark.parametrize('bad_first', [False, True])
def test_future_stamps_are_dropped_counted_and_sets_resume(bad_first):
    f = Feeder(make_sync())
    if not bad_first:
        f.frame(0)
    for i in range(4):  # four cam_back images 100 s ahead fill its queue
        f.add('cam_back', T0 + 100 * S + i * PERIOD_NS, receipt=PERIOD_NS // 2)
    expected = [f.frame(k) for k in range(1, 4)]
    assert f.sets[-3:] == expected
    assert f.sync.leading == {'cam_front': 0, 'cam_back': 4}
    failures = f.sync.pop_failures()
    leading = [x for x in failures if x.leading]
    assert len(leading) == 4 and all(x.camera_fault == 'cam_back' for x in leading)
    assert leading[0].lead_ns > 99 * S
    assert 'cam_back' in leading[0].reason() and 'leads the other cameras' in leading[0].reason()


def test_two_bad_cameras_of_six_do_not_freeze_the_others():
    cams = ('c0', 'c1', 'c2', 'c3', 'c4', 'c5')
    f = Feeder(make_sync(cams))
    f.frame(0, cams)
    for cam in ('c3', 'c4'):
        for i in range(4):
            f.add(cam, T0 + 100 * S + i, receipt=PERIOD_NS // 2)
    assert [f.frame(k, cams) for k in (1, 2)] == f.sets[-2:]
    assert f.sync.leading['c3'] == 4 and f.sync.leading['c4'] == 4
    assert sum(f.sync.leading.values()) == 8


def test_a_silent_camera_does_not_make_the_others_lead():
    f = Feeder(make_sync())
    f.frame(0)
    for k in range(1, 60):  # cam_back silent for 5.9 s while receipt time runs with the stamps
        f.add('cam_front', T0 + k * PERIOD_NS, receipt=k * PERIOD_NS)
    assert f.sync.leading == {'cam_front': 0, 'cam_back': 0}
    stamp = f.frame(60)
    assert f.sets[-1] == stamp


def test_a_fast_replay_with_one_camera_taken_late_drops_nothing_as_leading():
    # 30x real time; cam_back's images stop for 40 frames (4 s of stamps, 0.13 s of receipt
    # time), as when an overloaded node takes them late, then arrive in a burst.
    f = Feeder(make_sync())
    receipt = 0
    for k in range(50):
        receipt = k * PERIOD_NS // 30
        f.add('cam_front', T0 + k * PERIOD_NS, receipt=receipt)
        f.add('cam_back', T0 + k * PERIOD_NS, receipt=receipt)
    for k in range(50, 90):
        f.add('cam_front', T0 + k * PERIOD_NS, receipt=k * PERIOD_NS // 30)
    for k in range(50, 90):
        f.add('cam_back', T0 + k * PERIOD_NS, receipt=90 * PERIOD_NS // 30 + k)
    for k in range(90, 100):
        receipt = k * PERIOD_NS // 30 + MS
        f.add('cam_front', T0 + k * PERIOD_NS, receipt=receipt)
        f.add('cam_back', T0 + k * PERIOD_NS, receipt=receipt)
    assert f.sync.leading == {'cam_front': 0, 'cam_back': 0}
    assert f.sets[-1] == T0 + 99 * PERIOD_NS and len(f.sets) >= 60


def test_all_cameras_jumping_forward_lose_at_most_one_set():
    f = Feeder(make_sync())
    f.frame(0)
    jump = 3600 * S
    f.frame(1, offset_ns=jump)  # cam_front leads and is dropped, then cam_back agrees
    assert [f.frame(k, offset_ns=jump) for k in (2, 3)] == f.sets[-2:]


def test_zero_stamp_is_a_bad_stamp_of_its_camera_and_resets_nothing():
    f = Feeder(make_sync())
    f.frame(0)
    f.sync.pop_failures()
    f.add('cam_front', T0 + PERIOD_NS, receipt=PERIOD_NS)
    assert f.add('cam_back', 0, receipt=PERIOD_NS) is None
    failures = f.sync.pop_failures()
    assert [x.camera_fault for x in failures] == ['cam_back']
    assert 'cam_back' in failures[0].reason() and 'bad stamp 0' in failures[0].reason()
    assert f.sync.bad_stamps['cam_back'] == 1 and f.sync.time_jumps == 0
    assert f.sync.waiting_for() == ('cam_back',)  # not 'cam_front': its message is kept
    f.add('cam_back', T0 + PERIOD_NS, receipt=PERIOD_NS)
    assert f.sets == [T0, T0 + PERIOD_NS]


def test_one_camera_far_behind_is_late_and_all_behind_restarts():
    f = Feeder(make_sync())
    for k in range(30):
        f.frame(k)
    f.add('cam_back', T0, receipt=30 * PERIOD_NS)  # one camera alone 2.9 s back: late
    assert f.sync.time_jumps == 0 and f.sync.late['cam_back'] == 1
    assert f.frame(30) == f.sets[-1]
    # The replay starts over: both cameras go back to T0.
    f.add('cam_front', T0, receipt=31 * PERIOD_NS)
    f.add('cam_back', T0, receipt=31 * PERIOD_NS)
    assert f.sync.time_jumps == 1
    assert f.sets[-1] == T0 + 30 * PERIOD_NS  # cam_front's T0 was late before the restart
    assert [f.frame(k, receipt=(31 + k) * PERIOD_NS) for k in (1, 2)] == f.sets[-2:]


def test_max_lead_must_exceed_the_slop():
    with pytest.raises(ConfigError, match='max_lead_s'):
        SyncConfig(CAMS, slop_s=0.5, max_lead_s=0.4)
    assert validate({'sync.max_lead_s': 0.0}, running=False) is not None
    assert validate({'input.qos': 'best_effort'}, running=False) is not None
    assert validate({'input.max_image_pixels': 0}, running=False) is not None
    with pytest.raises(ConfigError, match='greater than sync.slop_s'):
        NodeParams.from_values({'sync.slop_s': 3.0})
    params = NodeParams.from_values({'input.qos': 'reliable', 'sync.max_lead_s': 5})
    assert params.input_qos == 'reliable' and params.sync_max_lead_s == 5.0


# -- item 8: a checkpoint of NaN weights ------------------------------------------------------

def test_all_nan_checkpoint_is_refused_at_load(tmp_path):
    import torch

    from insmapper_ros.model.checkpoint import save_checkpoint
    from insmapper_ros.model.config import load_config
    from insmapper_ros.model.insmapper import build_model
    from insmapper_ros.node.errors import NodeStartError
    from insmapper_ros.node.model_loader import load_predictor

    torch.set_num_threads(1)
    model = build_model(load_config(str(TINY_MODEL)))
    with torch.no_grad():
        for param in model.parameters():
            param.fill_(float('nan'))
    path = tmp_path / 'nan.safetensors'
    save_checkpoint(model, path)
    with pytest.raises(NodeStartError, match=r'nan\.safetensors.*non-finite'):
        load_predictor(str(path), 'small', 'cpu', 'fp32')
