"""AV2 -> bag on a log in AV2's real layout (map, poses, calibration; synthetic JPEGs).

The log is the real one in ``../shared/data/av2`` when present, else the stand-in that
:mod:`av2_fixture` makes from the repository's own data, so these tests run on a clone too.
"""

import contextlib
import io
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from av2_fixture import write_av2_log

from insmapper_ros.bags import (
    bag_topics,
    iter_messages,
    iter_serialized,
    read_ground_truth,
    read_rig,
)
from insmapper_ros.convert.convert_av2 import main, sample_stamps, scaled_rig
from insmapper_ros.data.av2 import load_av2_map, load_av2_poses, load_av2_rig
from insmapper_ros.data.ground_truth import GroundTruthBuilder
from insmapper_ros.data.nuscenes_writer import interpolate_pose
from insmapper_ros.rig import AV2_RING_CAMERAS
from msg_conversions.time import stamp_to_ns
from msg_conversions.transform import transform_to_matrix

AV2_DATA = Path(__file__).resolve().parents[3] / 'shared' / 'data' / 'av2'
SENSOR_LOG = AV2_DATA / '7fab2350-7eaf-3b7e-a39d-6937a4c1bede'
SCENARIO_LOG = AV2_DATA / '0a1e6f0a-1817-4a98-b02e-db8c9327d151'
needs_av2 = pytest.mark.skipif(not SENSOR_LOG.is_dir(),
                               reason=f'AV2 test logs not found at {AV2_DATA}')


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope='module')
def source_log(tmp_path_factory) -> Path:
    """The real AV2 sensor log (no images), or the repository-made stand-in."""
    if SENSOR_LOG.is_dir():
        return SENSOR_LOG
    return write_av2_log(tmp_path_factory.mktemp('av2_source'))


def make_sensor_log(root: Path, source: Path, seconds: float = 1.6) -> Path:
    """``source``'s map, poses and calibration plus 20 Hz ring-camera JPEGs (tiny)."""
    log = root / source.name
    for part in ('map', 'calibration'):
        shutil.copytree(source / part, log / part)
    shutil.copy(source / 'city_SE3_egovehicle.feather', log)
    t0 = load_av2_poses(log / 'city_SE3_egovehicle.feather')[0].stamp_ns + 1_000_000_000
    rng = np.random.default_rng(0)
    for c, cam in enumerate(AV2_RING_CAMERAS):
        folder = log / 'sensors' / 'cameras' / cam
        folder.mkdir(parents=True)
        for k in range(int(seconds * 20)):
            stamp = t0 + k * 50_000_000 + c * 1_000_000  # cameras a few ms apart
            ok, buf = cv2.imencode('.jpg', rng.integers(0, 256, (12, 16, 3), dtype=np.uint8))
            (folder / f'{stamp}.jpg').write_bytes(buf.tobytes())
    return log


@pytest.fixture(scope='module')
def converted(tmp_path_factory, source_log):
    root = tmp_path_factory.mktemp('av2')
    log = make_sensor_log(root, source_log)
    code, out, err = _run([str(log), '--out', str(root / 'bags'), '--quiet'])
    assert code == 0, err
    return log, root / 'bags' / log.name, out


def test_layout_stamps_bytes_and_poses(converted):
    log, bag, out = converted
    assert ' 0 skipped,' in out
    topics = bag_topics(bag)
    for cam in AV2_RING_CAMERAS:
        assert topics[f'/cameras/{cam}/image_rect/compressed'].count == 4  # 1.6 s at 2 Hz
        assert topics[f'/cameras/{cam}/camera_info'].count == 4
    poses = tuple(load_av2_poses(log / 'city_SE3_egovehicle.feather'))
    images = 0
    for m in iter_messages(bag):
        if m.topic == '/tf':
            (t,) = m.msg.transforms
            np.testing.assert_allclose(transform_to_matrix(t),
                                       interpolate_pose(poses, m.log_time_ns), atol=1e-9)
        elif m.topic.endswith('/compressed'):
            cam = m.topic.split('/')[2]
            assert stamp_to_ns(m.msg.header.stamp) == m.log_time_ns
            assert m.msg.header.frame_id == f'{cam}_optical'
            source = log / 'sensors' / 'cameras' / cam / f'{m.log_time_ns}.jpg'
            assert bytes(m.msg.data) == source.read_bytes()
            images += 1
    assert images == 4 * 7


def test_tf_static_composes_to_calibration_and_ground_truth_round_trips(converted):
    log, bag, _ = converted
    rig = read_rig(bag)
    assert rig.camera_names == AV2_RING_CAMERAS
    calib = load_av2_rig(log / 'calibration')
    for a, b in zip(rig.cameras, calib.cameras, strict=True):
        np.testing.assert_allclose(a.base_from_optical, b.base_from_optical, atol=1e-12)
        np.testing.assert_allclose(a.intrinsics, b.intrinsics)
    poses = tuple(load_av2_poses(log / 'city_SE3_egovehicle.feather'))
    builder = GroundTruthBuilder(load_av2_map(next((log / 'map').glob('log_map_archive_*'))))
    gt = read_ground_truth(bag)
    assert len(gt) == 4
    for stamp, elements in gt.items():
        want = builder.build(interpolate_pose(poses, stamp), n_points=None)
        assert len(elements) == len(want) > 0
        for a, b in zip(elements, want, strict=True):
            assert a.category == b.category
            np.testing.assert_allclose(a.points_m, b.points_m, atol=1e-6)


def test_all_images_missing_and_corrupt(tmp_path, source_log):
    log = make_sensor_log(tmp_path, source_log, seconds=1.1)
    code, _, _ = _run([str(log), '--out', str(tmp_path / 'all'), '--all-images', '--quiet'])
    assert code == 0
    topics = bag_topics(tmp_path / 'all' / log.name)
    # All 22 images (0 .. 1.05 s) lie within --max-offset of the samples at 0, 0.5, 1.0 s.
    assert topics['/cameras/ring_front_center/image_rect/compressed'].count == 22
    side = sorted((log / 'sensors' / 'cameras' / 'ring_side_left').glob('*.jpg'))
    for p in side[8:14]:  # no ring_side_left image near the 0.5 s sample
        p.unlink()
    rear = sorted((log / 'sensors' / 'cameras' / 'ring_rear_left').glob('*.jpg'))[0]
    rear.write_bytes(b'\xff\xd8 not really a jpeg')
    code, out, _ = _run([str(log), '--out', str(tmp_path / 'b'), '--quiet'])
    assert code == 0 and ' 2 skipped,' in out
    assert 'ring_side_left: no image within' in out and rear.name in out
    topics = bag_topics(tmp_path / 'b' / log.name)
    assert topics['/cameras/ring_side_left/image_rect/compressed'].count == 2
    assert topics['/cameras/ring_rear_left/image_rect/compressed'].count == 2
    code, _, err = _run([str(log), '--out', str(tmp_path / 'c'), '--quiet', '--strict'])
    assert code == 1 and 'ring_side_left' in err


def test_bad_inputs(tmp_path, source_log):
    code, _, err = _run([str(tmp_path / 'nope'), '--out', str(tmp_path / 'o')])
    assert code == 1 and 'not found' in err
    code, _, err = _run([str(source_log), '--out', str(tmp_path / 'o')])
    assert code == 1 and 'sensors/cameras' in err and '--render' in err
    log = make_sensor_log(tmp_path, source_log, seconds=0.2)
    shutil.rmtree(log / 'calibration')
    code, _, err = _run([str(log), '--out', str(tmp_path / 'o')])
    assert code == 1 and 'has no calibration' in err
    with pytest.raises(SystemExit) as exc, contextlib.redirect_stdout(io.StringIO()):
        main(['--help'])
    assert exc.value.code == 0


@pytest.mark.skipif(not SCENARIO_LOG.is_dir(), reason=f'AV2 scenario log not found at {AV2_DATA}')
def test_render_mode_for_a_log_without_images(tmp_path):
    code, out, err = _run([str(SCENARIO_LOG), '--render', '--scale', '0.05',
                           '--max-samples', '2', '--out', str(tmp_path), '--quiet'])
    assert code == 0, err
    bag = tmp_path / SCENARIO_LOG.name
    rig = read_rig(bag)
    assert rig.camera_names == AV2_RING_CAMERAS
    assert rig.camera('ring_front_center').width == round(1550 * 0.05)
    topics = bag_topics(bag)
    assert topics['/ground_truth/map_elements'].count == 2
    assert all(topics[f'/cameras/{c}/image_rect/compressed'].count == 2
               for c in AV2_RING_CAMERAS)


def test_sample_stamps_pick_the_nearest_without_repeats():
    stamps = np.arange(0, 2_000_000_000, 50_000_000, dtype=np.int64) + 3
    assert sample_stamps(stamps, 0.5) == [3, 500_000_003, 1_000_000_003, 1_500_000_003]
    assert sample_stamps(np.array([0, 10], dtype=np.int64), 0.5) == [0]


def test_scaled_rig_keeps_field_of_view_and_extrinsics():
    from insmapper_ros.data.builtin_rigs import av2_ring_rig

    rig = av2_ring_rig()
    half = scaled_rig(rig, 0.5)
    for a, b in zip(rig.cameras, half.cameras, strict=True):
        assert (b.width, b.height) == (round(a.width / 2), round(a.height / 2))
        fov = 2 * np.arctan(a.width / 2 / a.intrinsics[0, 0])
        np.testing.assert_allclose(2 * np.arctan(b.width / 2 / b.intrinsics[0, 0]), fov,
                                   rtol=1e-3)
        np.testing.assert_array_equal(a.base_from_optical, b.base_from_optical)


SAMPLE_AV2 = Path(__file__).resolve().parents[2] / 'bags' / 'sample_av2'
SAMPLE_AV2_ARGS = [str(SENSOR_LOG), '--render', '--scale', '0.25', '--quality', '85',
                   '--bag-name', 'sample_av2', '--quiet']


def test_committed_av2_sample_bag_has_the_documented_layout():
    topics = bag_topics(SAMPLE_AV2)
    assert sum(p.stat().st_size for p in SAMPLE_AV2.iterdir()) <= 10e6
    for cam in AV2_RING_CAMERAS:
        assert topics[f'/cameras/{cam}/image_rect/compressed'].count == 32
    assert topics['/ground_truth/map_elements'].count == 32
    rig = read_rig(SAMPLE_AV2)
    assert rig.camera_names == AV2_RING_CAMERAS
    assert (rig.camera('ring_front_center').width, rig.camera('ring_front_center').height) == (
        388, 512)


def test_av2_render_mode_is_deterministic(tmp_path, source_log):
    """Two runs write the same messages (topic, type, log time, CDR bytes), bytes and metadata.

    A finished (atomic) BagWriter cuts chunks only when they fill, never on a wall-clock timer,
    so the same messages give the same bytes; the committed sample bags' byte-for-byte checks
    are the slow regeneration tests.
    """
    args = [str(source_log), '--render', '--scale', '0.05', '--max-samples', '2', '--quiet',
            '--bag-name', 'bag']
    assert _run([*args, '--out', str(tmp_path / 'a')])[0] == 0
    assert _run([*args, '--out', str(tmp_path / 'b')])[0] == 0
    a, b = (list(iter_serialized(tmp_path / run / 'bag')) for run in 'ab')
    assert sum(topic.endswith('/compressed') for topic, *_ in a) == 2 * 7  # 2 samples
    assert a == b
    assert (tmp_path / 'a' / 'bag' / 'bag.mcap').read_bytes() == (
        tmp_path / 'b' / 'bag' / 'bag.mcap').read_bytes()
    assert (tmp_path / 'a' / 'bag' / 'metadata.yaml').read_text().replace('/a/', '/b/') == (
        tmp_path / 'b' / 'bag' / 'metadata.yaml').read_text().replace('/a/', '/b/')


@pytest.mark.slow
@needs_av2
def test_committed_av2_sample_bag_regenerates_bit_for_bit(tmp_path):
    assert _run([*SAMPLE_AV2_ARGS, '--out', str(tmp_path)])[0] == 0
    for name in ('metadata.yaml', 'sample_av2.mcap'):
        assert (tmp_path / 'sample_av2' / name).read_bytes() == (SAMPLE_AV2 / name).read_bytes()
