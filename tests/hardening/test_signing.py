"""MAVLink 2 signing against a real `flightsim run --signing-key`: an unsigned attitude stream
changes nothing (the same stream signed does), a replayed signed command is rejected, a forged
packet with a far-future timestamp cannot lock the rightful sender out, and the key loader."""

from __future__ import annotations

import hashlib
import logging
import math
import socket
import time

import numpy as np
import pytest

from infotrack.config import UserError
from infotrack.mavlink.signing import RateLimitedWarning, load_signing_key
from infotrack.quaternion import quaternion_from_euler
from tests.sitl.conftest import command_long, free_port, mavlink, mavutil, recv

ROLL_ONLY_MASK = 0xC6
GUIDED, LOITER = 15, 12


def _rolls(conn, seconds_sim: float) -> np.ndarray:
    """ATTITUDE roll (deg) over the next ``seconds_sim`` of sim time."""
    t0 = recv(conn, "ATTITUDE").time_boot_ms
    out = []
    while (m := recv(conn, "ATTITUDE")).time_boot_ms < t0 + seconds_sim * 1000:
        out.append(math.degrees(m.roll))
    return np.asarray(out)


def _stream(conn, roll_deg: float, seconds_wall: float) -> int:
    q = quaternion_from_euler(math.radians(roll_deg), 0.0, 0.0)
    n = 0
    end = time.monotonic() + seconds_wall
    while time.monotonic() < end:
        conn.mav.set_attitude_target_send(0, 1, 1, ROLL_ONLY_MASK, q, 0, 0, 0, 0.5)
        n += 1
        conn.recv_match(blocking=True, timeout=0.05)  # keep the input drained
    return n


@pytest.mark.e2e
def test_unsigned_stream_changes_nothing_replay_and_forged_timestamps_rejected(
    sitl, tmp_path
) -> None:
    key_file = tmp_path / "key"
    key_file.write_bytes(bytes(range(32)))
    key_file.chmod(0o600)
    key = load_signing_key(key_file)
    port = free_port()
    proc = sitl(
        "demo", "--mavlink", f"udpout:127.0.0.1:{port}", "--video-port", "-1",
        "--speedup", "2", "--signing-key", str(key_file),
    )  # fmt: skip
    signed = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    # another process's unsigned stream: its own socket, no key
    unsigned_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    plain = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
    try:
        proc.wait_ready()
        recv(signed, "HEARTBEAT", 60.0)
        sim_addr = next(iter(signed.clients))
        signed.setup_signing(key, sign_outgoing=True)
        assert command_long(signed, mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED).result == 0
        recv(signed, "HEARTBEAT", cond=lambda m: m.custom_mode == GUIDED)

        # unsigned SET_ATTITUDE_TARGET at -30 deg for 5 s wall: the plane keeps its own loiter
        q = quaternion_from_euler(math.radians(-30.0), 0.0, 0.0)
        frame = bytes(
            mavlink.MAVLink_set_attitude_target_message(
                0, 1, 1, ROLL_ONLY_MASK, q, 0, 0, 0, 0.5
            ).pack(plain)
        )
        sent_unsigned = 0
        rolls = []
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            unsigned_sock.sendto(frame, sim_addr)
            sent_unsigned += 1
            m = signed.recv_match(type="ATTITUDE", blocking=True, timeout=0.05)
            if m is not None:
                rolls.append(math.degrees(m.roll))
        assert len(rolls) > 10 and min(rolls) > -5.0  # never banked left toward -30

        # the same stream signed is flown: the test above could have failed
        _stream(signed, -30.0, 2.0)
        flown = []
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            signed.mav.set_attitude_target_send(0, 1, 1, ROLL_ONLY_MASK, q, 0, 0, 0, 0.5)
            m = signed.recv_match(type="ATTITUDE", blocking=True, timeout=0.05)
            if m is not None:
                flown.append(math.degrees(m.roll))
        assert np.median(flown) < -20.0

        # replay: a rightly signed LOITER command, captured and sent again after GUIDED
        captured: list[bytes] = []
        signed.mav.set_send_callback(lambda msg: captured.append(bytes(msg.get_msgbuf())))
        ack = command_long(signed, mavlink.MAV_CMD_DO_SET_MODE, 1, LOITER)
        signed.mav.set_send_callback(None)
        assert ack.result == 0
        loiter_frame = next(b for b in captured if len(b) > 30)
        assert command_long(signed, mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED).result == 0
        for _ in range(3):
            unsigned_sock.sendto(loiter_frame, sim_addr)  # a byte-exact copy: old timestamp
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            m = signed.recv_match(type=["HEARTBEAT", "COMMAND_ACK"], blocking=True, timeout=0.2)
            assert m is None or m.get_type() == "HEARTBEAT", m
            assert m is None or m.custom_mode == GUIDED

        # forged: our ids and link, a wrong key, a timestamp a year ahead
        forger = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        forger.signing.secret_key = b"\x07" * 32
        forger.signing.sign_outgoing = True
        forger.signing.link_id = signed.mav.signing.link_id
        forger.signing.timestamp = signed.mav.signing.timestamp + 100_000 * 3600 * 24 * 365
        bad = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 11,
                                                   0, 0, 0, 0, 0)  # fmt: skip
        unsigned_sock.sendto(bytes(bad.pack(forger)), sim_addr)
        time.sleep(0.3)
        ack = command_long(signed, mavlink.MAV_CMD_DO_SET_MODE, 1, LOITER)
        assert ack.result == 0  # the rightful stream is not locked out
    finally:
        unsigned_sock.close()
        signed.close()
        assert proc.stop() == 0, proc.log()
    s = proc.summary()["mavlink"]
    assert s["signing"] is True
    assert s["rejected_signature"] >= sent_unsigned + 3 + 1
    assert s["autopilot_targets_accepted"] > 0  # only the signed stream
    log = proc.log_path.read_text()
    warnings = [ln for ln in log.splitlines() if "unsigned, wrongly signed or replayed" in ln]
    assert 1 <= len(warnings) <= 10, len(warnings)  # rate-limited, not one per packet


def test_key_file_raw_passphrase_errors_and_world_readable_warning(tmp_path, caplog) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(b"k" * 32)
    raw.chmod(0o600)
    with caplog.at_level(logging.WARNING, logger="infotrack.mavlink.signing"):
        assert load_signing_key(raw) == b"k" * 32
    assert not caplog.records
    phrase = tmp_path / "phrase.key"
    phrase.write_text("  correct horse battery \n")
    phrase.chmod(0o644)
    with caplog.at_level(logging.WARNING, logger="infotrack.mavlink.signing"):
        assert load_signing_key(phrase) == hashlib.sha256(b"correct horse battery").digest()
    assert any("readable by others" in r.getMessage() for r in caplog.records)
    empty = tmp_path / "empty.key"
    empty.write_text(" \n")
    with pytest.raises(UserError, match="empty"):
        load_signing_key(empty)
    with pytest.raises(UserError, match=r"--signing-key .*missing.key: cannot read"):
        load_signing_key(tmp_path / "missing.key")


def test_rate_limited_warning_counts_every_event_logs_few(caplog) -> None:
    tick = [0]
    w = RateLimitedWarning(logging.getLogger("t.rl"), "bad things", interval_s=5.0,
                           clock=lambda: tick[0] * 0.01)  # fmt: skip
    with caplog.at_level(logging.WARNING, logger="t.rl"):
        for i in range(1001):  # one event every 10 ms for 10 s
            tick[0] = i
            w.note()
    assert w.total == 1001
    assert len(caplog.records) == w.logged == 3  # at 0, 5 and 10 s
    assert "500 ignored since the last report, 1001 in all" in caplog.records[-1].getMessage()
