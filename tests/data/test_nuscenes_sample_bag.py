"""The sample bag: deterministic generation and the committed bag's documented layout."""

from pathlib import Path

import pytest
from rosbags.interfaces import QosDurability, QosReliability

from insmapper_ros.bags import bag_topics, read_frames, read_rig
from insmapper_ros.convert.make_sample import SAMPLE_BAG_NAME, make_sample
from insmapper_ros.rig import NUSCENES_CAMERAS

SAMPLE_BAG = Path(__file__).resolve().parents[2] / 'bags' / SAMPLE_BAG_NAME


def _files(bag: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(bag.iterdir())}


def test_generation_is_deterministic(tmp_path):
    kwargs = dict(seed=5, num_samples=3, width=96, height=54, quality=80, kind='straight')
    first = make_sample(tmp_path / 'a' / 'bag', tmp_path / 'ds_a', **kwargs)
    make_sample(tmp_path / 'b' / 'bag', tmp_path / 'ds_b', **kwargs)
    assert first.images == 18 and not first.skipped
    a, b = _files(tmp_path / 'a' / 'bag'), _files(tmp_path / 'b' / 'bag')
    assert set(a) == {'metadata.yaml', 'bag.mcap'}
    assert a == b
    other = make_sample(tmp_path / 'c' / 'bag', tmp_path / 'ds_c', **{**kwargs, 'seed': 6})
    assert other.images == 18 and _files(tmp_path / 'c' / 'bag') != a


def test_committed_sample_bag_has_the_documented_layout():
    assert sum(p.stat().st_size for p in SAMPLE_BAG.iterdir()) <= 25e6
    topics = bag_topics(SAMPLE_BAG)
    for cam in NUSCENES_CAMERAS:
        for topic in (f'/cameras/{cam}/image_rect/compressed', f'/cameras/{cam}/camera_info'):
            assert topics[topic].count == 40
            assert topics[topic].qos[0].reliability == QosReliability.BEST_EFFORT
    assert topics['/tf_static'].count == 1
    assert topics['/tf_static'].qos[0].durability == QosDurability.TRANSIENT_LOCAL
    assert topics['/ground_truth/map_elements'].count == 40
    rig = read_rig(SAMPLE_BAG)
    assert rig.camera_names == NUSCENES_CAMERAS
    assert {(c.width, c.height) for c in rig.cameras} == {(800, 450)}
    frames = list(read_frames(SAMPLE_BAG))
    assert len(frames) == 40 and all(f.ground_truth for f in frames)
    stamps = [f.stamp_ns for f in frames]
    assert [b - a for a, b in zip(stamps, stamps[1:], strict=False)] == [500_000_000] * 39


@pytest.mark.slow
def test_committed_sample_bag_regenerates_bit_for_bit(tmp_path):
    out = tmp_path / SAMPLE_BAG_NAME  # the .mcap file is named after the folder
    make_sample(out, tmp_path / 'dataset')
    assert _files(out) == _files(SAMPLE_BAG)
