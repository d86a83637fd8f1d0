"""rosbags-built messages and rclpy-built ones share one wire format (CDR)."""

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message

from insmapper_ros.map_element import MapElement
from msg_conversions.image import image_msg_to_rgb, rgb_to_compressed_msg
from msg_conversions.map_elements import elements_to_msg, msg_to_elements
from msg_conversions.transform import (
    StaticTransformStore,
    matrix_to_transform_stamped,
    transforms_to_tf_message,
)
from msg_conversions.types import rclpy_types, rosbags_types


def test_map_elements_rosbags_to_rclpy_and_back():
    from insmapper_msgs.msg import MapElementArray

    store = rosbags_types().typestore
    elements = [MapElement(1, np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 2.0], [0.0, 0.0]]), 0.5,
                           closed=True)]
    raw = store.serialize_cdr(elements_to_msg(elements, rosbags_types(), 5, 'base_link', 1.0),
                              'insmapper_msgs/msg/MapElementArray')
    ros_msg = deserialize_message(bytes(raw), MapElementArray)
    np.testing.assert_array_equal(msg_to_elements(ros_msg)[0].points_m, elements[0].points_m)
    back = store.deserialize_cdr(serialize_message(ros_msg), 'insmapper_msgs/msg/MapElementArray')
    assert msg_to_elements(back)[0].closed


def test_image_and_tf_rclpy_to_rosbags():
    store = rosbags_types().typestore
    rgb = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    image = rgb_to_compressed_msg(rgb, rclpy_types(), 9, 'cam_optical', 'png')
    decoded = store.deserialize_cdr(serialize_message(image), 'sensor_msgs/msg/CompressedImage')
    np.testing.assert_array_equal(image_msg_to_rgb(decoded), rgb)
    m = np.eye(4)
    m[:3, 3] = [1.0, 2.0, 3.0]
    tf = transforms_to_tf_message(
        [matrix_to_transform_stamped(m, 'base_link', 'cam_optical', 0, rclpy_types())],
        rclpy_types())
    store_tf = StaticTransformStore()
    store_tf.add_tf_message(store.deserialize_cdr(serialize_message(tf), 'tf2_msgs/msg/TFMessage'))
    np.testing.assert_allclose(store_tf.lookup('base_link', 'cam_optical'), m)
