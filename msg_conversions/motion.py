"""``nav_msgs/Odometry`` and ``sensor_msgs/Imu`` -> the readings MapTR's can_bus uses.

Works on rclpy and rosbags messages alike (attribute access only); see
:mod:`insmapper_ros.online.can_bus` for how the readings fill the vector.
"""

from __future__ import annotations

from typing import Any

from insmapper_ros.online.can_bus import ImuReading, OdometryReading
from msg_conversions.time import stamp_to_ns


def _xyz(vector: Any) -> tuple[float, float, float]:
    return float(vector.x), float(vector.y), float(vector.z)


def odometry_to_reading(msg: Any) -> OdometryReading:
    """``nav_msgs/msg/Odometry`` -> :class:`OdometryReading` (pose, twist.linear, stamp).

    Raises:
        ConversionError: for an invalid header stamp.
    """
    q = msg.pose.pose.orientation
    return OdometryReading(stamp_to_ns(msg.header.stamp), _xyz(msg.pose.pose.position),
                           (float(q.w), float(q.x), float(q.y), float(q.z)),
                           _xyz(msg.twist.twist.linear))


def imu_to_reading(msg: Any) -> ImuReading:
    """``sensor_msgs/msg/Imu`` -> :class:`ImuReading` (linear acceleration, angular velocity).

    Raises:
        ConversionError: for an invalid header stamp.
    """
    return ImuReading(stamp_to_ns(msg.header.stamp), _xyz(msg.linear_acceleration),
                      _xyz(msg.angular_velocity))
