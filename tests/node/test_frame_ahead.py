"""Decoding ahead (FrameAssembler.prefetch): checked first, one image per camera, used once."""

import gc
import time
import weakref

import numpy as np
import pytest
from test_frame import H, K, W, assembler, image, jpeg_bomb, kinds, synced

import insmapper_ros.online.frame as frame_module
from insmapper_ros.online.frame import FrameFaults
from msg_conversions.camera_info import intrinsics_to_camera_info_msg
from msg_conversions.image import encode_rgb, encoded_to_compressed_msg
from msg_conversions.types import rosbags_types


@pytest.fixture(scope='module')
def types():
    return rosbags_types()


@pytest.fixture
def pooled(types):
    asm = assembler(types, decode_threads=2)
    yield asm
    asm.close()


def test_an_image_decoded_ahead_is_used_by_its_set_and_not_decoded_again(types, pooled,
                                                                         decoded):
    rgb0, m0 = image(types, 0)
    rgb1, m1 = image(types, 1)
    assert pooled.prefetch('cam_front', m0)
    frame = pooled.assemble(synced([m0, m1]))
    np.testing.assert_array_equal(frame.images[0], rgb0)
    np.testing.assert_array_equal(frame.images[1], rgb1)
    assert sorted(map(id, decoded)) == sorted([id(m0), id(m1)])  # each exactly once


def test_at_most_one_image_per_camera_is_decoded_ahead_until_the_next_set(types, pooled,
                                                                          decoded):
    old, new, back = image(types, 0)[1], image(types, 1)[1], image(types, 2)[1]
    assert pooled.prefetch('cam_front', old)
    assert not pooled.prefetch('cam_front', new)  # the slot is taken
    frame = pooled.assemble(synced([new, back]))  # old's set never formed: dropped here
    assert frame.images[0].shape == (H, W, 3)
    assert sum(m is new for m in decoded) == 1
    # the set emptied both slots: the next images are decoded ahead again
    assert pooled.prefetch('cam_front', image(types, 3)[1])
    assert pooled.prefetch('cam_back', image(types, 4)[1])


def test_a_jpeg_bomb_or_an_unchecked_camera_is_not_decoded_ahead(types, pooled, decoded):
    bomb = jpeg_bomb(types, 30000, 30000)
    assert not pooled.prefetch('cam_back', bomb)
    info = intrinsics_to_camera_info_msg(K, W, H, types, 0, 'x')
    info.k = np.full(9, np.nan)
    assert pooled.set_camera_info('cam_front', info) is not None
    good = image(types, 0)[1]
    assert not pooled.prefetch('cam_front', good)  # invalid CameraInfo
    with pytest.raises(FrameFaults) as err:  # the set still names both, as without decoding ahead
        pooled.assemble(synced([good, bomb]))
    assert kinds(err) == [('cam_front', 'camera_info'), ('cam_back', 'size')]
    assert decoded == []


def test_a_corrupt_image_decoded_ahead_is_a_decode_fault_of_its_set(types, pooled):
    data = encode_rgb(np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8))
    bad = encoded_to_compressed_msg(data[:len(data) // 2], types, 0, 'x')  # header intact
    assert pooled.prefetch('cam_back', bad)
    with pytest.raises(FrameFaults) as err:
        pooled.assemble(synced([image(types, 0)[1], bad]))
    assert kinds(err) == [('cam_back', 'decode')]


def test_a_camera_info_change_after_the_decode_ahead_faults_the_set_on_its_size(types, pooled,
                                                                                 decoded):
    m0, m1 = image(types, 0)[1], image(types, 1)[1]
    assert pooled.prefetch('cam_back', m1)
    pooled.set_camera_info('cam_back', intrinsics_to_camera_info_msg(K, 2 * W, 2 * H, types, 0,
                                                                     'x'))
    with pytest.raises(FrameFaults) as err:
        pooled.assemble(synced([m0, m1]))
    assert kinds(err) == [('cam_back', 'size')]
    assert '64x48' in err.value.faults[0].message


def test_nothing_is_decoded_ahead_without_a_pool_or_after_close(types, decoded):
    inline = assembler(types, decode_threads=0)
    assert not inline.prefetch('cam_front', image(types, 0)[1])
    pool = assembler(types, decode_threads=2)
    pool.close()
    assert not pool.prefetch('cam_front', image(types, 0)[1])
    assert decoded == []


def test_an_image_decoded_ahead_for_a_set_that_never_formed_is_freed_by_the_next_set(
        types, pooled, monkeypatch):
    decoded = {}  # id(msg) -> weak reference to its decoded array
    real = frame_module.image_msg_to_rgb

    def tracking(msg, max_pixels, min_size=None):
        rgb = real(msg, max_pixels, min_size)
        decoded[id(msg)] = weakref.ref(rgb)
        return rgb

    monkeypatch.setattr(frame_module, 'image_msg_to_rgb', tracking)
    stale, new, back = image(types, 0)[1], image(types, 1)[1], image(types, 2)[1]
    assert pooled.prefetch('cam_front', stale)
    deadline = time.monotonic() + 30.0
    while id(stale) not in decoded and time.monotonic() < deadline:
        time.sleep(0.01)
    assert decoded[id(stale)]() is not None  # held, waiting for its set
    frame = pooled.assemble(synced([new, back]))
    while decoded[id(stale)]() is not None and time.monotonic() < deadline:
        gc.collect()
        time.sleep(0.01)
    assert decoded[id(stale)]() is None
    assert decoded[id(new)]() is frame.images[0]


def test_a_decode_cancelled_by_close_is_a_decode_fault_not_an_exception(types, pooled):
    from concurrent.futures import Future

    _, msg = image(types, 0)
    cancelled = Future()
    assert cancelled.cancel()
    checked = frame_module._Checked('cam_front', msg, None, 1)
    fault = pooled._decoded((checked, cancelled))
    assert isinstance(fault, frame_module.CameraFault)
    assert (fault.camera, fault.kind) == ('cam_front', 'decode') and 'closed' in fault.message
