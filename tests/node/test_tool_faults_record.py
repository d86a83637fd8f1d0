"""``kill -9`` of ``insmapper record`` while the node's outputs stream in (issue 14 item 4).

The recorder runs as its own process; this test publishes ``~/map_elements`` over DDS, kills
the recorder with SIGKILL, repairs the bag with ``insmapper bag-recover`` and reads it back with
rosbags and with the ``mcap`` package's reader.
"""

import os
import random
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('insmapper_msgs.msg', reason='insmapper_msgs not built: run setup.sh')

import rclpy  # noqa: E402
from mcap.exceptions import McapError  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.records import Message  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from insmapper_ros.bags import iter_messages  # noqa: E402
from insmapper_ros.map_element import MapElement  # noqa: E402
from msg_conversions.map_elements import elements_to_msg  # noqa: E402
from msg_conversions.time import stamp_to_ns  # noqa: E402
from msg_conversions.types import rclpy_types  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]

TOPIC = '/insmapper_node/map_elements'
PUBLISHED = 120
RATE_HZ = 30.0


def _messages_on_disk(mcap: Path) -> int:
    """Messages in the complete chunks of a file still being written (read-only scan)."""
    count = 0
    with mcap.open('rb') as stream:
        try:
            for record in StreamReader(stream).records:
                count += isinstance(record, Message)
        except (McapError, ValueError, struct.error):
            pass  # the end of what reached the disk so far
    return count


def _wait_for(predicate, what: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')
        time.sleep(0.05)


def test_killed_recorder_bag_recovers_what_it_received(tmp_path):
    domain = random.randint(1, 99)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    bag = tmp_path / 'rec'
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'insmapper_ros.cli', 'record', str(bag), '--flush-period-s',
         '0.2'], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    types = rclpy_types()
    peer = Node('publisher', context=context)
    pub = peer.create_publisher(types.msg('insmapper_msgs/msg/MapElementArray'), TOPIC,
                                QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    element = MapElement(category=1, points_m=np.array([[0.0, 0.0], [1.0, 2.0]]), score=0.5)
    try:
        _wait_for(lambda: pub.get_subscription_count() > 0, 'the recorder to subscribe', 90.0)
        for k in range(PUBLISHED):
            pub.publish(elements_to_msg([element], types, 1_000_000_000 + k, 'base_link', 1.0))
            time.sleep(1.0 / RATE_HZ)
        assert pub.wait_for_all_acked(rclpy.duration.Duration(seconds=20.0))
        # The recorder's timer flushes within 0.2 s although no message comes any more; no
        # close() ever runs, so whatever is on disk got there by the periodic flush.
        mcap = bag / 'rec.mcap'
        _wait_for(lambda: _messages_on_disk(mcap) >= 0.8 * PUBLISHED, 'the flushed chunks', 30.0)
        on_disk = _messages_on_disk(mcap)
        recorder.send_signal(signal.SIGKILL)
        recorder.communicate(timeout=30)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.communicate()
        peer.destroy_node()
        rclpy.try_shutdown(context=context)
    assert not (bag / 'metadata.yaml').exists()  # the writer never finished
    repair = subprocess.run([sys.executable, '-m', 'insmapper_ros.cli', 'bag-recover', str(bag)],
                            env=env, capture_output=True, text=True, timeout=60)
    assert repair.returncode == 0, repair.stdout + repair.stderr
    stamps = [stamp_to_ns(m.msg.header.stamp) for m in iter_messages(bag, [TOPIC])]
    assert len(stamps) >= on_disk >= 0.8 * PUBLISHED
    assert stamps == [1_000_000_000 + k for k in range(len(stamps))]
    with open(bag / 'rec.mcap', 'rb') as f:
        via_mcap = [m for _, channel, m in make_reader(f).iter_messages()
                    if channel.topic == TOPIC]
    assert len(via_mcap) == len(stamps)
