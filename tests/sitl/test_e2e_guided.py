"""End-to-end: `flightsim run` as a real process, pymavlink over UDP on 127.0.0.1 (issue 5).

ATTITUDE asked at 50 Hz arrives at >= 45 Hz (counted on the sender's own clock, time_boot_ms);
GUIDED by MAV_CMD_DO_SET_MODE; SET_ATTITUDE_TARGET roll -20 deg (ArduPlane roll-only type_mask)
at 5 Hz: the reported roll settles to -20 +- 2 deg; streaming stops: within 3.5 s the aircraft
leaves the commanded bank and loiters (clockwise, positive bank) in GUIDED; the ACKs are
ArduPlane's. Then the tlog holds both directions and mavlogdump reads it.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from infotrack.quaternion import quaternion_from_euler

from .conftest import command_long, free_port, mavlink, mavutil, recv

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

ROLL_ONLY_MASK = 0xC6  # ignore attitude, pitch/yaw rate, throttle; roll-rate bit in use


def _attitude_until(conn, t_end_ms: int, out: list) -> None:
    """Collect (time_boot_ms, roll) of ATTITUDE messages up to sim time t_end_ms."""
    while True:
        m = recv(conn, "ATTITUDE", 10.0)
        out.append((m.time_boot_ms, m.roll))
        if m.time_boot_ms >= t_end_ms:
            return


def test_guided_attitude_loop_like_arduplane(sitl, tmp_path: Path) -> None:
    port = free_port()
    proc = sitl("demo", "--mavlink", f"udpout:127.0.0.1:{port}", "--video-port", "-1")
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    try:
        proc.wait_ready()
        hb = recv(conn, "HEARTBEAT", 60.0, cond=lambda m: m.get_srcSystem() == 1)
        assert hb.type == mavlink.MAV_TYPE_FIXED_WING
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.custom_mode == 12  # the demo scenario starts in LOITER
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED

        # In LOITER a SET_ATTITUDE_TARGET is ignored (counted in summary.json below).
        q = quaternion_from_euler(math.radians(-20.0), 0.0, 0.0)
        conn.mav.set_attitude_target_send(0, 1, 1, ROLL_ONLY_MASK, q, 0, 0, 0, 0.5)

        # ATTITUDE at 50 Hz: count what arrives over 3 s of the sender's clock.
        ack = command_long(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 20000)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        first = recv(conn, "ATTITUDE").time_boot_ms
        time.sleep(0.1)
        samples: list = []
        wall0 = time.monotonic()
        _attitude_until(conn, first + 3000, samples)
        wall = time.monotonic() - wall0
        t = np.array([s[0] for s in samples])
        in_window = t[(t > first + 200) & (t <= first + 3000)]
        rate = len(np.unique(in_window)) / 2.8
        print(f"ATTITUDE: {rate:.1f} Hz (sim clock), {len(samples) / wall:.1f} Hz (wall)")
        assert rate >= 45.0

        # Modes and ACKs as ArduPlane gives them.
        assert (
            command_long(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 99).result
            == mavlink.MAV_RESULT_FAILED
        )  # unknown custom mode
        assert (
            command_long(conn, mavlink.MAV_CMD_DO_SET_MODE, 0, 15).result
            == mavlink.MAV_RESULT_DENIED
        )  # no custom-mode flag
        conn.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 11)  # RTL
        ack = recv(conn, "COMMAND_ACK", cond=lambda m: m.command == mavlink.MAVLINK_MSG_ID_SET_MODE)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        recv(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1 and m.custom_mode == 11)
        ack = command_long(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 15)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        recv(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1 and m.custom_mode == 15)
        arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        assert command_long(conn, arm, 1).result == mavlink.MAV_RESULT_ACCEPTED  # already armed
        assert command_long(conn, arm, 0).result == mavlink.MAV_RESULT_FAILED  # in flight
        unsupported = command_long(conn, mavlink.MAV_CMD_DO_DIGICAM_CONTROL)
        assert unsupported.result == mavlink.MAV_RESULT_UNSUPPORTED

        # Stream roll -20 deg at 5 Hz for 12 s; the reported roll settles to -20 +- 2 deg.
        samples = []
        for _ in range(60):
            last_sent_ms = samples[-1][0] if samples else 0  # sim time at the send (+ latency)
            conn.mav.set_attitude_target_send(0, 1, 1, ROLL_ONLY_MASK, q, 0, 0, 0, 0.5)
            deadline = time.monotonic() + 0.2
            while time.monotonic() < deadline:
                m = conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.05)
                if m is not None:
                    samples.append((m.time_boot_ms, m.roll))
        t = np.array([s[0] for s in samples])
        roll = np.degrees([s[1] for s in samples])
        settled = roll[t >= t[-1] - 4000]
        print(f"roll over the last 4 s: {settled.min():.2f} .. {settled.max():.2f} deg")
        assert settled.size > 100
        assert np.all(np.abs(settled + 20.0) <= 2.0)

        # Stop streaming: within 3.5 s the target is forgotten and the plane loiters (GUIDED).
        after: list = []
        _attitude_until(conn, last_sent_ms + 10000, after)
        t = np.array([s[0] for s in after]) - last_sent_ms
        roll = np.degrees([s[1] for s in after])
        marks = {ms: round(float(np.interp(ms, t, roll)), 1) for ms in (2900, 3100, 3300, 3500)}
        print(f"roll after the last target (ms: deg): {marks}")
        assert np.all(np.abs(roll[t <= 2500] + 20.0) <= 3.0)  # still obeyed before the timeout
        assert roll[(t > 3400) & (t <= 3500)].max() > -15.0  # leaving the bank by 3.5 s
        assert np.all(roll[t >= 6000] > 5.0)  # clockwise loiter (ArduPlane's default direction)
        hb = recv(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
        assert hb.custom_mode == 15
    finally:
        conn.close()
        assert proc.stop() == 0, proc.log()

    summary = proc.summary()
    assert summary["mavlink"]["attitude_targets_ignored"] >= 1  # the one sent in LOITER
    assert summary["mavlink"]["attitude_targets"] >= 61
    tlog = proc.out / "flight.tlog"
    seen = set()
    log = mavutil.mavlink_connection(str(tlog))
    while (m := log.recv_match()) is not None:
        seen.add((m.get_type(), m.get_srcSystem()))
    assert {("HEARTBEAT", 1), ("ATTITUDE", 1), ("COMMAND_ACK", 1)} <= seen  # sent
    assert {("COMMAND_LONG", 255), ("SET_ATTITUDE_TARGET", 255), ("SET_MODE", 255)} <= seen
    dump = Path(sys.executable).with_name("mavlogdump.py")
    out = subprocess.run(
        [sys.executable, str(dump), "--types", "COMMAND_ACK", str(tlog)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("COMMAND_ACK") >= 8
