"""Hostile input, fuzzed with hypothesis (bounded budget), against both MAVLink ends in process.

The simulator's endpoint (real Simulation, real UDP on 127.0.0.1) and the companion's
AutopilotLink (real UDP, scripted autopilot peer) take random bytes, truncated and corrupted
MAVLink 2 frames and valid frames with absurd fields; neither may raise, stall or let a
non-finite value through: every control the autopilot hands the vehicle stays finite and in
range, the companion's pose history stays finite and its link stays alive.
"""

from __future__ import annotations

import math
import os
import socket
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from flightsim.mavlink.endpoint import MavlinkEndpoint
from flightsim.scenario import load_scenario
from flightsim.sim import Simulation
from tests.link.fake_autopilot import FakeAutopilot
from tests.sitl.conftest import free_port

mavlink = mavutil.mavlink
GUIDED = 15

wild = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30, 1000.0, 0.0]),
)
u8 = st.integers(0, 255)


@st.composite
def absurd_message(draw):
    """A valid MAVLink message whose fields are drawn wild."""
    f = [draw(wild) for _ in range(7)]
    kind = draw(st.integers(0, 7))
    m = mavlink
    if kind == 0:
        q = [draw(wild) for _ in range(4)]
        return m.MAVLink_set_attitude_target_message(0, 1, 1, draw(u8), q, f[0], f[1], f[2], f[3])
    if kind == 1:
        cmd = draw(st.sampled_from([176, 511, 512, 192, 43000, 520, 519, 20, 400, 65535]))
        return m.MAVLink_command_long_message(1, 1, cmd, 0, *f)
    if kind == 2:
        return m.MAVLink_set_mode_message(1, draw(u8), draw(st.integers(0, 2**32 - 1)))
    if kind == 3:
        return m.MAVLink_param_set_message(1, 1, draw(st.binary(max_size=16)), f[0], draw(u8))
    if kind == 4:
        return m.MAVLink_request_data_stream_message(
            1, 1, draw(u8), draw(st.integers(0, 65535)), draw(u8)
        )
    if kind == 5:
        return m.MAVLink_timesync_message(draw(st.integers(-(2**63), 2**63 - 1)), 0)
    if kind == 6:
        return m.MAVLink_file_transfer_protocol_message(
            0, 1, 1, draw(st.lists(u8, min_size=251, max_size=251))
        )
    return m.MAVLink_attitude_message(
        draw(st.integers(0, 2**32 - 1)), f[0], f[1], f[2], f[3], f[4], f[5]
    )


@st.composite
def datagram(draw, sys_id: int = 255, comp_id: int = 190):
    """Random bytes, or an absurd frame: whole, truncated, corrupted or glued to another."""
    how = draw(st.integers(0, 4))
    if how == 0:
        return draw(st.binary(min_size=1, max_size=300))
    enc = mavlink.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)
    frame = bytes(draw(absurd_message()).pack(enc))
    if how == 1:
        return frame[: draw(st.integers(1, len(frame) - 1))]
    if how == 2:
        raw = bytearray(frame)
        raw[draw(st.integers(0, len(raw) - 1))] ^= draw(st.integers(1, 255))
        return bytes(raw)
    if how == 3:
        return frame + frame[: len(frame) // 2] + bytes(draw(absurd_message()).pack(enc))
    return frame


# ----------------------------------------------------------------------------- simulator
@pytest.fixture(scope="module")
def sim_endpoint():
    sc = load_scenario("demo")
    sim = Simulation(sc, vehicle="kinematic", camera="none")
    sim.reset(seed=3)
    assert sim.autopilot.set_mode(GUIDED)
    port = free_port()
    ep = MavlinkEndpoint(sim, sc.home, [f"udpin:127.0.0.1:{port}"])
    seen: list = []
    advance = sim.vehicle.advance

    def observed(controls, dt):  # the real vehicle flies; we only look at what it was given
        seen.append(controls)
        return advance(controls, dt)

    sim.vehicle.advance = observed
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    tx.sendto(bytes(mavlink.MAVLink_timesync_message(0, 1).pack(enc)), ("127.0.0.1", port))
    for _ in range(200):  # the link works before the fuzzing starts
        ep.service()
        if ep.stats.by_type.get("TIMESYNC"):
            break
        time.sleep(0.005)
    assert ep.stats.by_type.get("TIMESYNC") == 1
    yield sim, ep, tx, ("127.0.0.1", port), seen
    tx.close()
    ep.close()


def _finite_controls(seen: list) -> bool:
    for c in seen:
        vals = (c.aileron, c.elevator, c.rudder, c.throttle)
        if not all(math.isfinite(v) for v in vals):
            return False
        if not (all(-1.0 <= v <= 1.0 for v in vals[:3]) and 0.0 <= c.throttle <= 1.0):
            return False
    return True


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(packets=st.lists(datagram(), min_size=1, max_size=20))
def test_endpoint_survives_fuzz_and_controls_stay_finite(sim_endpoint, packets) -> None:
    sim, ep, tx, addr, seen = sim_endpoint
    seen.clear()
    for p in packets:
        tx.sendto(p, addr)
    # then a valid probe, repeated to outlast any cut frame (<= 280 bytes) left in the parser
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    probe = bytes(mavlink.MAVLink_timesync_message(0, 1).pack(enc))
    before = ep.stats.by_type.get("TIMESYNC", 0)
    for _ in range(12):
        tx.sendto(probe, addr)
    for _ in range(200):  # each service reads at least one message (then its time budget)
        ep.service()
        sim.tick()
        ep.steer()
        if ep.stats.by_type.get("TIMESYNC", 0) > before:
            break
        time.sleep(0.001)
    assert ep.stats.by_type.get("TIMESYNC", 0) > before  # still reading: no stall, no wedge
    assert _finite_controls(seen)
    s = sim.vehicle_state()
    assert np.all(np.isfinite(s.position_ned)) and math.isfinite(s.roll)
    assert abs(s.roll) <= math.radians(60.0)
    if int(sim.autopilot.mode) != GUIDED:
        assert sim.autopilot.set_mode(GUIDED)  # a fuzzed (valid) mode change: back to GUIDED


def test_absurd_setpoints_are_counted_never_flown(sim_endpoint) -> None:
    """NaN / inf / non-unit quaternions and NaN thrust: counted invalid, the autopilot keeps
    its own loiter, and a valid setpoint after them is flown (the check is not a blanket no)."""
    sim, ep, tx, addr, _ = sim_endpoint
    sim.autopilot.set_mode(GUIDED)
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    accepted0 = sim.autopilot.targets_accepted
    invalid0 = ep.stats.attitude_targets_invalid
    bad_q = [
        [math.nan, 0, 0, 0],
        [math.inf, 0, 0, 0],
        [0, 0, 0, 0],
        [1000.0, 5.0, 0, 0],
        [0.0, 1000.0, 0, 0],
    ]
    for q in bad_q:
        msg = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0xC6, q, 0, 0, 0, 0.5)
        tx.sendto(bytes(msg.pack(enc)), addr)
    msg = mavlink.MAVLink_set_attitude_target_message(  # unit q, NaN thrust, throttle in use
        0, 1, 1, 0x06, [1, 0, 0, 0], 0, 0, 0, math.nan
    )
    tx.sendto(bytes(msg.pack(enc)), addr)
    time.sleep(0.02)
    ep.service()
    assert ep.stats.attitude_targets_invalid - invalid0 == len(bad_q)
    assert sim.autopilot.targets_accepted == accepted0  # NaN thrust rejected by the autopilot
    from infotrack.quaternion import quaternion_from_euler

    q = quaternion_from_euler(math.radians(-20), 0, 0)
    msg = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0xC6, q, 0, 0, 0, 0.5)
    tx.sendto(bytes(msg.pack(enc)), addr)
    time.sleep(0.02)
    ep.service()
    assert sim.autopilot.targets_accepted == accepted0 + 1


def test_nan_message_interval_is_denied_and_the_stream_keeps_going(sim_endpoint) -> None:
    """A NaN interval used to leave the stream's next-due time NaN: the stream stopped for
    good. Now DENIED, and every absurd command is still answered with a COMMAND_ACK."""
    _, ep, _, addr, _ = sim_endpoint
    link = ep.links[0]
    client = mavutil.mavlink_connection(
        f"udpout:{addr[0]}:{addr[1]}", source_system=255, source_component=190
    )
    try:
        # a known state first: the module's fuzz examples may have switched the stream off
        client.mav.command_long_send(
            1, 1, 511, 0, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1e5, 0, 0, 0, 0, 0
        )
        time.sleep(0.02)
        ep.service()
        ack = client.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        for p1, p2 in ((mavlink.MAVLINK_MSG_ID_ATTITUDE, math.nan), (math.nan, 1000.0)):
            client.mav.command_long_send(1, 1, 511, 0, p1, p2, 0, 0, 0, 0, 0)
            time.sleep(0.02)
            ep.service()
            ack = client.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
            assert ack is not None and ack.command == 511
            assert ack.result == mavlink.MAV_RESULT_DENIED
        assert math.isfinite(link.next_due["ATTITUDE"])
    finally:
        client.close()


# ----------------------------------------------------------------------------- companion
@pytest.fixture(scope="module")
def companion_link():
    from companion.link.mavlink_link import AutopilotLink

    port = free_port()
    link = AutopilotLink(f"udpin:127.0.0.1:{port}", telemetry_hz=20.0)
    peer = FakeAutopilot(port, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 12)
    try:
        link.open(wait_s=10.0)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        yield link, tx, ("127.0.0.1", port)
        tx.close()
    finally:
        link.close()
        peer.close()


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(packets=st.lists(datagram(sys_id=1, comp_id=1), min_size=1, max_size=30))
@example(  # a finite attitude stamped 46 days ahead: it used to stop the pose history for good
    packets=[
        bytes(
            mavlink.MAVLink_attitude_message(4_000_000_000, 0.1, 0, 0, 0, 0, 0).pack(
                mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            )
        )
    ]
)
def test_companion_link_survives_fuzz_from_a_forged_autopilot(companion_link, packets) -> None:
    """The forged packets claim to be the autopilot (system 1, component 1)."""
    link, tx, addr = companion_link
    for p in packets:
        tx.sendto(p, addr)
    time.sleep(0.1)  # the receive thread reads them; the real peer keeps streaming
    assert all(t.is_alive() for t in link._threads)
    deadline = time.monotonic() + 5.0  # the peer's 1 Hz heartbeat may be late on a loaded host
    while not link.alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert link.alive()
    t = link.poses.latest_time()
    sample = None if t is None else link.poses.sample(t)
    assert sample is not None  # the real autopilot's telemetry still arrives
    if sample is not None:
        assert np.all(np.isfinite(sample.pose.position_ned))
        assert all(math.isfinite(v) for v in (sample.pose.roll, sample.pose.pitch, sample.pose.yaw))


def test_companion_link_keeps_its_telemetry_through_a_flood(companion_link) -> None:
    """5000 datagrams in about a second, forged as the autopilot: garbage, NaN attitudes, cut
    frames. The link stays alive, counts them, and the real autopilot's poses keep coming."""
    link, tx, addr = companion_link
    rng = np.random.default_rng(9)
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    nan_att = bytes(
        mavlink.MAVLink_attitude_message(10**9, math.nan, math.inf, 0, 0, 0, 0).pack(enc)
    )
    bad0 = link.status.counters["bad_packets"] + link.status.counters["bad_attitude"]
    t_before = link.poses.latest_time()
    for i in range(5000):
        kind = i % 3
        if kind == 0:
            p = rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8).tobytes()
        elif kind == 1:
            p = nan_att
        else:
            p = nan_att[: int(rng.integers(1, len(nan_att)))]
        try:
            tx.sendto(p, addr)
        except OSError:
            pass  # a full buffer drops it, as a real link would
        if i % 500 == 0:
            time.sleep(0.05)
    time.sleep(1.0)
    assert all(t.is_alive() for t in link._threads)
    assert link.alive()
    bad = link.status.counters["bad_packets"] + link.status.counters["bad_attitude"]
    assert bad - bad0 > 100
    t_after = link.poses.latest_time()
    assert t_before is not None and t_after is not None and t_after > t_before
    sample = link.poses.sample(t_after)
    assert sample is not None and math.isfinite(sample.pose.roll)


@pytest.mark.parametrize("end", ["sim", "companion"])
def test_a_cut_frame_does_not_swallow_the_next_datagram(end, request) -> None:
    """pymavlink parses UDP as one byte stream: a lone 0xFD byte from anyone made it wait for a
    253-byte frame built from the next real datagrams (about 12 packets lost per stray byte;
    found by the fuzz test). infotrack.mavlink.datagrams drops a cut frame when the next
    datagram comes."""
    enc = mavlink.MAVLink(None, srcSystem=1 if end == "companion" else 255, srcComponent=1)
    cut = b"\xfd"
    if end == "sim":
        _, ep, tx, addr, _ = request.getfixturevalue("sim_endpoint")
        probe = bytes(mavlink.MAVLink_timesync_message(0, 77).pack(enc))
        n0 = ep.stats.by_type.get("TIMESYNC", 0)
        for _ in range(5):
            tx.sendto(cut, addr)
            tx.sendto(probe, addr)
        for _ in range(100):
            ep.service()
            if ep.stats.by_type.get("TIMESYNC", 0) - n0 >= 5:
                break
            time.sleep(0.002)
        assert ep.stats.by_type.get("TIMESYNC", 0) - n0 == 5  # every probe arrived
    else:
        link, tx, addr = request.getfixturevalue("companion_link")
        hb = bytes(
            mavlink.MAVLink_heartbeat_message(1, 3, 0x81, 12, 4, 3).pack(enc)
        )  # as the autopilot sends it
        n0 = link.status.counters["rx_HEARTBEAT"]
        for _ in range(5):
            tx.sendto(cut, addr)
            tx.sendto(hb, addr)
        time.sleep(0.5)
        assert link.status.counters["rx_HEARTBEAT"] - n0 >= 5
