"""MapTR's 18-value can_bus vector from odometry and IMU readings (ROS-free).

MapTR (BEVFormer's nuScenes ``get_data_info``) feeds every BEV query an MLP of an 18-vector:

====== ============================================ ==========================================
index  nuScenes value                               filled here from
====== ============================================ ==========================================
0-2    ego position in the global frame (m)         odometry ``pose.position`` (MapTR zeroes it)
3-6    ego rotation quaternion w, x, y, z (global)  odometry ``pose.orientation``
7-9    acceleration, ego frame (m/s^2, gravity in)  IMU ``linear_acceleration``
10-12  rotation rate, ego frame (rad/s)             IMU ``angular_velocity``
13-15  velocity, ego frame (m/s)                    odometry ``twist.linear`` (child frame)
16     patch angle: yaw in rad, in [0, 2 pi)        yaw of odometry ``pose.orientation``
17     patch angle in degrees                       the same yaw (MapTR zeroes it)
====== ============================================ ==========================================

In single-frame inference MapTR zeroes 0-2 and 17 before the MLP
(:func:`insmapper_ros.model.maptr_encoder.single_frame_can_bus`), so 14 values reach the model.
Values from a source that is not configured, not yet heard or too old stay zero. The IMU is
taken as aligned with ``base_link`` (REP-103 axes; accelerometers report specific force, gravity
included, like nuScenes' CAN ``pose.accel``).
"""

from __future__ import annotations

import math

import numpy as np

from msg_conversions.motion import ImuReading, OdometryReading

CAN_BUS_SIZE = 18
SOURCES = ('zeros', 'odometry', 'imu', 'odometry+imu')
# the readings (msg_conversions.motion) are re-exported here for the node
__all__ = ['CAN_BUS_SIZE', 'SOURCES', 'ImuReading', 'OdometryReading', 'build_can_bus',
           'patch_angle_deg']


def patch_angle_deg(orientation_wxyz: tuple[float, float, float, float]) -> float:
    """Yaw of a quaternion in degrees in [0, 360), as nuScenes' ``quaternion_yaw`` + wrap."""
    w, x, y, z = orientation_wxyz
    yaw = math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
    return yaw + 360.0 if yaw < 0.0 else yaw


def _fresh(stamp_ns: int | None, set_stamp_ns: int, max_age_s: float) -> bool:
    return stamp_ns is not None and abs(set_stamp_ns - stamp_ns) <= max_age_s * 1e9


def _finite(values: tuple[float, ...]) -> bool:
    return all(math.isfinite(v) for v in values)


def build_can_bus(set_stamp_ns: int, odometry: OdometryReading | None, imu: ImuReading | None,
                  max_age_s: float) -> tuple[np.ndarray, str]:
    """The (18,) can_bus of a camera set and the source that filled it.

    A reading counts when its stamp is within ``max_age_s`` of the set stamp (either side) and
    its values are finite; otherwise its entries stay zero.

    Args:
        set_stamp_ns: the camera set's stamp.
        odometry: the newest odometry reading, or None.
        imu: the newest IMU reading, or None.
        max_age_s: largest |set stamp - reading stamp| in seconds.

    Returns:
        (float64 (18,) vector in the nuScenes layout of the module docstring, source), the
        source one of :data:`SOURCES`.
    """
    bus = np.zeros(CAN_BUS_SIZE, dtype=np.float64)
    used = []
    if odometry is not None and _fresh(odometry.stamp_ns, set_stamp_ns, max_age_s):
        q = odometry.orientation_wxyz
        values = (*odometry.position_m, *q, *odometry.velocity_mps)
        norm = math.sqrt(sum(v * v for v in q)) if _finite(values) else 0.0
        if norm > 1e-6:
            q = tuple(v / norm for v in q)
            angle = patch_angle_deg(q)  # type: ignore[arg-type]
            bus[0:3] = odometry.position_m
            bus[3:7] = q
            bus[13:16] = odometry.velocity_mps
            bus[16] = math.radians(angle)
            bus[17] = angle
            used.append('odometry')
    if imu is not None and _fresh(imu.stamp_ns, set_stamp_ns, max_age_s):
        if _finite((*imu.acceleration_mps2, *imu.rotation_rate_radps)):
            bus[7:10] = imu.acceleration_mps2
            bus[10:13] = imu.rotation_rate_radps
            used.append('imu')
    return bus, '+'.join(used) or 'zeros'
