"""Behaviour of the camera synchroniser (docs/spec/ros.md section 3)."""

import random

import pytest

from insmapper_ros.errors import ConfigError
from insmapper_ros.online.sync import SyncConfig, Synchronizer
from insmapper_ros.rig import NUSCENES_CAMERAS

MS = 1_000_000
PERIOD_NS = round(1e9 / 12)
# nuScenes firing offsets from LIDAR_TOP in ms (docs/spec/ros.md section 3).
NUSCENES_OFFSETS_MS = {
    'cam_front_left': 7, 'cam_front': 15, 'cam_front_right': 22,
    'cam_back_right': 31, 'cam_back': 40, 'cam_back_left': 49,
}
T0 = 1_700_000_000 * 1_000_000_000


def frame_messages(k, offsets_ms=NUSCENES_OFFSETS_MS, jitter_ms=0.0, rng=None):
    """(camera, stamp_ns) of frame k, in stamp order."""
    out = []
    for cam, off in offsets_ms.items():
        jitter = rng.uniform(-jitter_ms, jitter_ms) if rng else 0.0
        out.append((cam, T0 + k * PERIOD_NS + round((off + jitter) * MS)))
    return sorted(out, key=lambda m: m[1])


def feed(sync, messages):
    """Add (camera, stamp) messages in the given order; return the emitted sets."""
    sets = []
    for i, (cam, stamp) in enumerate(messages):
        s = sync.add(cam, stamp, (cam, stamp), receipt_ns=i)
        if s is not None:
            sets.append(s)
    return sets


def make_sync(cameras=NUSCENES_CAMERAS, slop_s=0.06, queue_size=4):
    return Synchronizer(SyncConfig(cameras=tuple(cameras), slop_s=slop_s, queue_size=queue_size))


def span_ns(synced):
    """Newest minus oldest stamp of a set in ns."""
    return max(synced.stamps_ns) - min(synced.stamps_ns)


def assert_one_frame_per_set(sets):
    for s in sets:
        frames = {(st - T0) // PERIOD_NS for st in s.stamps_ns}
        assert len(frames) == 1, f'mixed-frame set {s.stamps_ns}'


def test_exact_stamps_one_set_per_frame():
    cams = NUSCENES_CAMERAS
    sync = make_sync(cams)
    msgs = [(c, T0 + k * PERIOD_NS) for k in range(5) for c in cams]
    sets = feed(sync, msgs)
    assert [s.stamp_ns for s in sets] == [T0 + k * PERIOD_NS for k in range(5)]
    for s in sets:
        assert s.cameras == cams
        assert [m[0] for m in s.messages] == list(cams)
        assert span_ns(s) == 0
    assert sync.sets_emitted == 5
    assert sync.pop_failures() == []


def test_set_is_emitted_by_its_last_message():
    cams = NUSCENES_CAMERAS
    sync = make_sync(cams)
    msgs = frame_messages(0)
    for cam, stamp in msgs[:-1]:
        assert sync.add(cam, stamp, None, 0) is None
    last_cam, last_stamp = msgs[-1]
    s = sync.add(last_cam, last_stamp, 'last', 7)
    assert s is not None
    assert s.messages[s.cameras.index(last_cam)] == 'last'
    assert s.last_receipt_ns == 7


def test_nuscenes_offsets_give_correct_sets_and_reference_stamp():
    sync = make_sync()
    msgs = [m for k in range(10) for m in frame_messages(k)]
    sets = feed(sync, msgs)
    assert len(sets) == 10
    assert_one_frame_per_set(sets)
    for k, s in enumerate(sets):
        # The set stamp is the reference camera's (cam_front, +15 ms).
        assert s.stamp_ns == T0 + k * PERIOD_NS + 15 * MS
        assert span_ns(s) == 42 * MS


def test_jittered_stamps_no_mixed_sets():
    rng = random.Random(3)
    sync = make_sync()
    msgs = [m for k in range(40) for m in frame_messages(k, jitter_ms=4.0, rng=rng)]
    sets = feed(sync, msgs)
    assert len(sets) == 40
    assert_one_frame_per_set(sets)
    assert all(span_ns(s) <= 60 * MS for s in sets)


def test_slop_too_small_for_the_firing_sequence_emits_nothing_and_names_cameras():
    sync = make_sync(slop_s=0.02)
    sets = feed(sync, [m for k in range(6) for m in frame_messages(k)])
    assert sets == []
    failures = sync.pop_failures()
    assert failures, 'queue overflow of the reference camera must be reported'
    assert 'cam_back_left' in failures[0].missing
    assert 'cam_front' not in failures[0].missing


def test_one_camera_late_sets_still_complete_in_order():
    # cam_back's messages arrive 150 ms after their stamp (two frames late).
    arrivals = []
    for k in range(12):
        for cam, stamp in frame_messages(k):
            delay = 150 * MS if cam == 'cam_back' else 0
            arrivals.append((stamp + delay, cam, stamp))
    arrivals.sort()
    sync = make_sync()
    sets = feed(sync, [(cam, stamp) for _, cam, stamp in arrivals])
    assert len(sets) == 12
    assert_one_frame_per_set(sets)
    stamps = [s.stamp_ns for s in sets]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)


def test_message_older_than_last_set_is_counted_late_and_dropped():
    sync = make_sync()
    feed(sync, frame_messages(0) + frame_messages(1))
    old_cam, old_stamp = frame_messages(0)[2]
    assert sync.add(old_cam, old_stamp - 1 * MS, None, 0) is None
    assert sync.late[old_cam] == 1
    assert sum(sync.late.values()) == 1
    failures = sync.pop_failures()
    assert [f.late for f in failures] == [(old_cam,)]
    assert sync.failed_sets == 0  # a late message is not a failed set


def test_missing_camera_is_named_in_failures_and_waiting_for():
    sync = make_sync()
    msgs = [m for k in range(3) for m in frame_messages(k)]
    sets = feed(sync, [m for m in msgs if m[0] != 'cam_back_right'])
    assert sets == []
    assert sync.waiting_for() == ('cam_back_right',)
    # Missing camera returns: the next full frame is emitted; older reference messages fail.
    sets = feed(sync, frame_messages(3))
    assert len(sets) == 1
    assert sets[0].stamp_ns == T0 + 3 * PERIOD_NS + 15 * MS
    failures = sync.pop_failures()
    assert [f.stamp_ns for f in failures] == [T0 + k * PERIOD_NS + 15 * MS for k in range(3)]
    assert all(f.missing == ('cam_back_right',) for f in failures)
    assert 'cam_back_right' in failures[0].reason()
    assert sync.waiting_for() == ()


def test_silent_reference_camera_is_named():
    sync = make_sync()
    feed(sync, [m for m in frame_messages(0) if m[0] != 'cam_front'])
    assert sync.waiting_for() == ('cam_front',)


def test_out_of_order_arrival_within_and_across_frames():
    rng = random.Random(11)
    msgs = [m for k in range(20) for m in frame_messages(k)]
    # Shuffle within blocks of 8 messages: arrival order differs from stamp order.
    shuffled = []
    for i in range(0, len(msgs), 8):
        block = msgs[i:i + 8]
        rng.shuffle(block)
        shuffled.extend(block)
    sync = make_sync()
    sets = feed(sync, shuffled)
    assert_one_frame_per_set(sets)
    stamps = [s.stamp_ns for s in sets]
    assert stamps == sorted(stamps)
    assert len(set(stamps)) == len(stamps)
    # Shuffling only across neighbouring frames: at most a few sets may be lost to lateness.
    assert len(sets) >= 15


def test_no_set_emitted_twice_even_when_messages_repeat():
    sync = make_sync()
    msgs = frame_messages(0)
    sets = feed(sync, msgs + msgs + msgs)
    assert len(sets) == 1
    assert sum(sync.late.values()) == 2 * len(msgs)


def test_newest_complete_set_wins_when_two_complete_at_once():
    cams = ('a', 'b')
    sync = make_sync(cams, slop_s=0.01)
    # b's frame 0 message is delayed until after a's frames 0 and 1 and b's frame 1.
    assert sync.add('a', T0, 'a0', 0) is None
    assert sync.add('a', T0 + 100 * MS, 'a1', 1) is None
    s = sync.add('b', T0 + 100 * MS, 'b1', 2)
    assert s is not None and s.messages == ('a1', 'b1')
    assert sync.add('b', T0, 'b0', 3) is None
    assert sync.late['b'] == 1
    failed_set, late = sync.pop_failures()
    assert failed_set.stamp_ns == T0 and failed_set.missing == ('b',)
    assert late.late == ('b',) and late.stamp_ns == T0 and late.last_set_ns == T0 + 100 * MS
    assert 'b message' in late.reason() and 'late' in late.reason()


def test_tightest_set_on_equal_reference_stamp():
    sync = make_sync(('a', 'b'), slop_s=0.05)
    sync.add('b', T0 - 40 * MS, 'far', 0)
    sync.add('b', T0 + 5 * MS, 'near', 1)
    s = sync.add('a', T0, 'ref', 2)
    assert s.messages == ('ref', 'near')


def test_reset_allows_time_to_jump_back():
    sync = make_sync()
    feed(sync, frame_messages(5))
    assert sync.last_set_stamp_ns is not None
    sync.reset()
    sets = feed(sync, frame_messages(0))
    assert len(sets) == 1


def test_unknown_camera_and_bad_config():
    sync = make_sync()
    with pytest.raises(KeyError, match='cam_top'):
        sync.add('cam_top', T0, None, 0)
    with pytest.raises(ConfigError, match='duplicated'):
        SyncConfig(cameras=('a', 'a'))
    with pytest.raises(ConfigError, match='slop_s'):
        SyncConfig(cameras=('a',), slop_s=-1.0)
    with pytest.raises(ConfigError, match='queue_size'):
        SyncConfig(cameras=('a',), queue_size=0)



def test_holds_names_queued_messages_only():
    sync = make_sync(('a', 'b'))
    first, late = object(), object()
    assert sync.add('a', T0, first, 0) is None
    assert sync.holds('a', first) and not sync.holds('b', first)
    s = sync.add('b', T0, 'b0', 1)
    assert s is not None and s.messages == (first, 'b0')
    assert not sync.holds('a', first)  # emitted: no longer queued
    assert sync.add('a', T0 - 10 * MS, late, 2) is None  # before the last set: late, dropped
    assert not sync.holds('a', late)
