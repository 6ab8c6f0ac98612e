"""The simulated gimbal: ArduPilot's target rules, rate-limited first-order motion, the lockstep
Simulation's frames taken with its attitude, the frame stream's gimbal block."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from camera.gimbal import GimbalAttitude, GimbalSpec
from flightsim.gimbal import MODE_MAVLINK_TARGETING, MODE_NEUTRAL, SimGimbal
from flightsim.scenario import load_scenario, scenario_from_dict
from flightsim.sim import Simulation
from infotrack.frame_wire import (
    HEADER,
    FrameGimbal,
    encode_frame,
    read_frame,
    unpack_header,
)

DT = 0.02
SPEC = GimbalSpec(
    math.radians(-90.0),
    math.radians(30.0),
    math.radians(-120.0),
    math.radians(120.0),
    math.radians(60.0),
    math.radians(45.0),
    0.2,
    GimbalAttitude(math.radians(-90.0), 0.0),
)


def run(g: SimGimbal, seconds: float, vehicle_yaw: float = 0.0, yaw_rate: float = 0.0) -> list:
    out = []
    for i in range(round(seconds / DT)):
        g.update(DT, vehicle_yaw + yaw_rate * (i + 1) * DT, yaw_rate)
        out.append((g.pitch, g.yaw))
    return out


def test_angle_target_converges_within_the_rate_limit() -> None:
    g = SimGimbal(SPEC)
    g.set_angle_target(0.0, math.radians(60.0), False)
    track = np.array(run(g, 4.0))
    steps = np.abs(np.diff(np.vstack([[SPEC.initial.pitch, 0.0], track]), axis=0)) / DT
    assert steps[:, 0].max() <= SPEC.pitch_rate_max_rad_s + 1e-9
    assert steps[:, 1].max() <= SPEC.yaw_rate_max_rad_s + 1e-9
    # the slew is rate-limited: 90 deg of pitch at 60 deg/s takes more than 1.5 s
    t_half = np.argmax(track[:, 0] > math.radians(-45.0)) * DT
    assert t_half >= 0.75 - DT
    assert track[-1, 0] == pytest.approx(0.0, abs=1e-3)
    assert track[-1, 1] == pytest.approx(math.radians(60.0), abs=1e-3)
    assert g.mode == MODE_MAVLINK_TARGETING


def test_first_order_lag_without_rate_limit_is_exponential() -> None:
    fast = GimbalSpec(pitch_rate_max_rad_s=100.0, yaw_rate_max_rad_s=100.0, time_constant_s=0.5)
    g = SimGimbal(fast)
    g.set_angle_target(math.radians(-40.0), 0.0, False)
    run(g, 0.5)
    # one time constant: about 63 % of the 50 deg step (the discrete lag is a little behind)
    moved = (g.pitch - math.radians(-90.0)) / math.radians(50.0)
    assert 0.6 < moved < 0.66


def test_angle_targets_are_clamped_as_ardupilot() -> None:
    g = SimGimbal(SPEC)
    g.set_angle_target(math.radians(70.0), math.radians(200.0), False)
    assert g.target.pitch == pytest.approx(math.radians(30.0))
    assert g.target.yaw == pytest.approx(math.radians(-120.0))  # 200 -> -160 -> the left limit
    g.set_angle_target(math.radians(-120.0), math.radians(-300.0), False)
    assert g.target.pitch == pytest.approx(math.radians(-90.0))
    assert g.target.yaw == pytest.approx(math.radians(-120.0))
    run(g, 6.0)
    assert SPEC.pitch_min_rad <= g.pitch <= SPEC.pitch_max_rad
    assert SPEC.yaw_min_rad <= g.yaw <= SPEC.yaw_max_rad


def test_earth_frame_yaw_holds_north_while_the_vehicle_turns() -> None:
    g = SimGimbal(SPEC)
    g.set_angle_target(math.radians(-45.0), 0.0, True)  # look north
    run(g, 3.0, vehicle_yaw=0.0)
    turning = math.radians(10.0)  # 10 deg/s, slower than the gimbal's 45 deg/s
    run(g, 6.0, vehicle_yaw=0.0, yaw_rate=turning)
    heading = turning * 6.0
    earth = g.yaw + heading
    assert earth == pytest.approx(0.0, abs=math.radians(3.0))
    # the same target in the vehicle frame turns with the vehicle
    g.set_angle_target(math.radians(-45.0), 0.0, False)
    run(g, 3.0, vehicle_yaw=heading)
    assert g.yaw == pytest.approx(0.0, abs=1e-3)


def test_a_full_circle_yaw_turns_the_short_way_across_the_tail_and_end_stops_the_long_way():
    """-180..180 deg is a continuous axis (as the companion's GimbalLimits.full_yaw takes it):
    from 170 to -170 deg it turns 20 deg through the tail; with end stops at +-175 it turns
    340 deg through the nose."""
    start = GimbalAttitude(-1.0, math.radians(170.0))
    rates = (SPEC.pitch_rate_max_rad_s, math.radians(60.0), 0.0, start)
    full = GimbalSpec(SPEC.pitch_min_rad, SPEC.pitch_max_rad, -math.pi, math.pi, *rates)
    stops = GimbalSpec(
        SPEC.pitch_min_rad, SPEC.pitch_max_rad, math.radians(-175.0), math.radians(175.0), *rates
    )
    for spec, turned_deg in ((full, 20.0), (stops, 340.0)):
        g = SimGimbal(spec)
        g.set_angle_target(-1.0, math.radians(-170.0), False)
        yaws = np.array([yaw for _, yaw in run(g, turned_deg / 60.0 + 0.1)])
        assert math.degrees(yaws[-1]) == pytest.approx(-170.0, abs=0.01)
        steps = np.abs(np.diff(np.unwrap(np.concatenate([[math.radians(170.0)], yaws]))))
        assert math.degrees(steps.sum()) == pytest.approx(turned_deg, abs=0.5)
        assert steps.max() <= math.radians(60.0) * DT + 1e-9  # the rate limit, across the tail too
    half_way = SimGimbal(full)
    half_way.set_angle_target(-1.0, math.radians(-170.0), False)
    run(half_way, 10.0 / 60.0)
    assert abs(math.degrees(half_way.yaw)) == pytest.approx(180.0, abs=0.6)  # across the tail


def test_rate_target_turns_then_stops_at_the_limit() -> None:
    g = SimGimbal(SPEC)
    g.set_rate_target(math.radians(20.0), math.radians(-30.0), False)
    run(g, 1.0)
    assert g.pitch == pytest.approx(math.radians(-70.0), abs=math.radians(5.0))
    assert g.yaw == pytest.approx(math.radians(-30.0), abs=math.radians(7.0))
    run(g, 10.0)
    assert g.pitch == pytest.approx(SPEC.pitch_max_rad, abs=1e-6)
    assert g.yaw == pytest.approx(SPEC.yaw_min_rad, abs=1e-6)
    g.set_rate_target(-math.radians(20.0), 0.0, False)  # no wind-up: it turns back at once
    run(g, 0.5)
    assert g.pitch < SPEC.pitch_max_rad - math.radians(5.0)


def test_neutral_returns_to_the_initial_attitude() -> None:
    g = SimGimbal(SPEC)
    g.set_angle_target(0.0, math.radians(90.0), False)
    run(g, 4.0)
    g.set_mode(MODE_NEUTRAL)
    run(g, 5.0)
    assert (g.pitch, g.yaw) == pytest.approx((SPEC.initial.pitch, 0.0), abs=1e-3)


def gimbal_scenario(**gimbal: float) -> dict:
    raw = load_scenario("demo-gimbal").raw
    raw = {**raw, "camera": {**raw["camera"], "gimbal": {**raw["camera"]["gimbal"], **gimbal}}}
    raw["aircraft"] = {**raw["aircraft"], "vehicle": "kinematic"}
    return raw


def test_lockstep_frames_carry_the_gimbal_attitude_at_their_exposure() -> None:
    sim = Simulation(scenario_from_dict(gimbal_scenario()), vehicle="kinematic", camera="model")
    assert sim.gimbal is not None
    first = sim.step().frames
    assert first and all(f.pose.gimbal == GimbalAttitude(-math.pi / 2, 0.0) for f in first)
    sim.gimbal.set_angle_target(math.radians(-30.0), math.radians(45.0), False)
    frames = sim.step().frames + sim.step().frames + sim.step().frames
    pitches = [f.pose.gimbal.pitch for f in frames]
    assert np.all(np.diff(pitches) >= 0.0)  # it rises, frame by frame
    assert pitches[-1] == pytest.approx(math.radians(-30.0), abs=1e-3)
    assert frames[-1].pose.gimbal.yaw == pytest.approx(math.radians(45.0), abs=1e-3)


def test_no_gimbal_no_gimbal_attitude_same_frames() -> None:
    raw = load_scenario("demo").raw
    raw = {**raw, "aircraft": {**raw["aircraft"], "vehicle": "kinematic"}}
    sim = Simulation(scenario_from_dict(raw), vehicle="kinematic", camera="model")
    assert sim.gimbal is None
    frames = sim.step().frames
    assert frames and all(f.pose.gimbal is None for f in frames)


def test_frame_stream_gimbal_block_round_trip_and_old_readers() -> None:
    image = np.zeros((24, 32, 3), np.uint8)
    image[5:9, 10:20] = 200
    gimbal = FrameGimbal(0.0, -0.5, 1.25, False)
    msg = encode_frame(7, 1.5, image, "raw", gimbal=gimbal)
    header = unpack_header(msg)
    assert header.header_size == HEADER.size + 20
    assert header.gimbal == FrameGimbal(0.0, pytest.approx(-0.5), pytest.approx(1.25), False)
    assert unpack_header(encode_frame(7, 1.5, image, "raw")).gimbal is None
    # a reader of the 28 bytes only (skipping header_size - 28, as the first readers did)
    old = unpack_header(msg[: HEADER.size])
    assert old.gimbal is None and old.seq == 7
    start = old.header_size
    np.testing.assert_array_equal(
        np.frombuffer(msg[start : start + old.payload_size], np.uint8).reshape(24, 32, 3), image
    )
    a, b = socket.socketpair()
    try:
        a.sendall(
            msg + encode_frame(8, 1.6, image, "jpeg", gimbal=FrameGimbal(0.0, -1.0, 0.0, True))
        )
        h1, img1 = read_frame(b)
        h2, _ = read_frame(b)
    finally:
        a.close()
        b.close()
    assert h1.gimbal is not None and h1.gimbal.pitch == pytest.approx(-0.5)
    np.testing.assert_array_equal(img1, image)
    assert h2.seq == 8 and h2.gimbal is not None and h2.gimbal.yaw_in_earth_frame
