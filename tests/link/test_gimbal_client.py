"""The companion's gimbal arithmetic: the reported attitude in the vehicle frame whatever frame
the device used, the manager's limits, look-at pointing and its rate limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from camera.pointing import GimbalLimits, RateLimitedPointing, look_at
from companion.link.gimbal import (
    YAW_IN_EARTH_FRAME,
    YAW_IN_VEHICLE_FRAME,
    YAW_LOCK,
    attitude_in_vehicle_frame,
    quaternion_to_euler,
)
from infotrack.quaternion import quaternion_from_euler as euler_to_quaternion
from tests.link.conftest import until


def test_the_flags_are_the_protocols():
    assert YAW_LOCK == mav.GIMBAL_DEVICE_FLAGS_YAW_LOCK == mav.GIMBAL_MANAGER_FLAGS_YAW_LOCK
    assert YAW_IN_VEHICLE_FRAME == mav.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
    assert YAW_IN_EARTH_FRAME == mav.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME


@pytest.mark.parametrize("rpy", [(0.0, -0.5, 0.3), (0.1, -1.2, -2.9), (-0.2, 0.3, 3.0)])
def test_quaternions_round_trip(rpy):
    assert np.allclose(quaternion_to_euler(euler_to_quaternion(*rpy)), rpy, atol=1e-12)


def test_a_zero_quaternion_is_refused():
    with pytest.raises(ValueError, match="quaternion"):
        quaternion_to_euler((0.0, 0.0, 0.0, 0.0))


def test_the_attitude_comes_back_in_the_vehicle_frame_whatever_the_device_used():
    heading = math.radians(100.0)
    rel = math.radians(-30.0)  # the camera looks 30 deg left of the nose
    in_vehicle = euler_to_quaternion(0.0, -0.6, rel)
    in_earth = euler_to_quaternion(0.0, -0.6, heading + rel)
    for q, flags in [
        (in_vehicle, YAW_IN_VEHICLE_FRAME),
        (in_earth, YAW_IN_EARTH_FRAME),
        (in_earth, YAW_LOCK),  # an older device: a locked yaw is from north
        (in_vehicle, 0),  # ... and a free one follows the vehicle
    ]:
        roll, pitch, yaw = attitude_in_vehicle_frame(q, flags, heading)
        assert (roll, pitch) == pytest.approx((0.0, -0.6), abs=1e-12)
        assert yaw == pytest.approx(rel, abs=1e-12), flags


def test_limits_from_the_managers_information_clamp_and_contain():
    info = mav.MAVLink_gimbal_manager_information_message(
        0,
        0,
        154,
        0.0,
        0.0,
        math.radians(-90),
        math.radians(20),
        math.radians(-120),
        math.radians(120),
    )
    lim = GimbalLimits.from_information(info)
    assert not lim.full_yaw
    assert lim.clamp(math.radians(40), math.radians(150)) == pytest.approx(
        (math.radians(20), math.radians(120))
    )
    assert lim.contains(math.radians(-45), math.radians(-100))
    assert not lim.contains(math.radians(-45), math.radians(-130))
    with pytest.raises(ValueError):
        GimbalLimits(0.1, -0.1)


def test_look_at_points_the_axis_at_the_target():
    uav = np.array([100.0, 50.0, -150.0])
    heading = math.radians(90.0)  # flying east
    pitch, yaw = look_at(uav, heading, [100.0, 200.0, 0.0])  # 150 m ahead, 150 m below
    assert pitch == pytest.approx(-math.pi / 4)
    assert yaw == pytest.approx(0.0, abs=1e-12)
    pitch, yaw = look_at(uav, heading, [-50.0, 50.0, 0.0])  # 150 m to the right (south)
    assert yaw == pytest.approx(math.pi / 2)
    pitch, _ = look_at(uav, heading, [100.0, 50.0, 0.0])  # straight below
    assert pitch == pytest.approx(-math.pi / 2)


def test_the_pointing_moves_at_its_rate_and_stays_inside_the_limits():
    lim = GimbalLimits(math.radians(-90), 0.0, math.radians(-60), math.radians(60))
    p = RateLimitedPointing(lim, math.radians(30.0))
    assert p.step(0.0, -0.5, 0.0) == pytest.approx((-0.5, 0.0))
    pitch, yaw = p.step(0.5, -0.5, math.radians(90))  # wanted beyond the stop
    assert yaw == pytest.approx(math.radians(15.0))  # 30 deg/s for 0.5 s
    for k in range(1, 20):
        pitch, yaw = p.step(0.5 + 0.5 * k, 0.4, math.radians(90))
        assert lim.contains(pitch, yaw)
    assert (pitch, yaw) == pytest.approx((0.0, math.radians(60)))


def test_a_full_turn_yaw_takes_the_short_way_round():
    p = RateLimitedPointing(GimbalLimits(), math.radians(30.0))
    p.step(0.0, -0.5, math.radians(170))
    _, yaw = p.step(1.0, -0.5, math.radians(-170))  # 20 deg the short way, across +-180
    assert yaw == pytest.approx(math.radians(-170), abs=1e-9)


def _status(t_ms, q, flags, delta_yaw=float("nan")):
    return mav.MAVLink_gimbal_device_attitude_status_message(
        0, 0, t_ms, flags, q, 0.0, 0.0, 0.0, 0, delta_yaw, float("nan"), 0
    )


def test_reports_put_the_gimbal_into_the_pose_history_in_the_vehicle_frame():
    from collections import Counter

    from companion.link.gimbal import GimbalReports
    from companion.link.pose_history import PoseHistory

    poses, counters = PoseHistory(), Counter()
    reports = GimbalReports(poses, counters)
    heading = 1.0
    # an earth-frame report before any aircraft attitude (and no delta_yaw): cannot be placed
    reports.on_message(_status(900, euler_to_quaternion(0.0, -0.5, heading + 0.2), 64))
    assert counters["gimbal_attitude_unplaced"] == 1
    for k in range(10):
        poses.add_attitude(0.9 + 0.1 * k, 0.0, 0.0, heading)
    reports.on_message(_status(1000, euler_to_quaternion(0.0, -0.5, heading + 0.2), 64))
    reports.on_message(_status(1200, euler_to_quaternion(0.0, -0.7, 0.4), 32))
    reports.on_message(_status(1300, (0.0, 0.0, 0.0, 0.0), 32))  # not a rotation
    assert counters["bad_gimbal_device_attitude_status"] == 1
    assert poses.gimbal_at(1.0) == pytest.approx((0.0, -0.5, 0.2))
    assert poses.gimbal_at(1.1) == pytest.approx((0.0, -0.6, 0.3))  # between the two reports
    assert poses.gimbal_at(0.5) is None
    info = mav.MAVLink_gimbal_manager_information_message(0, 0, 154, 0, 0, -1.5, 0.3, -2.0, 2.0)
    reports.on_message(info)
    assert reports.device_id == 154 and reports.limits == GimbalLimits(-1.5, 0.3, -2.0, 2.0)


def test_the_link_points_the_gimbal_in_the_vehicle_frame_over_udp(link_and_peer):
    link, peer = link_and_peer
    assert not link.point_gimbal(float("nan"), 0.0)
    assert link.point_gimbal(-0.8, 0.25)
    m = until(lambda: peer.last.get("GIMBAL_MANAGER_SET_PITCHYAW"))
    assert (m.pitch, m.yaw) == pytest.approx((-0.8, 0.25))
    assert m.flags == YAW_IN_VEHICLE_FRAME and m.target_system == 1
    assert math.isnan(m.pitch_rate) and math.isnan(m.yaw_rate)
    assert link.status.counters["gimbal_commands"] == 1
    assert link.status.counters["gimbal_commands_refused"] == 1
