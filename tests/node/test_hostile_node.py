"""Hostile input to InsMapperNode over DDS (issue 14 items 1, 2, 3, 7, 8), in one process with
a fake predictor: each case checks the fault is counted under the camera's name and output resumes.
"""

import resource
import sys

import numpy as np
import pytest

pytest.importorskip('insmapper_msgs.msg', reason='insmapper_msgs not built: run setup.sh')
pytest.importorskip('tf2_msgs.msg', reason='tf2_msgs not built: run setup.sh')

from node_harness import CAMS, PERIOD_NS, T0, WARN, FakePredictor, Harness  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import (  # noqa: E402
    QoSProfile,
    ReliabilityPolicy,
)

from msg_conversions.image import encode_rgb, encoded_to_compressed_msg  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]
S = 1_000_000_000
GIB = 1 << 30


@pytest.fixture
def harness_params():
    # Reliable input (the harness publishes reliable), so exact fault counts cannot be thinned
    # by a lost sample; tests/node/test_node_faults.py covers the default sensor-data QoS.
    return {'input.qos': 'reliable'}


def jpeg_bomb(h, camera, stamp_ns, width=30000, height=30000):
    """A valid 32x24 JPEG whose frame header claims ``width`` x ``height``."""
    data = bytearray(encode_rgb(np.zeros((24, 32, 3), np.uint8)))
    sof = data.index(b'\xff\xc0')
    data[sof + 5:sof + 9] = height.to_bytes(2, 'big') + width.to_bytes(2, 'big')
    return encoded_to_compressed_msg(bytes(data), h.types, stamp_ns, f'{camera}_optical')


def peak_rss_bytes():
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak if sys.platform == 'darwin' else peak * 1024


def test_jpeg_bombs_are_size_faults_memory_stays_bounded_and_output_resumes(harness):
    h = harness
    peak_before = peak_rss_bytes()
    for k in range(4):  # the campaign's four bombs; each would decode to 2.7 GB
        stamp = T0 + k * PERIOD_NS
        h.publish_frame(k, replace={'cam_back': jpeg_bomb(h, 'cam_back', stamp)})
    h.wait_for(lambda: h.fault_count('fault/size/cam_back') >= 1, 'size fault')
    h.wait_output(h.publish_frame(4), timeout_s=30.0)
    assert peak_rss_bytes() - peak_before < 1.5 * GIB
    assert h.fault_count('fault/decode/cam_back') == 0
    h.wait_for(lambda: any(v not in (None, '0') for v in
                           h.diagnostics_values('inputs', 'fault/size/cam_back')),
               'size fault on /diagnostics')


def test_camera_info_claiming_a_bomb_size_is_refused(harness):
    h = harness
    h.publish_info('cam_back', width=30000, height=30000,
                   k=np.array([[20000.0, 0, 15000], [0, 20000.0, 15000], [0, 0, 1]]))
    h.wait_for(lambda: h.fault_count('fault/camera_info/cam_back') == 1, 'camera_info fault')
    h.publish_info('cam_back')
    h.wait_for(lambda: h.has_camera_info('cam_back'), 'good info')
    h.wait_output(h.publish_frame(0))


def test_future_stamps_are_dropped_counted_and_output_resumes(harness):
    h = harness
    h.wait_output(h.publish_frame(0))
    for i in range(4):  # the campaign: four cam_back images stamped 100 s ahead
        h.image_pubs['cam_back'].publish(
            h.image_msg('cam_back', T0 + 100 * S + i * PERIOD_NS))
    h.wait_for(lambda: h.fault_count('fault/stamp/cam_back') == 4, 'future stamps counted')
    reason = h.node.health().last_failure
    assert reason.startswith('cam_back message') and 'leads the other cameras' in reason
    for k in (1, 2):
        h.wait_output(h.publish_frame(k))
    assert h.fault_count('fault/stamp/cam_front') == 0
    h.wait_for(lambda: '4' in h.diagnostics_values('inputs', 'fault/stamp/cam_back'),
               'future stamps on /diagnostics')


def test_zero_stamp_is_a_bad_stamp_of_cam_back_not_waiting_for_cam_front(harness):
    h = harness
    h.wait_output(h.publish_frame(0))
    h.image_pubs['cam_front'].publish(h.image_msg('cam_front', T0 + PERIOD_NS))
    h.image_pubs['cam_back'].publish(h.image_msg('cam_back', 0))
    h.wait_for(lambda: h.fault_count('fault/stamp/cam_back') == 1, 'bad stamp counted')
    # Not "waiting for cam_front": its image is kept, cam_back's is the one missing.
    h.wait_for(lambda: h.node.health().waiting_for == ('cam_back',), 'waiting for cam_back')
    health = h.node.health()
    assert 'cam_back' in health.last_failure and 'bad stamp 0' in health.last_failure
    assert health.faults.get('sync/time_jump', 0) == 0
    h.image_pubs['cam_back'].publish(h.image_msg('cam_back', T0 + PERIOD_NS))
    h.wait_output(T0 + PERIOD_NS)


@pytest.mark.parametrize('k, value, fragment', [
    (np.array([[20.0, 0, 1e308], [0, 20.0, 12], [0, 0, 1]]), 'cx', 'principal point'),
    (np.array([[1e-300, 0, 16], [0, 20.0, 12], [0, 0, 1]]), 'fx', 'focal lengths'),
    (np.array([[20.0, 0, 16], [0, 20.0, 12], [0, 0, 0]]), 'k[8]', 'last row'),
])
def test_absurd_camera_info_is_refused_naming_the_camera(harness, k, value, fragment):
    h = harness
    h.publish_info('cam_back', k=k)
    h.wait_for(lambda: h.fault_count('fault/camera_info/cam_back') == 1, f'{value} refused')
    assert not h.has_camera_info('cam_back')
    h.publish_frame(0)
    h.wait_for(lambda: h.fault_count('fault/camera_info/cam_back') == 2, 'set skipped')
    reason = h.node._assembler._intrinsics['cam_back']
    assert fragment in reason
    assert h.fault_count('fault/inference') == 0  # refused before the model, never "camera 1"
    h.publish_info('cam_back')
    h.wait_for(lambda: h.has_camera_info('cam_back'), 'good info')
    h.wait_output(h.publish_frame(1))


def test_absurd_tf_static_translation_is_refused():
    with Harness(FakePredictor()) as h:
        for cam in CAMS:
            h.publish_info(cam)
        h.publish_tf(cameras=('cam_front',))
        h.publish_bad_tf('cam_back', 1e300)
        h.wait_for(lambda: h.fault_count('fault/tf_static') == 1, 'tf_static fault')
        assert 'cam_back_optical' not in h.node._tf.frames
        h.wait_for(lambda: all(h.has_camera_info(c) for c in CAMS), 'info')
        h.publish_frame(0)
        h.wait_for(lambda: h.fault_count('fault/transform/cam_back') == 1, 'transform fault')
        h.publish_tf(cameras=('cam_back',))
        h.wait_for(lambda: 'cam_back_optical' in h.node._tf.frames, 'good tf')
        h.wait_output(h.publish_frame(1))


def subscription_reliability(h, topic):
    infos = [i for i in h.peer.get_subscriptions_info_by_topic(topic)
             if i.node_name == 'insmapper_node']
    return [i.qos_profile.reliability for i in infos]


def test_input_qos_default_sensor_data_and_reliable_option():
    topic = f'/cameras/{CAMS[0]}/image_rect/compressed'
    with Harness(FakePredictor()) as h:
        h.wait_for(lambda: subscription_reliability(h, topic), 'subscription info')
        assert subscription_reliability(h, topic) == [ReliabilityPolicy.BEST_EFFORT]
    with Harness(FakePredictor(), params={'input.qos': 'reliable'}) as h:
        h.wait_for(lambda: subscription_reliability(h, topic), 'subscription info')
        assert subscription_reliability(h, topic) == [ReliabilityPolicy.RELIABLE]
        h.setup_calibration()
        stamps = []
        for k in range(5):  # each set waits for its output: reliable loses none
            stamps.append(h.publish_frame(k))
            h.wait_output(stamps[-1])
        assert h.output_stamps() == stamps
        # A best-effort publisher cannot serve a reliable subscription: counted and named.
        best_effort = h.peer.create_publisher(
            h.types.msg('sensor_msgs/msg/CompressedImage'), topic,
            QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
        h.wait_for(lambda: h.fault_count(f'fault/qos/{CAMS[0]}') >= 1, 'incompatible QoS')
        h.peer.destroy_publisher(best_effort)


def test_two_nodes_with_the_same_name_warn(harness):
    h = harness
    h.wait_for(lambda: '1' in h.diagnostics_values('inference', 'same_name_nodes'),
               'one node')
    twin = Node('insmapper_node', context=h.context)
    try:
        h.wait_for(lambda: h.node.health().same_name_nodes == 2, 'twin noticed', 30.0)
        h.wait_for(lambda: any(s.name.endswith('inference') and s.level == WARN
                               and 'share this name' in s.message
                               for d in list(h.diagnostics) for s in d.status),
                   'WARN on /diagnostics')
    finally:
        twin.destroy_node()
    h.wait_for(lambda: h.node.health().same_name_nodes == 1, 'twin gone', 30.0)


def test_reliable_input_receives_every_large_raw_image():
    # Issue 14 item 3: 1 MB rgb8 images travel as many DDS fragments; with input.qos reliable
    # none is lost (best effort received 16 of 60 in the fault campaign).
    from msg_conversions.image import rgb_to_image_msg

    width, height, frames = 640, 544, 6
    with Harness(FakePredictor(), params={'image_transport': 'raw', 'input.qos': 'reliable'}) as h:
        h.publish_tf()
        h.publish_infos(width, height)
        rgb = np.random.default_rng(0).integers(0, 255, (height, width, 3), dtype=np.uint8)
        stamps = []
        for k in range(frames):  # published back to back, without waiting for outputs
            stamp = T0 + k * PERIOD_NS
            stamps.append(stamp)
            h.publish_frame(k, replace={c: rgb_to_image_msg(rgb, h.types, stamp, f'{c}_optical')
                                        for c in CAMS})
        h.wait_for(lambda: h.node._sync.received == {c: frames for c in CAMS},
                   'every image received', timeout_s=60.0)
        h.wait_output(stamps[-1], timeout_s=30.0)
        assert h.node.health().sets_formed == frames
