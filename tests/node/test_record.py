import os
import random
import threading
import time

import numpy as np
import pytest

pytest.importorskip('insmapper_msgs.msg', reason='insmapper_msgs not built: run setup.sh')

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from insmapper_ros.bags import bag_topics, iter_messages  # noqa: E402
from insmapper_ros.errors import DataError  # noqa: E402
from insmapper_ros.map_element import MapElement  # noqa: E402
from insmapper_ros.node.record import Recorder, output_topics  # noqa: E402
from msg_conversions.map_elements import elements_to_msg, msg_to_elements  # noqa: E402
from msg_conversions.types import rclpy_types  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]


def test_recorder_writes_outputs_unchanged(tmp_path):
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=random.randint(1, 99))
    types = rclpy_types()
    out = tmp_path / 'rec'
    recorder = Recorder(out, output_topics('insmapper_node'), context=context)
    peer = Node('peer', context=context)
    pub = peer.create_publisher(types.msg('insmapper_msgs/msg/MapElementArray'),
                                '/insmapper_node/map_elements',
                                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(recorder)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        element = MapElement(category=1, points_m=np.array([[0.0, 0.0], [1.0, 2.0]]), score=0.5)
        for k in range(3):
            pub.publish(elements_to_msg([element], types, 1_000_000_000 + k, 'base_link', 7.5))
        while recorder.counts['/insmapper_node/map_elements'] < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        recorder.close()
        executor.shutdown(timeout_sec=2.0)
        recorder.destroy_node()
        peer.destroy_node()
        rclpy.try_shutdown(context=context)
        thread.join(2.0)
    topics = bag_topics(out)
    assert set(topics) == set(output_topics('insmapper_node'))
    msgs = [m.msg for m in iter_messages(out, ['/insmapper_node/map_elements'])]
    assert [m.header.stamp.nanosec for m in msgs] == [0, 1, 2]
    assert msgs[0].processing_time_ms == pytest.approx(7.5)
    back = msg_to_elements(msgs[0])[0]
    np.testing.assert_allclose(back.points_m, element.points_m)
    assert back.category == 1


def test_recorder_refuses_an_existing_bag(tmp_path):
    (tmp_path / 'rec').mkdir()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=random.randint(1, 99))
    try:
        with pytest.raises(DataError, match='already exists'):
            Recorder(tmp_path / 'rec', output_topics(), context=context)
    finally:
        rclpy.try_shutdown(context=context)
