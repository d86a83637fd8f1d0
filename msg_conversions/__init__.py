"""Pure conversions between ROS 2 messages and arrays / core dataclasses.

Every reader accepts both ``rclpy`` message instances and ``rosbags`` typestore instances (the
node and the bag tools share them); every builder takes a ``types`` object
(:func:`msg_conversions.types.rclpy_types` or :func:`msg_conversions.types.rosbags_types`) that
supplies the message classes. Bad input raises :class:`ConversionError` naming the value.
"""

from msg_conversions.errors import ConversionError

__all__ = ['ConversionError']
