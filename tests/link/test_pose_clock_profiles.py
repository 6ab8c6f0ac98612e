"""Pure parts of the link: pose interpolation, clock mapping, autopilot profiles."""

import math

import numpy as np
import pytest

from companion.link.clock import ClockMap
from companion.link.pose_history import PoseHistory
from companion.link.profiles import (
    ARDUPILOT,
    PX4,
    ROLL_ONLY_MASK_ARDUPLANE,
    profile_for,
)
from infotrack.quaternion import euler_from_quaternion


def test_pose_interpolated_at_frame_time():
    h = PoseHistory(max_gap_s=0.5)
    for k in range(11):
        t = k * 0.1
        h.add_attitude(t, 0.1 * k, 0.0, math.pi - 0.05 + 0.01 * k)  # yaw wraps through +-pi
        h.add_position(t, np.array([10.0 * t, 0.0, -150.0]), np.array([10.0, 0.0, 0.0]))
    s = h.sample(0.55)
    assert s is not None
    assert s.pose.roll == pytest.approx(0.55)
    assert s.pose.position_ned[0] == pytest.approx(5.5)
    # yaw interpolated across the wrap, not through zero
    assert abs(abs(s.pose.yaw) - math.pi) < 0.01
    # before the history or after it beyond the gap: no pose
    assert h.sample(-0.1) is None
    assert h.sample(1.0 + 0.6) is None
    # shortly after the last sample the position is extrapolated with the velocity
    s = h.sample(1.2)
    assert s is not None and s.pose.position_ned[0] == pytest.approx(12.0)


def test_pose_gap_is_not_bridged():
    h = PoseHistory(max_gap_s=0.5)
    for t in (0.0, 0.1, 2.0, 2.1):
        h.add_attitude(t, 0.0, 0.0, 0.0)
        h.add_position(t, np.zeros(3), np.zeros(3))
    assert h.sample(0.05) is not None
    assert h.sample(1.0) is None


def test_pose_rejects_garbage_and_out_of_order():
    h = PoseHistory()
    assert not h.add_attitude(0.0, float("nan"), 0.0, 0.0)
    assert not h.add_attitude(0.0, 17.0, 0.0, 0.0)  # roll 1000 deg
    assert h.add_attitude(1.0, 0.0, 0.0, 0.0)
    assert not h.add_attitude(0.5, 0.0, 0.0, 0.0)
    assert h.rejected == 2


def _stream(h, times, roll=0.0):
    return [h.add_attitude(t, roll, 0.0, 0.0) for t in times]


def test_one_stamp_from_the_future_does_not_stop_the_stream():
    """A forged or corrupt ATTITUDE stamped 10^6 s ahead used to make every real sample after it
    out of order: the pose was lost for good (found by the fuzz test in CI)."""
    h = PoseHistory()
    assert all(_stream(h, [0.0, 0.1, 0.2]))
    assert not h.add_attitude(1e6, 0.3, 0.0, 0.0)  # held, not taken
    assert all(_stream(h, [0.3, 0.4]))
    h.add_position(0.4, np.zeros(3), np.zeros(3))
    s = h.sample(0.4)
    assert s is not None and s.pose.roll == 0.0
    assert h.clock_restarts == 0


def test_a_confirmed_forward_gap_is_taken_without_loss():
    h = PoseHistory()
    _stream(h, [0.0, 0.1])
    assert _stream(h, [30.0, 30.1, 30.2]) == [False, False, True]  # link back after 30 s
    for t in (30.0, 30.1, 30.2):
        h.add_position(t, np.zeros(3), np.zeros(3))
    assert h.sample(30.05) is not None  # the held samples were kept, not dropped
    assert h.sample(30.0) is not None


def test_an_autopilot_reboot_restarts_the_history():
    h = PoseHistory()
    _stream(h, [100.0, 100.1, 100.2])
    assert _stream(h, [0.5, 0.6, 0.7], roll=0.2) == [False, False, True]
    assert h.clock_restarts == 1
    assert all(_stream(h, [0.8], roll=0.2))
    for t in (0.5, 0.6, 0.7, 0.8):
        h.add_position(t, np.zeros(3), np.zeros(3))
    s = h.sample(0.65)
    assert s is not None and s.pose.roll == pytest.approx(0.2)
    assert h.sample(100.1) is None  # the old boot's history is gone


def test_scattered_forged_stamps_never_confirm_each_other():
    h = PoseHistory()
    rng = np.random.default_rng(1)
    t = 0.0
    for _ in range(200):
        t += 0.04
        assert h.add_attitude(t, 0.0, 0.0, 0.0)
        assert not h.add_attitude(float(rng.uniform(1e3, 4e6)), 0.0, 0.0, 0.0)
    assert h.clock_restarts == 0


def test_clock_map_reset_forgets_the_offset():
    c = ClockMap()
    c.add_exchange(20.0, 110.2, 20.4)
    c.reset()
    assert c.to_boot(1.0) is None
    c.add_arrival(remote_stamp_s=1.0, local_recv_s=50.0)
    assert c.to_boot(50.0) == pytest.approx(1.0)


def test_pose_ring_keeps_the_newest():
    h = PoseHistory(capacity=8)
    for k in range(20):
        h.add_attitude(k * 0.1, 0.01 * k, 0.0, 0.0)
        h.add_position(k * 0.1, np.zeros(3), np.zeros(3))
    assert h.sample(0.5) is None
    assert h.sample(1.85).pose.roll == pytest.approx(0.185)


def test_clock_map_prefers_lowest_round_trip():
    c = ClockMap()
    c.add_arrival(remote_stamp_s=100.0, local_recv_s=10.05)  # lower bound 89.95
    assert c.to_boot(10.0) == pytest.approx(99.95)
    c.add_exchange(20.0, 110.2, 20.4)  # rtt 0.4, offset 90.0
    c.add_exchange(30.0, 120.01, 30.02)  # rtt 0.02, offset 90.0
    c.add_exchange(40.0, 131.0, 40.9)  # queued, ignored by the min-rtt filter
    assert c.offset_s == pytest.approx(90.0)
    assert c.to_local(c.to_boot(5.0)) == pytest.approx(5.0)


def test_arduplane_roll_only_mask_reads_roll_only():
    sp = ARDUPILOT.setpoint(math.radians(20))
    assert sp.type_mask == ROLL_ONLY_MASK_ARDUPLANE
    inverted = sp.type_mask ^ 0xFF
    attitude_mask = inverted & 0b10000111
    # ArduPlane takes the roll when this holds, pitch and yaw only in the other cases
    assert attitude_mask & 0b10000001
    assert not (attitude_mask & 0b10000010) and attitude_mask != 0b10000000
    assert not (attitude_mask & 0b10000100)
    assert not (inverted & 0b01000000)  # throttle ignored
    assert euler_from_quaternion(sp.q)[0] == pytest.approx(math.radians(20))
    with pytest.raises(ValueError):
        ARDUPILOT.setpoint(float("nan"))


def test_px4_profile_modes():
    assert profile_for(12) is PX4 and profile_for(3) is ARDUPILOT
    assert profile_for(3, "px4") is PX4
    assert PX4.is_engaged_mode(6 << 16) and not PX4.is_engaged_mode(4 << 16 | 3 << 24)
    assert PX4.engage_mode() == (1, 6, 0) and PX4.release_mode() == (1, 4, 3)
    assert ARDUPILOT.is_engaged_mode(15) and not ARDUPILOT.is_engaged_mode(12)
    assert PX4.setpoint(0.1).thrust > 0
