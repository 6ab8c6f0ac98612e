"""`flightsim run --wait-for-peer`: the sim clock holds at 0, with heartbeats each wall second,
until a MAVLink peer speaks, as ArduPilot SITL waits for a connection; then it runs."""

from __future__ import annotations

import time

import pytest

from .conftest import free_port, mavutil, recv

pytestmark = pytest.mark.e2e


def test_the_clock_holds_until_a_peer_speaks(sitl) -> None:
    port = free_port()
    proc = sitl(
        "demo", "--mavlink", f"udpout:127.0.0.1:{port}", "--video-port", "-1", "--wait-for-peer"
    )
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    try:
        proc.wait_ready()
        # listen without a word for 2.5 s: heartbeats keep coming, no clock moves
        beats, clocks = 0, []
        end = time.monotonic() + 2.5
        while time.monotonic() < end:
            m = conn.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != 1:
                continue
            if m.get_type() == "HEARTBEAT":
                beats += 1
            elif hasattr(m, "time_boot_ms"):
                clocks.append(m.time_boot_ms)
        assert beats >= 2
        assert max(clocks, default=0) == 0, clocks

        conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS speaks: the flight begins
        recv(conn, "ATTITUDE", 10.0, cond=lambda m: m.time_boot_ms >= 1000)
    finally:
        conn.close()
        assert proc.stop() == 0, proc.log()
    held = proc.summary()["pacing"]["held_for_peer_s"]
    assert held >= 2.5, held
    assert "MAVLink peer heard after" in proc.log_path.read_text()
