"""Link loss with both real processes: `companion run --engage` flies `flightsim run` in GUIDED
(both with --signing-key: the companion signs everything, nothing of it is rejected);
the companion is killed (SIGKILL, no goodbye); within 3.5 s of sim time the simulator forgets
the last setpoint and loiters where it is, as ArduPlane does.

The loiter is recognised by its centre: ArduPlane (and the bundled autopilot) orbits the
position it had when the GUIDED target timed out. The aircraft's track from 20 s after the kill
on must lie on a circle of the loiter radius about a point it passed in the first 3.5 s after
the kill; a later time-out (or no time-out) puts the centre elsewhere.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys

import numpy as np
import pytest

from flightsim.scenario import load_scenario
from infotrack.geodesy import geodetic_to_ned
from infotrack.mavlink.signing import load_signing_key
from tests.sitl.conftest import ROOT, free_port, mavlink, mavutil, recv

SCENARIO = ROOT / "tests" / "data" / "e2e_track.toml"
GUIDED = 15


@pytest.mark.slow
@pytest.mark.e2e
def test_companion_killed_sim_loiters_within_3_5_s(sitl, tmp_path) -> None:
    home = load_scenario(SCENARIO).home
    radius = load_scenario(SCENARIO).autopilot.loiter_radius_m
    comp_port, obs_port = free_port(), free_port()
    video_port = free_port(socket.SOCK_STREAM)
    key_file = tmp_path / "signing.key"  # both ends sign: the sim obeys only signed input
    key_file.write_text("link loss test passphrase\n")
    key_file.chmod(0o600)
    sim = sitl(
        str(SCENARIO), "--speedup", "2", "--duration", "150",
        "--mavlink", f"udpout:127.0.0.1:{comp_port}", f"udpin:127.0.0.1:{obs_port}",
        "--video-port", str(video_port), "--signing-key", str(key_file), name="sim",
    )  # fmt: skip
    sim.wait_ready()
    obs = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{obs_port}", source_system=255, source_component=190
    )
    obs.setup_signing(load_signing_key(key_file), sign_outgoing=True, link_id=7)
    log = (tmp_path / "companion.log").open("w")
    cmd = [
        sys.executable, "-m", "companion", "run",
        "--connect", f"udpin:127.0.0.1:{comp_port}", "--video", f"sim://127.0.0.1:{video_port}",
        "--config", str(SCENARIO), "--engage", "--out", str(tmp_path / "companion"),
        "--no-overlay", "--signing-key", str(key_file),
    ]  # fmt: skip
    comp = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    track: list[tuple[float, float, float]] = []  # (sim s, north, east)

    def sample(seconds_sim: float, t0: float) -> None:
        while True:
            m = recv(obs, "GLOBAL_POSITION_INT", 10.0)
            ned = geodetic_to_ned(m.lat / 1e7, m.lon / 1e7, m.alt / 1e3, home)
            track.append((m.time_boot_ms / 1e3, float(ned[0]), float(ned[1])))
            if m.time_boot_ms / 1e3 >= t0 + seconds_sim:
                return

    try:
        obs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        obs.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000, 0, 0, 0, 0, 0,
        )  # fmt: skip
        hb = recv(obs, "HEARTBEAT", 90.0, cond=lambda m: m.custom_mode == GUIDED)
        assert hb.custom_mode == GUIDED  # the companion engaged
        t_engaged = recv(obs, "GLOBAL_POSITION_INT").time_boot_ms / 1e3
        sample(8.0, t_engaged)  # the companion commands for a while
        comp.send_signal(signal.SIGKILL)
        comp.wait(timeout=10)
        t_kill = recv(obs, "GLOBAL_POSITION_INT").time_boot_ms / 1e3
        track.clear()
        sample(45.0, t_kill)
        mode_after = recv(obs, "HEARTBEAT").custom_mode
    finally:
        if comp.poll() is None:
            comp.kill()
            comp.wait(timeout=10)
        log.close()
        obs.close()
        assert sim.stop() == 0, sim.log()
    summary = sim.summary()["mavlink"]
    assert summary["autopilot_targets_accepted"] > 20  # the companion really flew it
    assert summary["signing"] is True
    assert summary["rejected_signature"] == 0  # the companion signed everything it sent

    t = np.array([p[0] for p in track])
    ne = np.array([p[1:] for p in track])
    late = ne[t >= t_kill + 20.0]
    early = (t >= t_kill - 0.5) & (t <= t_kill + 3.5)
    misfit = [np.max(np.abs(np.linalg.norm(late - c, axis=1) - radius)) for c in ne[early]]
    best = int(np.argmin(misfit))
    print(f"loiter centre at kill + {t[early][best] - t_kill:.1f} s, misfit {misfit[best]:.1f} m")
    assert mode_after == GUIDED  # ArduPlane stays in GUIDED, loitering
    assert misfit[best] < 15.0, misfit[best]
    # a centre from 6 s after the kill (a slow time-out) would not fit: the test can fail
    later = (t >= t_kill + 6.0) & (t <= t_kill + 7.0)
    assert min(np.max(np.abs(np.linalg.norm(late - c, axis=1) - radius)) for c in ne[later]) > 30
