"""End-to-end: the Gimbal Protocol v2 of `flightsim run` (demo-gimbal) over real UDP (issue 22).

pymavlink on 127.0.0.1 asks for the gimbal manager's and device's information, streams
GIMBAL_DEVICE_ATTITUDE_STATUS at 20 Hz, points the gimbal by MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
(COMMAND_LONG and COMMAND_INT) and GIMBAL_MANAGER_SET_PITCHYAW and sees the reported attitude move
no faster than the rate limits (on the sender's clock) and settle on the target; the frame stream's
headers and truth.jsonl carry the same angles, and the footprint they give moves with them.
Requests ArduPilot refuses are ACKed as refused and counted in summary.json. Without a gimbal
the simulator answers none of it.
"""

from __future__ import annotations

import json
import math
import socket
import time

import numpy as np
import pytest

from camera.geometry import Pose
from camera.gimbal import GimbalAttitude
from flightsim.scenario import load_scenario
from infotrack.frame_wire import read_frame
from infotrack.quaternion import euler_from_quaternion

from .conftest import command_long, free_port, mavlink, mavutil, recv

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

NAN = math.nan
RATE_MAX_DPS = 60.0  # demo-gimbal's pitch and yaw rate limits
PITCHYAW = mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW


def pitch_yaw_deg(m) -> tuple[float, float]:
    _, pitch, yaw = euler_from_quaternion(m.q)
    return math.degrees(pitch), math.degrees(yaw)


def status_until(conn, cond, timeout_s: float = 20.0) -> list:
    """GIMBAL_DEVICE_ATTITUDE_STATUS messages up to the first that meets ``cond``."""
    out = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = recv(conn, "GIMBAL_DEVICE_ATTITUDE_STATUS", 5.0)
        out.append(m)
        if cond(m):
            return out
    raise AssertionError(f"gimbal never got there; last {pitch_yaw_deg(out[-1])}")


def near(pitch: float, yaw: float, tol: float = 0.5):
    def ok(m) -> bool:
        p, y = pitch_yaw_deg(m)
        return abs(p - pitch) < tol and abs(y - yaw) < tol

    return ok


def assert_rate_limited(samples: list) -> None:
    """Between consecutive reports (sender's clock) no axis moved faster than its limit."""
    t = np.array([m.time_boot_ms for m in samples]) / 1000.0
    py = np.array([pitch_yaw_deg(m) for m in samples])
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, py = t[keep], py[keep]
    rates = np.abs(np.diff(py, axis=0)) / np.diff(t)[:, None]
    assert rates.max() <= RATE_MAX_DPS * 1.01 + 0.5, rates.max()
    assert rates.max() > RATE_MAX_DPS * 0.5  # it did slew, at a good part of the limit


def command_int(conn, command: int, p: list[float], x: int, y: int, z: float):
    conn.mav.command_int_send(1, 1, 0, command, 0, 0, *p, x, y, z)
    return recv(conn, "COMMAND_ACK", 10.0, cond=lambda m: m.command == command)


def test_gimbal_protocol_against_the_sim(sitl) -> None:
    port = free_port()
    proc = sitl(
        "demo-gimbal", "--vehicle", "kinematic", "--mavlink", f"udpout:127.0.0.1:{port}",
        "--video-port", "0", "--record",
    )  # fmt: skip
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    frames = None
    try:
        ready = proc.wait_ready()
        recv(conn, "HEARTBEAT", 60.0, cond=lambda m: m.get_srcSystem() == 1)
        vport = int(ready["video"].rsplit(":", 1)[1])
        frames = socket.create_connection(("127.0.0.1", vport), timeout=10.0)

        # information on request, from the autopilot (component 1) for gimbal device 1
        ack = command_long(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, 280)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        info = recv(conn, "GIMBAL_MANAGER_INFORMATION")
        assert (info.get_srcSystem(), info.get_srcComponent(), info.gimbal_device_id) == (1, 1, 1)
        assert math.degrees(info.pitch_min) == pytest.approx(-90.0)
        assert math.degrees(info.pitch_max) == pytest.approx(30.0)
        assert info.cap_flags & mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
        assert command_long(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, 283).result == 0
        dev = recv(conn, "GIMBAL_DEVICE_INFORMATION")
        assert dev.gimbal_device_id == 1 and math.degrees(dev.yaw_max) == pytest.approx(180.0)

        # the attitude stream at 20 Hz; it starts looking straight down
        ack = command_long(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 285, 50000)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        first = recv(conn, "GIMBAL_DEVICE_ATTITUDE_STATUS")
        assert first.flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
        assert pitch_yaw_deg(first)[0] == pytest.approx(-90.0, abs=0.5)

        # point it: pitch -30, yaw 40 right of the nose (COMMAND_LONG, rates unused)
        ack = command_long(conn, PITCHYAW, -30, 40, NAN, NAN, 0, 0, 0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        moved = status_until(conn, near(-30.0, 40.0))
        assert_rate_limited(moved)
        t_there = moved[-1].time_boot_ms

        # the frames taken since carry the same angles, and so does truth.jsonl
        while True:
            header, _ = read_frame(frames)
            if header.timestamp_us >= (t_there + 500) * 1000:
                break
        assert header.gimbal is not None and not header.gimbal.yaw_in_earth_frame
        assert math.degrees(header.gimbal.pitch) == pytest.approx(-30.0, abs=0.5)
        assert math.degrees(header.gimbal.yaw) == pytest.approx(40.0, abs=0.5)
        frame_time_s = header.timestamp_us / 1e6

        # COMMAND_INT, earth frame (yaw lock): 60 down toward north-east
        ack = command_int(conn, PITCHYAW, [-60, 45, NAN, NAN], 16, 0, 0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED

        def north_east(m) -> bool:  # the earth-frame yaw is the reported one plus delta_yaw
            pitch, yaw = pitch_yaw_deg(m)
            earth = yaw + math.degrees(m.delta_yaw)
            return abs(pitch + 60.0) < 0.5 and abs(math.remainder(earth - 45.0, 360.0)) < 3.0

        locked = status_until(conn, north_east)
        assert not locked[-1].flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME

        # out of range: clamped as ArduPilot (pitch to +30)
        assert command_long(conn, PITCHYAW, 80, 0, NAN, NAN, 0, 0, 0).result == 0
        status_until(conn, near(30.0, 0.0))

        # the message form (radians): straight down again
        conn.mav.gimbal_manager_set_pitchyaw_send(1, 1, 0, 0, -math.pi / 2, 0.0, NAN, NAN)
        status_until(conn, near(-90.0, 0.0))

        # refused: half a pair, another device, NaN flags, infinity, both frames
        refused = [
            (command_long(conn, PITCHYAW, -10, NAN, NAN, NAN, 0, 0, 0), mavlink.MAV_RESULT_FAILED),
            (command_long(conn, PITCHYAW, -10, 0, NAN, NAN, 0, 0, 5), mavlink.MAV_RESULT_FAILED),
            (command_long(conn, PITCHYAW, -10, 0, NAN, NAN, NAN, 0, 0), mavlink.MAV_RESULT_DENIED),
            (
                command_long(conn, PITCHYAW, math.inf, 0, NAN, NAN, 0, 0, 0),
                mavlink.MAV_RESULT_DENIED,
            ),
            (command_long(conn, PITCHYAW, -10, 0, NAN, NAN, 96, 0, 0), mavlink.MAV_RESULT_DENIED),
        ]
        assert [a.result for a, _ in refused] == [want for _, want in refused]
        # ignored messages (no ACK): angles and rates together, another device
        conn.mav.gimbal_manager_set_pitchyaw_send(1, 1, 0, 0, -0.2, 0.0, 0.1, 0.1)
        conn.mav.gimbal_manager_set_pitchyaw_send(1, 1, 0, 3, -0.2, 0.0, NAN, NAN)

        # primary control: the sender takes it, the status says so
        ack = command_long(conn, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        status = recv(conn, "GIMBAL_MANAGER_STATUS", cond=lambda m: m.primary_control_sysid)
        assert (status.primary_control_sysid, status.primary_control_compid) == (255, 190)
        last = recv(conn, "GIMBAL_DEVICE_ATTITUDE_STATUS")
        assert pitch_yaw_deg(last)[0] == pytest.approx(-90.0, abs=0.5)  # the ignored did nothing
    finally:
        if frames is not None:
            frames.close()
        conn.close()
    assert proc.stop() == 0

    g = proc.summary()["mavlink"]["gimbal"]
    assert g["commands_refused"] == len(refused)
    assert g["commands_accepted"] == 4  # two pitch/yaw, one clamped, one configure
    assert g["messages_obeyed"] == 1 and g["messages_ignored"] == 2
    assert g["malformed"] == 5  # half pair, NaN flags, infinity, both frames, angles and rates

    # truth.jsonl at the frame's exposure holds the header's angles; the footprint they give is
    # ahead and to the right, where a levelled nadir camera's would be under the aircraft
    truth = [json.loads(x) for x in (proc.out / "truth.jsonl").read_text().splitlines()]
    rec = min(truth, key=lambda r: abs(r["time_s"] - frame_time_s))
    assert math.degrees(rec["gimbal"]["pitch"]) == pytest.approx(-30.0, abs=0.5)
    a = rec["aircraft"]
    pose = Pose(a["position_ned"], a["roll"], a["pitch"], a["yaw"])
    cam = load_scenario("demo-gimbal").camera
    centre = np.array([[(cam.width - 1) / 2.0, (cam.height - 1) / 2.0]])
    seen = pose.with_gimbal(GimbalAttitude(header.gimbal.pitch, header.gimbal.yaw))
    ground, ok = cam.back_project(seen, centre)
    nadir, _ = cam.back_project(pose.with_gimbal(GimbalAttitude(-math.pi / 2, 0.0)), centre)
    rel = ground[0] - np.asarray(a["position_ned"][:2])
    alt = -a["position_ned"][2]
    assert bool(ok[0])
    assert np.hypot(*rel) == pytest.approx(alt / math.tan(math.radians(30.0)), rel=0.02)
    bearing = math.degrees(math.atan2(rel[1], rel[0]) - a["yaw"])
    assert math.remainder(bearing - 40.0, 360.0) == pytest.approx(0.0, abs=1.0)
    assert np.hypot(*(nadir[0] - np.asarray(a["position_ned"][:2]))) < 1e-6
    rows = (proc.out / "frames.csv").read_text().splitlines()
    assert rows[0] == "seq,time_us,gimbal_pitch_rad,gimbal_yaw_rad"
    assert len(rows) > 10 and len(rows[-1].split(",")) == 4


def test_without_a_gimbal_none_of_it_is_answered(sitl) -> None:
    port = free_port()
    proc = sitl(
        "demo", "--vehicle", "kinematic", "--mavlink", f"udpout:127.0.0.1:{port}",
        "--video-port", "-1",
    )  # fmt: skip
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    try:
        proc.wait_ready()
        recv(conn, "HEARTBEAT", 60.0, cond=lambda m: m.get_srcSystem() == 1)
        for msg_id in (280, 281, 283, 285):
            ack = command_long(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id)
            assert ack.result == mavlink.MAV_RESULT_FAILED
            ack = command_long(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 50000)
            assert ack.result == mavlink.MAV_RESULT_FAILED
        ack = command_long(conn, PITCHYAW, -30, 40, NAN, NAN, 0, 0, 0)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
        ack = command_long(conn, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
        with pytest.raises(AssertionError):
            recv(conn, ["GIMBAL_DEVICE_ATTITUDE_STATUS", "GIMBAL_MANAGER_STATUS"], 3.0)
    finally:
        conn.close()
    assert proc.stop() == 0
    assert proc.summary()["mavlink"]["gimbal"] is None


def test_mavsdk_gimbal_plugin_moves_the_sims_gimbal(sitl) -> None:
    """MAVSDK (native v4: take_control, set_angles, set_angular_rates, release_control; it has no
    set_pitch_and_yaw) finds the gimbal from GIMBAL_MANAGER_INFORMATION and points it; a pymavlink
    observer on the TCP link sees the gimbal's own reports."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.gimbal import ControlMode, Gimbal, GimbalMode, SendMode

    udp, tcp = free_port(), free_port(socket.SOCK_STREAM)
    proc = sitl(
        "demo-gimbal", "--vehicle", "kinematic", "--mavlink", f"udpout:127.0.0.1:{udp}",
        "--mavlink", f"tcpin:127.0.0.1:{tcp}", "--video-port", "-1",
    )  # fmt: skip
    proc.wait_ready()
    observer = mavutil.mavlink_connection(
        f"tcp:127.0.0.1:{tcp}", source_system=250, source_component=190
    )
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        recv(observer, "HEARTBEAT", 60.0)
        command_long(observer, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 285, 50000)
        assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{udp}")) == 0
        system = sdk.first_autopilot(30.0)
        assert system is not None
        gimbal = Gimbal(system)
        deadline = time.monotonic() + 20.0
        while not gimbal.gimbal_list().gimbals:
            assert time.monotonic() < deadline, "MAVSDK found no gimbal"
            time.sleep(0.2)
        item = gimbal.gimbal_list().gimbals[0]
        assert (item.gimbal_manager_component_id, item.gimbal_device_id) == (1, 1)
        gid = item.gimbal_id

        gimbal.take_control(gid, ControlMode.PRIMARY)
        status = recv(observer, "GIMBAL_MANAGER_STATUS", cond=lambda m: m.primary_control_sysid)
        assert status.primary_control_compid == 190  # MAVSDK's ground-station component

        gimbal.set_angles(gid, 0.0, -30.0, 40.0, GimbalMode.YAW_FOLLOW, SendMode.ONCE)
        assert_rate_limited(status_until(observer, near(-30.0, 40.0)))
        deadline = time.monotonic() + 10.0  # MAVSDK's view: its own (1 Hz) attitude stream
        while abs(gimbal.get_attitude(gid).euler_angle_forward.pitch_deg + 30.0) > 0.5:
            assert time.monotonic() < deadline, gimbal.get_attitude(gid)
            time.sleep(0.1)
        assert gimbal.get_attitude(gid).euler_angle_forward.yaw_deg == pytest.approx(40.0, abs=0.5)

        gimbal.set_angular_rates(gid, 0.0, -20.0, 0.0, GimbalMode.YAW_FOLLOW, SendMode.ONCE)
        status_until(observer, near(-90.0, 40.0))  # rates drive it down to the pitch limit

        gimbal.set_angles(gid, 0.0, -45.0, 90.0, GimbalMode.YAW_LOCK, SendMode.ONCE)

        def east(m) -> bool:
            pitch, yaw = pitch_yaw_deg(m)
            earth = yaw + math.degrees(m.delta_yaw)
            return abs(pitch + 45.0) < 0.5 and abs(math.remainder(earth - 90.0, 360.0)) < 3.0

        status_until(observer, east)

        gimbal.release_control(gid)
        recv(observer, "GIMBAL_MANAGER_STATUS", cond=lambda m: m.primary_control_sysid == 0)
    finally:
        sdk.destroy()
        observer.close()
        assert proc.stop() == 0, proc.log()
    g = proc.summary()["mavlink"]["gimbal"]
    assert g["commands_refused"] == 0 and g["malformed"] == 0
    assert g["commands_accepted"] + g["messages_obeyed"] >= 5
