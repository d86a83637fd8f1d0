"""Training, evaluation, replay and the node form the same camera sets, in the same order.

``read_frames`` (training, evaluation) drives the node's :class:`Synchronizer`; these tests
check it from outside: the sets ``insmapper replay`` forms (its loop, :func:`replay_sets`, fed
the bag's raw bytes in log order exactly as ``node/replay.py`` does) equal the sets
``read_frames`` yields, with the same stamps, on both sample bags and on a jittered bag with
dropped images; and the default camera order of the replay, ``read_rig`` and ``read_frames``
is one order.
"""

from pathlib import Path

import numpy as np
import pytest

from insmapper_ros.bags import BagWriter, bag_topics, iter_serialized, read_frames, read_rig
from insmapper_ros.online.sync import DEFAULT_SLOP_S, SyncConfig, Synchronizer
from insmapper_ros.rig import AV2_RING_CAMERAS, NUSCENES_CAMERAS, default_camera_order
from insmapper_ros.topics import image_cameras, image_topic
from msg_conversions.image import rgb_to_compressed_msg
from msg_conversions.time import stamp_to_ns
from msg_conversions.types import rosbags_types

BAGS = Path(__file__).resolve().parents[2] / 'bags'
SAMPLES = {'sample_nuscenes': NUSCENES_CAMERAS, 'sample_av2': AV2_RING_CAMERAS}


def replay_cameras(bag: Path) -> tuple[str, ...]:
    """The cameras ``insmapper replay`` synchronises when none are given (node/replay.py)."""
    return default_camera_order(image_cameras(bag_topics(bag)).values())


def replay_sets(bag: Path, cameras: tuple[str, ...]) -> list[tuple[int, dict[str, int]]]:
    """(set stamp, camera -> image stamp) of each set the replay's synchroniser forms."""
    cams_by_topic = image_cameras(bag_topics(bag))
    sync = Synchronizer(SyncConfig(cameras, DEFAULT_SLOP_S))
    typestore = rosbags_types().typestore
    out = []
    for topic, msgtype, log_time, raw in iter_serialized(bag):
        camera = cams_by_topic.get(topic)
        if camera not in cameras:
            continue
        stamp = stamp_to_ns(typestore.deserialize_cdr(raw, msgtype).header.stamp)
        synced = sync.add(camera, stamp, None, log_time)
        if synced is not None:
            out.append((synced.stamp_ns, dict(zip(synced.cameras, synced.stamps_ns,
                                                  strict=True))))
    return out


def reader_sets(bag: Path, cameras=None) -> list[tuple[int, dict[str, int]]]:
    return [(f.set_stamp_ns, f.image_stamps_ns) for f in read_frames(bag, cameras)]


@pytest.mark.parametrize('name', sorted(SAMPLES))
def test_sample_bag_sets_and_stamps_agree_with_the_replay(name):
    bag = BAGS / name
    cameras = replay_cameras(bag)
    replayed = replay_sets(bag, cameras)
    read = list(read_frames(bag))
    assert len(replayed) == len(read) == {'sample_nuscenes': 40, 'sample_av2': 32}[name]
    assert [(f.set_stamp_ns, f.image_stamps_ns) for f in read] == replayed
    # The set stamp is the reference (first) camera's image stamp; training keeps the GT's.
    assert all(f.set_stamp_ns == f.image_stamps_ns[cameras[0]] for f in read)
    assert all(f.ground_truth is not None for f in read)
    assert all(f.stamp_ns <= f.set_stamp_ns for f in read)


@pytest.mark.parametrize('name', sorted(SAMPLES))
def test_sample_bag_camera_order_is_one_order(name):
    bag = BAGS / name
    assert replay_cameras(bag) == read_rig(bag).camera_names == SAMPLES[name]
    first = next(iter(read_frames(bag)))
    assert tuple(first.images) == tuple(first.image_stamps_ns) == SAMPLES[name]


def _jittered_bag(path: Path, seed: int) -> None:
    """Three cameras at 10 Hz with +-25 ms jitter, 15 % dropped images, shuffled log order."""
    rng = np.random.default_rng(seed)
    types = rosbags_types()
    jpeg_rgb = np.zeros((4, 6, 3), np.uint8)
    t0 = 1_700_000_000_000_000_000
    events = []
    for k in range(60):
        for cam in ('a', 'b', 'c'):
            if rng.random() < 0.15:
                continue
            stamp = t0 + k * 100_000_000 + int(rng.integers(-25_000_000, 25_000_000))
            # Log (arrival) time: up to 30 ms after the stamp, so the log order is not the
            # stamp order across cameras.
            events.append((stamp + int(rng.integers(0, 30_000_000)), cam, stamp))
    with BagWriter(path) as writer:
        for cam in ('a', 'b', 'c'):
            writer.add_topic(image_topic(cam), 'sensor_msgs/msg/CompressedImage', 'sensor')
        for log_time, cam, stamp in sorted(events):
            writer.write(image_topic(cam), log_time,
                         rgb_to_compressed_msg(jpeg_rgb, types, stamp, f'{cam}_optical'))


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_jittered_bag_with_drops_forms_the_replay_sets(tmp_path, seed):
    bag = tmp_path / 'bag'
    _jittered_bag(bag, seed)
    for cameras in (('a', 'b', 'c'), ('c', 'a', 'b')):
        replayed = replay_sets(bag, cameras)
        assert len(replayed) > 20  # most cycles still form a set
        assert reader_sets(bag, cameras) == replayed


def test_the_tightest_set_and_the_reference_stamp_win(tmp_path):
    """The node's rule, where "newest image per camera, earliest stamp" would differ."""
    types = rosbags_types()
    rgb = np.zeros((4, 6, 3), np.uint8)
    t0 = 1_700_000_000_000_000_000
    ms = 1_000_000
    with BagWriter(tmp_path / 'bag') as writer:
        for cam in ('a', 'b'):
            writer.add_topic(image_topic(cam), 'sensor_msgs/msg/CompressedImage', 'sensor')
        # Log order b@0, b@50, a@10: the newest b (50 ms) is within slop of a, but b@0 is closer.
        for log, cam, stamp in [(1, 'b', 0), (2, 'b', 50), (3, 'a', 10)]:
            writer.write(image_topic(cam), t0 + log * ms,
                         rgb_to_compressed_msg(rgb, types, t0 + stamp * ms, f'{cam}_optical'))
    (frame,) = read_frames(tmp_path / 'bag', cameras=('a', 'b'))
    assert frame.image_stamps_ns == {'a': t0 + 10 * ms, 'b': t0}
    assert frame.set_stamp_ns == frame.stamp_ns == t0 + 10 * ms  # the reference camera's
