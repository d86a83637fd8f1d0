"""MapTR's can_bus vector from odometry and IMU readings (insmapper_ros.online.can_bus)."""

import math

import numpy as np
import pytest

from insmapper_ros.model.maptr_encoder import single_frame_can_bus
from insmapper_ros.online.can_bus import (
    ImuReading,
    OdometryReading,
    build_can_bus,
    patch_angle_deg,
)

T = 1_700_000_000_000_000_000


def yaw_quaternion(yaw_deg):
    half = math.radians(yaw_deg) / 2.0
    return (math.cos(half), 0.0, 0.0, math.sin(half))


def odometry(stamp_ns=T, yaw_deg=30.0):
    return OdometryReading(stamp_ns, (10.0, -4.0, 0.5), yaw_quaternion(yaw_deg), (5.0, 0.2, 0.0))


def imu(stamp_ns=T):
    return ImuReading(stamp_ns, (0.3, -0.1, 9.81), (0.01, 0.02, 0.15))


@pytest.mark.parametrize('yaw_deg', [0.0, 30.0, 179.0, -30.0, -170.0])
def test_patch_angle_is_the_yaw_in_0_360(yaw_deg):
    assert patch_angle_deg(yaw_quaternion(yaw_deg)) == pytest.approx(yaw_deg % 360.0, abs=1e-9)


def test_odometry_and_imu_fill_the_nuscenes_layout():
    bus, source = build_can_bus(T, odometry(yaw_deg=-30.0), imu(), max_age_s=0.5)
    assert source == 'odometry+imu'
    np.testing.assert_allclose(bus[0:3], [10.0, -4.0, 0.5])
    np.testing.assert_allclose(bus[3:7], yaw_quaternion(-30.0))
    np.testing.assert_allclose(bus[7:10], [0.3, -0.1, 9.81])
    np.testing.assert_allclose(bus[10:13], [0.01, 0.02, 0.15])
    np.testing.assert_allclose(bus[13:16], [5.0, 0.2, 0.0])
    assert bus[16] == pytest.approx(math.radians(330.0))
    assert bus[17] == pytest.approx(330.0)
    seen = single_frame_can_bus(bus)  # what the MLP gets: 14 values
    assert np.count_nonzero(seen[[0, 1, 2, 17]]) == 0
    np.testing.assert_array_equal(seen[3:17], bus[3:17])


def test_sources_are_named_and_missing_ones_stay_zero():
    bus, source = build_can_bus(T, None, None, 0.5)
    assert source == 'zeros' and not bus.any()
    bus, source = build_can_bus(T, odometry(), None, 0.5)
    assert source == 'odometry' and not bus[7:13].any() and bus[3:7].any()
    bus, source = build_can_bus(T, None, imu(), 0.5)
    assert source == 'imu' and not bus[:7].any() and not bus[13:].any() and bus[7:13].any()


def test_readings_stamped_too_far_from_the_set_are_not_used():
    late = T + int(0.6e9)
    bus, source = build_can_bus(late, odometry(), imu(T + int(0.5e9)), max_age_s=0.5)
    assert source == 'imu'  # odometry 0.6 s old; imu 0.1 s
    assert not bus[:7].any()
    _, source = build_can_bus(T - int(0.6e9), odometry(), imu(), max_age_s=0.5)
    assert source == 'zeros'  # 0.6 s ahead of the set counts too


def test_non_finite_or_degenerate_readings_give_zeros():
    bad_q = OdometryReading(T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    nan_v = OdometryReading(T, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0))
    nan_imu = ImuReading(T, (math.inf, 0.0, 0.0), (0.0, 0.0, 0.0))
    for odo in (bad_q, nan_v):
        bus, source = build_can_bus(T, odo, nan_imu, 0.5)
        assert source == 'zeros' and not bus.any()


def test_an_unnormalised_quaternion_is_normalised():
    q = tuple(2.0 * v for v in yaw_quaternion(90.0))
    bus, _ = build_can_bus(T, OdometryReading(T, (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.0)), None, 1.0)
    np.testing.assert_allclose(bus[3:7], yaw_quaternion(90.0))
    assert bus[17] == pytest.approx(90.0)
