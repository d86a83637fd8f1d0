"""``nav_msgs/Odometry`` and ``sensor_msgs/Imu`` -> the readings MapTR's can_bus uses.

Works on rclpy and rosbags messages alike (attribute access only); see
:mod:`insmapper_ros.online.can_bus` for how the readings fill the vector.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from msg_conversions.time import stamp_to_ns


@dataclass(frozen=True)
class OdometryReading:
    """The fields of one ``nav_msgs/Odometry`` the can_bus uses.

    Attributes:
        stamp_ns: header stamp.
        position_m: (x, y, z) pose position in the odometry frame.
        orientation_wxyz: unit quaternion (w, x, y, z) of the pose.
        velocity_mps: (x, y, z) twist linear velocity in the child (base) frame.
    """

    stamp_ns: int
    position_m: tuple[float, float, float]
    orientation_wxyz: tuple[float, float, float, float]
    velocity_mps: tuple[float, float, float]


@dataclass(frozen=True)
class ImuReading:
    """The fields of one ``sensor_msgs/Imu`` the can_bus uses.

    Attributes:
        stamp_ns: header stamp.
        acceleration_mps2: (x, y, z) linear acceleration (gravity included).
        rotation_rate_radps: (x, y, z) angular velocity.
    """

    stamp_ns: int
    acceleration_mps2: tuple[float, float, float]
    rotation_rate_radps: tuple[float, float, float]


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
