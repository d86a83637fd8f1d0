"""A peer process for the two-process DDS test: ``publish`` or ``receive`` mode.

publish: sends a MapElementArray and a CompressedImage every 0.1 s until killed or 30 s pass.
receive: waits for one of each, decodes them and prints one JSON line, then exits.
"""

import json
import sys
import time

import numpy as np
import rclpy
from rclpy.qos import qos_profile_sensor_data

from insmapper_ros.map_element import MapElement
from msg_conversions.image import image_msg_to_rgb, rgb_to_compressed_msg
from msg_conversions.map_elements import elements_to_msg, msg_to_elements
from msg_conversions.time import stamp_to_ns
from msg_conversions.types import rclpy_types

STAMP_NS = 1_600_000_000_250_000_000


def pattern_image() -> np.ndarray:
    """A deterministic PNG-exact test pattern."""
    y, x = np.mgrid[0:48, 0:64]
    return np.stack([x * 4, y * 5, (x + y) * 2], axis=-1).astype(np.uint8)


def publish() -> None:
    from sensor_msgs.msg import CompressedImage

    from insmapper_msgs.msg import MapElementArray

    types = rclpy_types()
    node = rclpy.create_node('dds_peer_publisher')
    map_pub = node.create_publisher(MapElementArray, 'peer/map_elements', 5)
    image_pub = node.create_publisher(CompressedImage, 'peer/image/compressed', 5)
    element = MapElement(2, np.array([[0.0, 1.0], [2.5, -3.0], [10.0, 4.0]]), 0.75)
    map_msg = elements_to_msg([element], types, STAMP_NS, 'base_link', 4.0)
    image_msg = rgb_to_compressed_msg(pattern_image(), types, STAMP_NS, 'cam_front_optical', 'png')
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        map_pub.publish(map_msg)
        image_pub.publish(image_msg)
        rclpy.spin_once(node, timeout_sec=0.1)


def receive() -> None:
    from sensor_msgs.msg import CompressedImage

    from insmapper_msgs.msg import MapElementArray

    node = rclpy.create_node('dds_peer_receiver')
    got: dict = {}

    def on_map(msg):
        elements = msg_to_elements(msg)
        got['map'] = {'stamp_ns': stamp_to_ns(msg.header.stamp), 'frame': msg.header.frame_id,
                      'category': elements[0].category, 'score': elements[0].score,
                      'points': elements[0].points_m.tolist()}

    def on_image(msg):
        rgb = image_msg_to_rgb(msg)
        got['image'] = {'stamp_ns': stamp_to_ns(msg.header.stamp),
                        'equal': bool(np.array_equal(rgb, pattern_image()))}

    node.create_subscription(MapElementArray, 'peer/map_elements', on_map, 5)
    node.create_subscription(CompressedImage, 'peer/image/compressed', on_image,
                             qos_profile_sensor_data)
    deadline = time.monotonic() + 30
    while len(got) < 2 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps(got), flush=True)


if __name__ == '__main__':
    rclpy.init()
    try:
        {'publish': publish, 'receive': receive}[sys.argv[1]]()
    finally:
        rclpy.try_shutdown()
