"""InsMapperNode in one process over DDS with a fake predictor: outputs, faults, overload."""

import random
import time

import numpy as np
import pytest

pytest.importorskip('insmapper_msgs.msg', reason='insmapper_msgs not built: run setup.sh')
pytest.importorskip('tf2_msgs.msg', reason='tf2_msgs not built: run setup.sh')

from node_harness import (  # noqa: E402
    CAMS,
    OK,
    PERIOD_NS,
    T0,
    WARN,
    FakePredictor,
    Harness,
)

from insmapper_ros.node.diagnostics import values_of  # noqa: E402
from msg_conversions.image import encoded_to_compressed_msg, rgb_to_image_msg  # noqa: E402
from msg_conversions.map_elements import msg_to_elements  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]


def test_every_set_yields_one_output_with_its_stamp_and_markers_agree(harness):
    h = harness
    stamps = []
    for k in range(4):
        stamps.append(h.publish_frame(k))
        h.wait_output(stamps[-1])
    assert h.output_stamps() == stamps
    h.wait_for(lambda: len(h.markers) == 4, 'markers')
    for out, markers in zip(h.outputs, h.markers, strict=True):
        assert out.header.frame_id == 'base_link'
        assert out.processing_time_ms > 0.0
        elements = msg_to_elements(out)
        assert markers.markers[0].action == 3  # DELETEALL first
        strips = markers.markers[1:]
        assert len(strips) == len(elements)
        for element, strip in zip(elements, strips, strict=True):
            assert strip.header.stamp == out.header.stamp
            assert strip.ns == element.class_name
            got = np.array([[p.x, p.y] for p in strip.points])
            np.testing.assert_allclose(got, element.points_m, atol=1e-5)
    h.wait_for(lambda: '4' in h.diagnostics_values('insmapper_node: inference', 'outputs'),
               'diagnostics')


def test_corrupt_jpeg_is_counted_and_output_resumes(harness):
    h = harness
    bad = encoded_to_compressed_msg(b'\xff\xd8\xff garbage', h.types, T0, 'cam_back_optical')
    h.publish_frame(0, replace={'cam_back': bad})
    h.wait_for(lambda: h.fault_count('fault/decode/cam_back') == 1, 'decode fault')
    assert h.output_stamps() == []
    h.wait_for(lambda: any(values_of(s).get('fault/decode/cam_back') == '1'
                           for d in h.diagnostics for s in d.status), 'fault in diagnostics')
    h.wait_for(lambda: any(s.name.endswith('inputs') and s.level == WARN
                           and 'fault/decode/cam_back' in s.message
                           for d in h.diagnostics for s in d.status), 'WARN naming the fault')
    h.assert_resumes(1)
    seen = len(h.diagnostics)
    h.wait_for(lambda: any(s.name.endswith('inputs') and s.level == OK
                           for d in h.diagnostics[seen:] for s in d.status), 'OK again')


def test_wrong_encoding_is_counted_and_output_resumes(harness):
    h = harness
    raw = rgb_to_image_msg(np.zeros((24, 32, 3), np.uint8), h.types, T0, 'cam_front_optical')
    raw.encoding = '32FC1'
    bad = encoded_to_compressed_msg(bytes(raw.data[:100]), h.types, T0, 'cam_front_optical')
    bad.format = 'bayer_rggb8; tiff compressed'
    h.publish_frame(0, replace={'cam_front': bad})
    h.wait_for(lambda: h.fault_count('fault/decode/cam_front') == 1, 'decode fault')
    h.assert_resumes(1)


def test_missing_camera_info_then_recovers(harness):
    h = harness
    h.publish_info('cam_back', k=np.full((3, 3), np.nan))  # invalid replaces the valid one
    h.wait_for(lambda: h.fault_count('fault/camera_info/cam_back') >= 1, 'invalid info')
    h.publish_frame(0)
    h.wait_for(lambda: h.fault_count('fault/camera_info/cam_back') >= 2, 'set skipped')
    assert h.output_stamps() == []
    h.publish_info('cam_back')
    h.wait_for(lambda: h.has_camera_info('cam_back'), 'good info')
    h.assert_resumes(1)


def test_missing_transform_then_recovers():
    with Harness(FakePredictor()) as h:
        h.publish_tf(cameras=('cam_front',))
        h.publish_infos()
        h.publish_frame(0)
        h.wait_for(lambda: h.fault_count('fault/transform/cam_back') == 1, 'transform fault')
        h.publish_tf(cameras=('cam_back',))
        h.wait_for(lambda: 'cam_back_optical' in h.node._tf.frames, 'tf')
        h.assert_resumes(1)


def test_silent_camera_is_named_and_output_resumes(harness):
    h = harness
    for k in range(3):
        h.publish_frame(k, skip=('cam_back',))
    h.wait_for(lambda: h.node.health().waiting_for == ('cam_back',), 'waiting_for cam_back')
    h.wait_for(lambda: 'cam_back' in h.diagnostics_values('insmapper_node: synchronisation',
                                                          'waiting_for'), 'sync diagnostics')
    assert h.output_stamps() == []
    h.assert_resumes(3)
    h.wait_for(lambda: h.node.health().sets_failed == 3, 'failed sets counted')
    assert 'cam_back' in h.node.health().last_failure


def test_mis_sized_image_is_counted_and_output_resumes(harness):
    h = harness
    big = h.image_msg('cam_front', T0, width=40, height=24)
    h.publish_frame(0, replace={'cam_front': big})
    h.wait_for(lambda: h.fault_count('fault/size/cam_front') == 1, 'size fault')
    h.assert_resumes(1)


def test_nan_calibration_is_counted_and_output_resumes(harness):
    h = harness
    h.publish_info('cam_front', k=np.array([[20.0, 0, 16], [0, 20.0, 12], [0, 0, np.inf]]))
    h.wait_for(lambda: h.fault_count('fault/camera_info/cam_front') == 1, 'nan info')
    h.publish_info('cam_front')
    h.wait_for(lambda: h.has_camera_info('cam_front'), 'good info')
    h.assert_resumes(0)


def test_raw_transport_wrong_encoding_then_bgr8():
    with Harness(FakePredictor(), params={'image_transport': 'raw'}) as h:
        h.setup_calibration()

        def raw_frame(k, encoding):
            return {c: rgb_to_image_msg(np.zeros((24, 32, 3), np.uint8), h.types,
                                        T0 + k * PERIOD_NS, f'{c}_optical', encoding)
                    for c in CAMS}

        bad = raw_frame(0, 'bgr8')
        bad['cam_front'].encoding = '16UC1'  # 2 bytes per pixel: neither supported nor sized
        h.publish_frame(0, replace=bad)
        h.wait_for(lambda: h.fault_count('fault/decode/cam_front') == 1, 'encoding fault')
        stamp = h.publish_frame(1, replace=raw_frame(1, 'bgr8'))
        h.wait_output(stamp)


def test_overload_drops_are_counted_and_published_sets_are_newest():
    predictor = FakePredictor(delay_s=0.3)
    with Harness(predictor) as h:
        h.setup_calibration()
        stamps = []
        for k in range(12):  # 50 Hz, far faster than 0.3 s per set
            stamps.append(h.publish_frame(k))
            time.sleep(0.02)
        h.wait_output(stamps[-1], timeout_s=20.0)
        assert h.node._worker.wait_idle(5.0)
        out = h.output_stamps()
        assert out == sorted(out) and len(set(out)) == len(out)
        assert out[-1] == stamps[-1]
        assert len(out) < len(stamps)
        health = h.node.health()
        assert health.sets_dropped > 0
        # Every formed set was either published or replaced by a newer one (latest wins).
        assert health.sets_dropped + len(out) == health.sets_formed
        assert health.outputs == len(out)
        h.wait_for(lambda: any(values_of(st).get('sets_dropped') == str(health.sets_dropped)
                               for d in h.diagnostics for st in d.status), 'drops in diagnostics')


def test_live_parameter_change_and_refusals(harness):
    from rclpy.parameter import Parameter
    h = harness
    ok = h.node.set_parameters([Parameter('output.markers', value=False)])[0]
    assert ok.successful
    refused = h.node.set_parameters([Parameter('output.score_threshold', value=2.0)])[0]
    assert not refused.successful and 'score_threshold' in refused.reason
    refused = h.node.set_parameters([Parameter('model.device', value='cpu')])[0]
    assert not refused.successful and 'read-only' in refused.reason
    stamp = h.publish_frame(0)
    h.wait_output(stamp)
    assert h.markers == []


def test_nan_transform_is_refused_counted_and_named():
    with Harness(FakePredictor()) as h:
        for cam in CAMS:
            h.publish_info(cam)
        h.publish_tf(cameras=('cam_front',))
        h.publish_bad_tf('cam_back', float('nan'))
        h.wait_for(lambda: h.fault_count('fault/tf_static') == 1, 'tf_static fault')
        h.wait_for(lambda: all(h.has_camera_info(c) for c in CAMS), 'info')
        h.publish_frame(0)
        h.wait_for(lambda: h.fault_count('fault/transform/cam_back') == 1, 'transform fault')
        h.publish_tf(cameras=('cam_back',))
        h.wait_for(lambda: 'cam_back_optical' in h.node._tf.frames, 'good tf')
        h.assert_resumes(1)


def test_calibration_from_file_without_tf(tmp_path):
    rig = tmp_path / 'rig.yaml'
    rig.write_text('frame_id: base_link\ncameras:\n'
                   '  cam_front:\n    translation: [1.0, 0.0, 1.5]\n'
                   '    rotation_wxyz: [0.5, -0.5, 0.5, -0.5]\n')
    with Harness(FakePredictor(), params={'calibration.source': 'file',
                                          'calibration.file': str(rig)}) as h:
        assert h.peer.count_subscribers('/tf_static') == 0
        h.publish_infos()
        h.publish_frame(0)
        h.wait_for(lambda: h.fault_count('fault/transform/cam_back') == 1, 'cam_back not in file')
        assert h.fault_count('fault/transform/cam_front') == 0
    rig.write_text(rig.read_text() + '  cam_back:\n    translation: [-1.0, 0.0, 1.5]\n'
                   '    rotation_wxyz: [0.5, -0.5, -0.5, 0.5]\n')
    with Harness(FakePredictor(), params={'calibration.source': 'file',
                                          'calibration.file': str(rig)}) as h:
        h.publish_infos()
        h.assert_resumes(0)


def test_clock_jumping_back_restarts_synchronisation():
    with Harness(FakePredictor(), params={'use_sim_time': True}) as h:
        clock_type = h.types.msg('rosgraph_msgs/msg/Clock')
        clock_pub = h.peer.create_publisher(clock_type, '/clock', 10)
        h.wait_for(lambda: clock_pub.get_subscription_count() > 0, 'clock subscriber')

        def publish_clock(stamp_ns):
            msg = clock_type()
            msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
            clock_pub.publish(msg)

        h.setup_calibration()
        publish_clock(T0 + 5 * PERIOD_NS)
        h.wait_for(lambda: h.node.get_clock().now().nanoseconds == T0 + 5 * PERIOD_NS, 'clock')
        for k in (0, 1):
            h.wait_output(h.publish_frame(k))
        publish_clock(T0)  # the bag starts over
        h.wait_for(lambda: h.fault_count('sync/time_jump') == 1, 'jump noticed')
        again = h.publish_frame(0)
        h.wait_for(lambda: h.output_stamps().count(again) == 2, 'set 0 again after the jump')


def test_parameter_types_are_checked_by_the_validator():
    import rclpy
    from node_harness import LoadedPredictor
    from rclpy.parameter import Parameter

    from insmapper_ros.node.errors import NodeStartError
    from insmapper_ros.node.node import InsMapperNode

    with Harness(FakePredictor(),
                 params={'output.score_threshold': 0, 'diagnostics.period_s': 1}) as h:
        assert h.node._params.output_score_threshold == 0.0
        refused = h.node.set_parameters([Parameter('output.max_elements', value='ten')])[0]
        assert not refused.successful and 'output.max_elements must be int' in refused.reason
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=random.randint(1, 99))
    try:
        with pytest.raises(NodeStartError, match='output.max_elements'):
            InsMapperNode(predictor_factory=lambda p: LoadedPredictor(FakePredictor(), 'f', 'cpu',
                                                                      0.0),
                          context=context,
                          parameter_overrides=[Parameter('output.max_elements', value='ten')])
    finally:
        rclpy.try_shutdown(context=context)
