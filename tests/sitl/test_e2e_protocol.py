"""End-to-end protocol checks on a real `flightsim run` (UDP and TCP links on 127.0.0.1).

Parameters, stream control (SRn_ params, REQUEST_DATA_STREAM, SET/GET_MESSAGE_INTERVAL),
REQUEST_MESSAGE, TIMESYNC, FTP NAK, mission count, DO_REPOSITION and GUIDED_CHANGE_HEADING,
garbage on the link, signing, and one-line user errors.
"""

from __future__ import annotations

import math
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from flightsim.scenario import load_scenario
from infotrack.geodesy import geodetic_to_ned

from .conftest import ROOT, command_long, free_port, mavlink, mavutil, recv

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def _times(conn, kind: str, n: int, after_ms: float = 0.0) -> np.ndarray:
    """time_boot_ms of the next n messages of a kind stamped after ``after_ms``."""
    return np.array(
        [recv(conn, kind, cond=lambda m: m.time_boot_ms > after_ms).time_boot_ms for _ in range(n)],
        float,
    )


def _from_sim(m) -> bool:
    return m.get_srcSystem() == 1


def test_protocols_over_udp_and_tcp(sitl) -> None:
    udp, tcp = free_port(), free_port(socket.SOCK_STREAM)
    proc = sitl(
        "demo",
        "--mavlink",
        f"udpout:127.0.0.1:{udp}",
        "--mavlink",
        f"tcpin:127.0.0.1:{tcp}",
        "--video-port",
        "-1",
        "--speedup",
        "4",
    )
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{udp}", source_system=255, source_component=190
    )
    proc.wait_ready()
    tconn = mavutil.mavlink_connection(
        f"tcp:127.0.0.1:{tcp}", source_system=254, source_component=190
    )
    try:
        recv(conn, "HEARTBEAT", 60.0, cond=_from_sim)
        assert recv(tconn, "HEARTBEAT", 30.0, cond=_from_sim).custom_mode == 12

        # Parameter protocol: the whole list, with consistent count and indices.
        conn.mav.param_request_list_send(1, 1)
        first = recv(conn, "PARAM_VALUE")
        values = {first.param_index: first}
        while len(values) < first.param_count:
            m = recv(conn, "PARAM_VALUE")
            assert m.param_count == first.param_count
            values[m.param_index] = m
        names = {m.param_id for m in values.values()}
        assert {"SYSID_THISMAV", "SR0_EXTRA1", "SR1_POSITION", "WP_LOITER_RAD"} <= names
        conn.mav.param_request_read_send(1, 1, b"SYSID_THISMAV", -1)
        assert (
            recv(conn, "PARAM_VALUE", cond=lambda m: m.param_id == "SYSID_THISMAV").param_value == 1
        )

        # SR0_EXTRA1 = 10 Hz sets ATTITUDE on link 0 only; link 1 keeps its 4 Hz.
        now = recv(conn, "ATTITUDE").time_boot_ms
        conn.mav.param_set_send(1, 1, b"SR0_EXTRA1", 10.0, mavlink.MAV_PARAM_TYPE_INT16)
        echo = recv(conn, "PARAM_VALUE", cond=lambda m: m.param_id == "SR0_EXTRA1")
        assert echo.param_value == 10.0
        assert np.mean(np.diff(_times(conn, "ATTITUDE", 12, now + 1000))) == pytest.approx(
            100, abs=3
        )
        assert np.mean(np.diff(_times(tconn, "ATTITUDE", 9))) == pytest.approx(250, abs=6)

        # REQUEST_DATA_STREAM and SET/GET_MESSAGE_INTERVAL.
        now = recv(conn, "ATTITUDE").time_boot_ms
        conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 2, 1)
        assert np.mean(
            np.diff(_times(conn, "GLOBAL_POSITION_INT", 5, now + 1000))
        ) == pytest.approx(500, abs=6)
        vfr = mavlink.MAVLINK_MSG_ID_VFR_HUD
        assert command_long(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, vfr, -1).result == 0
        conn.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, vfr, 0, 0, 0, 0, 0, 0
        )
        answer = recv(conn, "MESSAGE_INTERVAL")  # comes before the ACK, as in ArduPilot
        assert (answer.message_id, answer.interval_us) == (vfr, -1)
        assert recv(conn, "COMMAND_ACK").result == mavlink.MAV_RESULT_ACCEPTED
        time.sleep(0.5)
        while conn.recv_match(blocking=False) is not None:
            pass
        t_end = recv(conn, "ATTITUDE").time_boot_ms + 3000
        while (m := recv(conn, ["ATTITUDE", "VFR_HUD"])).get_type() != "ATTITUDE" or (
            m.time_boot_ms < t_end
        ):
            assert m.get_type() != "VFR_HUD", "VFR_HUD still streamed after interval -1"
        assert recv(tconn, "VFR_HUD", 10.0)  # the other link still has it
        bad = command_long(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)
        assert bad.result == mavlink.MAV_RESULT_FAILED  # unknown id, as ArduPilot

        # REQUEST_MESSAGE, AUTOPILOT_VERSION, HOME_POSITION, TIMESYNC, FTP, missions.
        ack = command_long(
            conn, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        )
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        ver = recv(conn, "AUTOPILOT_VERSION")
        assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        assert not ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
        assert command_long(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, 9999).result == 4  # FAILED
        home = load_scenario("demo").home
        command_long(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        hp = recv(conn, "HOME_POSITION")
        assert hp.latitude == round(home.lat_deg * 1e7) and hp.altitude == round(home.alt_m * 1e3)
        boot = recv(conn, "ATTITUDE").time_boot_ms
        conn.mav.timesync_send(0, 123456789)
        ts = recv(conn, "TIMESYNC", cond=lambda m: m.ts1 == 123456789 and m.tc1 != 0)
        assert abs(ts.tc1 / 1e6 - boot) < 2000  # the endpoint's clock is sim time in ns
        ftp = bytearray(251)
        struct.pack_into("<HBBBBBBI", ftp, 0, 41, 0, 4, 10, 0, 0, 0, 0)  # OpenFileRO
        ftp[12:22] = b"@PARAM/x.p"
        conn.mav.file_transfer_protocol_send(0, 1, 1, list(ftp))
        nak = bytes(recv(conn, "FILE_TRANSFER_PROTOCOL").payload)
        seq, _, opcode, size, req = struct.unpack_from("<HBBBB", nak)
        assert (seq, opcode, size, req, nak[12]) == (42, 129, 1, 4, 10)  # NAK FileNotFound
        conn.mav.mission_request_list_send(1, 1, 0)
        assert recv(conn, "MISSION_COUNT").count == 0

        # Garbage on the link is counted and skipped; the endpoint keeps answering.
        sim_addr = next(iter(conn.clients))
        for junk in (b"\xfd\x09garbage-garbage", b"\xfe\x05\x00\x01\x01\x00xxxxxxx", b"\x00" * 40):
            conn.port.sendto(junk, sim_addr)
        assert command_long(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 15).result == 0

        # DO_REPOSITION (COMMAND_INT, in GUIDED): loiter about the point, at the given radius.
        target_ne = np.array([350.0, 50.0])
        lat, lon = (
            home.lat_deg + math.degrees(target_ne[0] / home.metres_per_radian()[0]),
            home.lon_deg + math.degrees(target_ne[1] / home.metres_per_radian()[1]),
        )
        conn.mav.command_int_send(
            1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_DO_REPOSITION,
            0, 0, -1, 0, 120.0, 0, round(lat * 1e7), round(lon * 1e7), 140.0,
        )  # fmt: skip
        ack = recv(conn, "COMMAND_ACK", cond=lambda m: m.command == mavlink.MAV_CMD_DO_REPOSITION)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        t0 = recv(conn, "GLOBAL_POSITION_INT").time_boot_ms
        dist, alt = [], []
        while True:
            m = recv(conn, "GLOBAL_POSITION_INT")
            if m.time_boot_ms > t0 + 60000:
                ned = geodetic_to_ned(m.lat / 1e7, m.lon / 1e7, m.alt / 1e3, home)
                dist.append(float(np.hypot(*(ned[:2] - target_ne))))
                alt.append(m.relative_alt / 1e3)
            if m.time_boot_ms > t0 + 80000:
                break
        print(f"reposition orbit radius {min(dist):.0f}..{max(dist):.0f} m, alt {np.mean(alt):.0f}")
        assert 95.0 < min(dist) and max(dist) < 145.0
        assert abs(np.mean(alt) - 140.0) < 10.0

        # GUIDED_CHANGE_HEADING: holds the heading; outside GUIDED it FAILED, bad heading DENIED.
        heading = mavlink.MAV_CMD_GUIDED_CHANGE_HEADING
        assert command_long(conn, heading, 1, 400.0, 2.0).result == mavlink.MAV_RESULT_DENIED
        assert command_long(conn, heading, 1, 270.0, 3.0).result == mavlink.MAV_RESULT_ACCEPTED
        t0 = recv(conn, "ATTITUDE").time_boot_ms
        yaws = []
        while (m := recv(conn, "ATTITUDE")).time_boot_ms < t0 + 40000:
            if m.time_boot_ms > t0 + 30000:
                yaws.append(math.degrees(m.yaw) % 360.0)
        assert np.all(np.abs(np.array(yaws) - 270.0) < 8.0)

        # DO_CHANGE_SPEED (airspeed) in GUIDED: flown; outside AIRSPEED_MIN/MAX FAILED; a ground
        # speed DENIED; the mode change to LOITER restores the cruise airspeed (16 m/s).
        speed = mavlink.MAV_CMD_DO_CHANGE_SPEED
        assert command_long(conn, speed, 0, 40.0, -1).result == mavlink.MAV_RESULT_FAILED
        assert command_long(conn, speed, 1, 18.0, -1).result == mavlink.MAV_RESULT_DENIED
        assert command_long(conn, speed, 0, 21.0, -1).result == mavlink.MAV_RESULT_ACCEPTED
        assert command_long(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, vfr, 250000).result == 0

        def airspeeds(from_ms: int, to_ms: int) -> list[float]:
            out, t = [], 0
            while t < to_ms:
                m = recv(conn, ["ATTITUDE", "VFR_HUD"])
                if m.get_type() == "ATTITUDE":
                    t = m.time_boot_ms
                elif t > from_ms:
                    out.append(m.airspeed)
            return out

        t0 = recv(conn, "ATTITUDE").time_boot_ms
        fast = airspeeds(t0 + 25000, t0 + 30000)
        assert fast and abs(np.mean(fast) - 21.0) < 0.7
        assert command_long(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 12).result == 0
        t0 = recv(conn, "ATTITUDE").time_boot_ms
        cruise = airspeeds(t0 + 30000, t0 + 35000)
        print(f"airspeed commanded 21: {np.mean(fast):.1f}; after LOITER {np.mean(cruise):.1f}")
        assert cruise and abs(np.mean(cruise) - 16.0) < 0.7
        assert command_long(conn, heading, 1, 90.0, 2.0).result == mavlink.MAV_RESULT_FAILED
        reposition = mavlink.MAV_CMD_DO_REPOSITION
        assert command_long(conn, reposition, -1, 0, 0, 0, lat, lon, 0).result == 4  # FAILED
    finally:
        conn.close()
        tconn.close()
        assert proc.stop() == 0, proc.log()
    summary = proc.summary()["mavlink"]
    assert summary["bad_packets"] >= 2
    assert summary["by_type"]["COMMAND_LONG"] >= 10


def test_signing_rejects_unsigned_and_wrongly_signed(sitl, tmp_path) -> None:
    key_file = tmp_path / "key.txt"
    key_file.write_text("a passphrase for the test\n")
    from infotrack.mavlink.signing import load_signing_key

    key = load_signing_key(key_file)
    port = free_port()
    proc = sitl(
        "demo", "--mavlink", f"udpout:127.0.0.1:{port}", "--video-port", "-1",
        "--speedup", "4", "--signing-key", str(key_file),
    )  # fmt: skip
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    try:
        proc.wait_ready()
        recv(conn, "HEARTBEAT", 60.0)  # our side has no key yet: pymavlink accepts signed input
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0)
        conn.setup_signing(b"\x01" * 32, sign_outgoing=True)  # the wrong key
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0)
        conn.setup_signing(key, sign_outgoing=True)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:  # neither was obeyed nor answered
            m = conn.recv_match(type=["COMMAND_ACK", "HEARTBEAT"], blocking=True, timeout=0.2)
            assert m is None or (m.get_type() == "HEARTBEAT" and m.custom_mode == 12)
        ack = command_long(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 15)  # rightly signed
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        recv(conn, "HEARTBEAT", cond=lambda m: m.custom_mode == 15)
    finally:
        conn.close()
        assert proc.stop() == 0, proc.log()
    summary = proc.summary()["mavlink"]
    assert summary["signing"] is True
    assert summary["rejected_signature"] == 2


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["no-such-scenario.toml"], "no-such-scenario.toml"),
        (["demo", "--speedup", "0"], "--speedup"),
        (["demo", "--mavlink", "carrier-pigeon"], "--mavlink"),
        (["demo", "--signing-key", "/nonexistent/key"], "--signing-key"),
    ],
)
def test_user_errors_are_one_line_exit_2(args: list[str], needle: str, tmp_path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "flightsim", "run", *args, "--out", str(tmp_path / "o")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], out.stderr
