import pytest
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from insmapper_ros.bags import QOS_PROFILES
from insmapper_ros.node.replay import ReplaySummary, image_cameras, qos_from_bag

pytestmark = pytest.mark.ros


def test_recorded_qos_is_honoured():
    latched = qos_from_bag((QOS_PROFILES['latched'],))
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert latched.reliability == ReliabilityPolicy.RELIABLE
    assert latched.depth == 1
    sensor = qos_from_bag((QOS_PROFILES['sensor'],))
    assert sensor.reliability == ReliabilityPolicy.BEST_EFFORT
    assert sensor.durability == DurabilityPolicy.VOLATILE
    default = qos_from_bag(())
    assert default.reliability == ReliabilityPolicy.RELIABLE


def test_image_topics_map_to_cameras():
    topics = ['/cameras/cam_front/image_rect/compressed', '/cameras/cam_back/image_rect',
              '/cameras/cam_front/camera_info', '/tf_static', '/ground_truth/map_elements']
    assert image_cameras(topics) == {'/cameras/cam_front/image_rect/compressed': 'cam_front',
                                     '/cameras/cam_back/image_rect': 'cam_back'}


def test_summary_lines():
    s = ReplaySummary(messages=10, sets=4, outputs=4, missing_outputs=0, node_dropped='0',
                      recorded={'/diagnostics': 3})
    text = '\n'.join(s.lines())
    assert '4 synchronised sets' in text and 'missing 0' in text and '/diagnostics' in text
