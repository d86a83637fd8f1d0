"""The node with MapTR models: model.bev_frame, the can_bus inputs, 3 classes (issue 12).

In-process tests use a recording MapTR-like predictor (fast); the slow end-to-end test runs an
imported MapTR-nano checkpoint (the random-weights fixture of ../shared/fixtures/maptr_nano) in
a node process over the sample bag, with the rig from /tf_static and from a calibration file.
"""

import math
import os
import random
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip('insmapper_msgs.msg', reason='insmapper_msgs not built: run setup.sh')
pytest.importorskip('nav_msgs.msg', reason='nav_msgs not built: run setup.sh')

import rclpy  # noqa: E402
from node_harness import CAMS, T0, FakePredictor, Harness  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from insmapper_ros.errors import ConfigError  # noqa: E402
from insmapper_ros.model.bev_frame import default_base_from_bev, pose_transform  # noqa: E402
from insmapper_ros.node.diagnostics import values_of  # noqa: E402
from insmapper_ros.node.errors import NodeStartError  # noqa: E402
from insmapper_ros.node.model_loader import LoadedPredictor  # noqa: E402
from insmapper_ros.node.node import InsMapperNode  # noqa: E402
from insmapper_ros.node.params import NodeParams, bev_frame_pose  # noqa: E402
from msg_conversions.time import make_header  # noqa: E402
from msg_conversions.transform import (  # noqa: E402
    matrix_to_transform_stamped,
    transforms_to_tf_message,
)

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]

LIDAR = pose_transform(0.9, 0.1, 1.8, -88.0)


class MaptrLikePredictor(FakePredictor):
    """A FakePredictor with the MapTR predictor's attributes; records what each call received."""

    def __init__(self, bev_frame='nuscenes_lidar', can_bus=True) -> None:
        super().__init__()
        self.config = SimpleNamespace(bev_frame=bev_frame, num_classes=3)
        self.base_from_bev = default_base_from_bev(bev_frame)
        self.uses_can_bus = can_bus
        self.received: list[tuple[np.ndarray, np.ndarray | None]] = []

    def predict(self, images, intrinsics, base_from_optical, score_threshold, max_elements,
                can_bus=None):
        self.received.append((np.array(self.base_from_bev), can_bus))
        return super().predict(images, intrinsics, base_from_optical, score_threshold,
                               max_elements)[:1]


def inference_values(h):
    with h.lock:
        statuses = [s for d in h.diagnostics for s in d.status if s.name.endswith('inference')]
    return values_of(statuses[-1]) if statuses else {}


def publish_motion(h, stamp_ns, odometry_pub, imu_pub):
    t = h.types
    odo = t.make('nav_msgs/msg/Odometry', header=make_header(t, stamp_ns, 'odom'),
                 child_frame_id='base_link')
    odo.pose.pose.orientation.w, odo.pose.pose.orientation.z = math.cos(0.25), math.sin(0.25)
    odo.twist.twist.linear.x = 4.0
    odometry_pub.publish(odo)
    msg = t.make('sensor_msgs/msg/Imu', header=make_header(t, stamp_ns, 'base_link'))
    msg.linear_acceleration.z, msg.angular_velocity.z = 9.8, 0.2
    imu_pub.publish(msg)


def test_bev_frame_parameter_is_validated_with_a_reason():
    assert bev_frame_pose('') is None and bev_frame_pose('lidar_top') is None
    np.testing.assert_array_equal(bev_frame_pose('0.9, 0.1, 1.8, -88'), LIDAR)
    for bad, words in (('1 2 3', '4 or 6'), ('1 2 3 4 5', '4 or 6'), ('1 2 nan 4', 'finite'),
                       ('lidar top', 'neither a TF frame')):
        with pytest.raises(ConfigError, match=words):
            NodeParams.from_values({'model.bev_frame': bad})
    with pytest.raises(ConfigError, match='can_bus.max_age_s'):
        NodeParams.from_values({'can_bus.max_age_s': 0.0})


def test_bev_frame_from_tf_and_can_bus_from_odometry_and_imu():
    predictor = MaptrLikePredictor()
    with Harness(predictor, {'model.bev_frame': 'lidar_top', 'can_bus.odometry_topic': '/odom',
                             'can_bus.imu_topic': '/imu', 'output.score_threshold': 0.0}) as h:
        odometry_pub = h.peer.create_publisher(h.types.msg('nav_msgs/msg/Odometry'), '/odom', 10)
        imu_pub = h.peer.create_publisher(h.types.msg('sensor_msgs/msg/Imu'), '/imu', 10)
        h.setup_calibration()
        # no base_link <- lidar_top yet: the set is skipped and the fault named
        h.publish_frame(0)
        h.wait_for(lambda: h.node.health().faults.get('fault/bev_frame/lidar_top', 0) >= 1,
                   'bev_frame fault', 60.0)
        assert predictor.calls == 0
        h.wait_for(lambda: inference_values(h).get('can_bus') == 'zeros', 'can_bus zeros', 60.0)
        transforms = [matrix_to_transform_stamped(np.eye(4), 'base_link', f'{c}_optical', T0,
                                                  h.types) for c in CAMS]
        transforms.append(matrix_to_transform_stamped(LIDAR, 'base_link', 'lidar_top', T0,
                                                      h.types))
        h.tf_pub.publish(transforms_to_tf_message(transforms, h.types))
        h.wait_for(lambda: h.node._tf.frames >= {'lidar_top'}, 'lidar_top in /tf_static', 60.0)
        h.wait_for(lambda: h.peer.count_subscribers('/odom') and h.peer.count_subscribers('/imu'),
                   'can_bus subscriptions', 60.0)
        stamp = T0 + 10 * 100_000_000
        publish_motion(h, stamp, odometry_pub, imu_pub)
        h.wait_for(lambda: h.node._odometry is not None and h.node._imu is not None,
                   'odometry and imu', 60.0)
        h.publish_frame(10)
        h.wait_output(stamp, 60.0)
        base_from_bev, bus = predictor.received[-1]
        np.testing.assert_allclose(base_from_bev, LIDAR, atol=1e-9)
        assert bus is not None and bus.shape == (18,)
        np.testing.assert_allclose(bus[3:7], [math.cos(0.25), 0, 0, math.sin(0.25)], atol=1e-6)
        assert bus[13] == pytest.approx(4.0) and bus[9] == pytest.approx(9.8)
        assert bus[12] == pytest.approx(0.2, rel=1e-6)
        assert bus[17] == pytest.approx(math.degrees(0.5), rel=1e-6)
        h.wait_for(lambda: inference_values(h).get('can_bus') == 'odometry+imu',
                   'can_bus odometry+imu on /diagnostics', 60.0)
        assert inference_values(h)['bev_frame'] == 'tf base_link <- lidar_top'
        # a set 0.6 s after the last odometry / IMU (max_age_s 0.5): zeros, and /diagnostics
        # says so
        stamp = T0 + 16 * 100_000_000
        h.publish_frame(16)
        h.wait_output(stamp, 60.0)
        assert not predictor.received[-1][1].any()
        h.wait_for(lambda: inference_values(h).get('can_bus') == 'zeros', 'can_bus zeros',
                   60.0)


def test_bev_frame_numbers_set_the_pose_and_models_without_can_bus_get_none():
    predictor = MaptrLikePredictor(can_bus=False)
    with Harness(predictor, {'model.bev_frame': '0.9 0.1 1.8 -88',
                             'can_bus.odometry_topic': '/odom'}) as h:
        np.testing.assert_array_equal(predictor.base_from_bev, LIDAR)
        assert h.peer.count_publishers('/odom') == 0 and h.node.count_subscribers('/odom') == 0
        h.setup_calibration()
        stamp = h.publish_frame(1)
        h.wait_output(stamp, 60.0)
        assert predictor.received[-1][1] is None
        h.wait_for(lambda: inference_values(h).get('bev_frame') == 'pose 0.9 0.1 1.8 -88',
                   'bev_frame on /diagnostics', 60.0)
        assert 'can_bus' not in inference_values(h)


def test_a_base_link_model_refuses_another_bev_frame():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=random.randint(1, 99))
    predictor = MaptrLikePredictor(bev_frame='base_link')
    try:
        for value in ('lidar_top', '0 0 0 0'):
            with pytest.raises(NodeStartError, match='predicts in base_link'):
                InsMapperNode(predictor_factory=lambda p: LoadedPredictor(predictor, 'fake', 'cpu',
                                                                          0.0),
                              context=context,
                              parameter_overrides=[Parameter('model.bev_frame', value=value)])
    finally:
        rclpy.try_shutdown(context=context)


# -- end to end: an imported MapTR-nano checkpoint over the sample bag -------------------------

SAMPLE_BAG = Path(__file__).resolve().parents[2] / 'bags' / 'sample_nuscenes'
SETS = 4


@pytest.fixture(scope='module')
def maptr_checkpoint(tmp_path_factory):
    from tests.model.maptr_helpers import imported_maptr_nano

    path = tmp_path_factory.mktemp('maptr') / 'maptr_nano.safetensors'
    imported_maptr_nano(path)
    return path


def write_calibration(path: Path) -> Path:
    import yaml

    from insmapper_ros.bags import read_rig

    rig = read_rig(SAMPLE_BAG)
    cameras = {c.name: {'base_from_optical': c.base_from_optical.tolist()} for c in rig.cameras}
    path.write_text(yaml.safe_dump({'frame_id': 'base_link', 'cameras': cameras}))
    return path


def run_node_over_bag(tmp_path: Path, name: str, checkpoint: Path, **params) -> tuple[str, Path]:
    from test_node_processes import start_node, stop, write_params

    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 99)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', OMP_NUM_THREADS='1',
               PYTHONUNBUFFERED='1')
    from insmapper_ros.rig import NUSCENES_CAMERAS

    params_file = write_params(tmp_path / f'{name}.yaml', cameras=list(NUSCENES_CAMERAS),
                               **{'model.checkpoint': str(checkpoint), 'model.threads': 1,
                                  'output.max_elements': 50}, **params)
    node = start_node(env, params_file)
    out_bag = tmp_path / f'{name}_outputs'
    try:
        replay = subprocess.run(
            [sys.executable, '-m', 'insmapper_ros.node.replay', str(SAMPLE_BAG), '--lockstep',
             '--rate', '0', '--max-sets', str(SETS), '--record', str(out_bag), '--no-progress',
             '--timeout-s', '120', '--discovery-timeout-s', '120'],
            env=env, capture_output=True, text=True, timeout=400)
    finally:
        code, log = stop(node)
    assert replay.returncode == 0, replay.stdout + replay.stderr + log
    assert code == 0 and 'Traceback' not in log, log
    return log, out_bag


@pytest.mark.slow
def test_imported_maptr_checkpoint_maps_the_sample_bag_alike_from_tf_and_file(
        maptr_checkpoint, tmp_path):
    from insmapper_ros.bags import iter_messages, read_frames
    from msg_conversions.map_elements import msg_to_elements
    from msg_conversions.time import stamp_to_ns

    set_stamps = [f.set_stamp_ns for f in read_frames(SAMPLE_BAG)][:SETS]
    runs = {}
    # tf + the default BEV frame; file + the same pose given as numbers
    for name, params in (('tf', {}),
                         ('file', {'calibration.source': 'file',
                                   'calibration.file': str(write_calibration(
                                       tmp_path / 'rig.yaml')),
                                   'model.bev_frame': '0.943713 0 1.84023 -90'})):
        log, out_bag = run_node_over_bag(tmp_path, name, maptr_checkpoint, **params)
        assert 'no centerline elements are published' in log, log
        assert 'divider, ped_crossing, boundary' in log, log
        msgs = [m.msg for m in iter_messages(out_bag, ['/insmapper_node/map_elements'])]
        assert [stamp_to_ns(m.header.stamp) for m in msgs] == set_stamps
        assert all(m.header.frame_id == 'base_link' for m in msgs)
        runs[name] = [msg_to_elements(m) for m in msgs]
        diagnostics = [s for m in iter_messages(out_bag, ['/diagnostics'])
                       for s in m.msg.status if s.name.endswith('inference')]
        assert values_of(diagnostics[-1])['can_bus'] == 'zeros'
    for tf_elements, file_elements in zip(runs['tf'], runs['file'], strict=True):
        assert len(tf_elements) == len(file_elements) == 50
        assert all(e.class_name != 'centerline' for e in tf_elements)
        for a, b in zip(tf_elements, file_elements, strict=True):
            assert a.category == b.category and a.score == pytest.approx(b.score, abs=1e-5)
            np.testing.assert_allclose(a.points_m, b.points_m, atol=1e-3)
    # the map is in base_link: MapTR's 30 m x 60 m lidar patch turned to x forward
    points = np.concatenate([e.points_m for e in runs['tf'][0]])
    assert np.abs(points[:, 0] - 0.943713).max() <= 30.0 + 1e-3
    assert np.abs(points[:, 1]).max() <= 15.0 + 1e-3
