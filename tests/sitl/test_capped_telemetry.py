"""`companion run` against an autopilot that holds its telemetry at 10 Hz for 120 s of sim time
(`flightsim run --max-telemetry-hz 10`: SET_MESSAGE_INTERVAL is accepted and not obeyed, as on a
capped radio link): a few rate requests at growing intervals, one warning, setpoints at their
rate, and the target found and tracked all the same."""

from __future__ import annotations

import json
import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from tests.sitl.conftest import (
    ROOT,
    CompanionProcess,
    companion_args,
    errors_after_acquisition,
    free_port,
    setpoint_sim_times,
    sim_for_companion,
)

SCENARIO = ROOT / "tests" / "data" / "e2e_track.toml"
SIM_S = 120.0


def _interval_requests(tlog: Path) -> list[float]:
    """Sim times (s) of the MAV_CMD_SET_MESSAGE_INTERVAL commands the simulator received."""
    conn = mavutil.mavlink_connection(str(tlog))
    out, boot = [], 0.0
    try:
        while (m := conn.recv_match(blocking=False)) is not None:
            if hasattr(m, "time_boot_ms") and m.get_srcComponent() == 1:  # the sim's own
                boot = m.time_boot_ms / 1000.0
            if (
                m.get_type() == "COMMAND_LONG"
                and m.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            ):
                out.append(boot)
    finally:
        conn.close()
    return out


def _reengage_after_link_loss(comp: CompanionProcess, timeout_s: float) -> int:
    """Until the companion exits: SIGUSR1 (engage again, as an operator does) whenever its
    newest step says the link was lost. On a machine loaded by other jobs the simulator itself
    stalls now and then for over 0.4 s, and the companion rightly stops commanding; the test is
    about the rates, so it is told to go on. Returns how many times it was."""
    deadline, sent = time.monotonic() + timeout_s, 0
    steps = comp.out / "steps.jsonl"
    while comp.proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.5)
        try:
            with steps.open("rb") as fh:
                fh.seek(max(0, steps.stat().st_size - 4096))
                last = fh.read().splitlines()[-1]
            state = json.loads(last).get("engagement")
        except (OSError, ValueError, IndexError):
            continue
        if state == "link_lost":
            comp.proc.send_signal(signal.SIGUSR1)
            sent += 1
            time.sleep(2.0)
    return sent


@pytest.mark.slow
@pytest.mark.e2e
def test_companion_adapts_to_telemetry_held_at_10_hz(sitl, tmp_path):
    mav_port, video_port = free_port(), free_port(socket.SOCK_STREAM)
    args = companion_args(mav_port, f"sim://127.0.0.1:{video_port}", SCENARIO, SIM_S)
    comp = CompanionProcess(args, tmp_path / "companion")
    try:
        # the sim outlives the companion; stopped by PID below
        sim = sim_for_companion(
            sitl, SCENARIO, mav_port, ["--video-port", str(video_port)],
            speedup=2, duration_s=400, extra=("--max-telemetry-hz", "10"),
        )  # fmt: skip
        reengaged = _reengage_after_link_loss(comp, timeout_s=400)
        rc = comp.proc.wait(timeout=30)
    finally:
        comp.stop(signal.SIGTERM, timeout_s=15)
    sim.stop()
    text = comp.log()
    assert rc == 0, text[-3000:]
    s = json.loads((comp.out / "summary.json").read_text())
    print(f"re-engaged {reengaged} time(s) after a simulator stall on this machine")
    rates = s["telemetry_rates"]
    # the rate obtained, recorded; at most 6 requests (each asks both streams), one warning
    assert rates["settled_hz"] is not None, rates
    assert all(8.0 <= hz <= 11.0 for hz in rates["settled_hz"].values()), rates
    assert 2 <= rates["rate_requests"] <= 6, rates
    received = _interval_requests(sim.out / "flight.tlog")
    assert len(received) == 2 * rates["rate_requests"], (received, rates)
    assert text.count("holds telemetry at") == 1, text[-3000:]
    assert s["link_counters"]["rate_warnings"] == 1
    assert s["autopilot_time_s"] >= SIM_S - 1.0
    # setpoints at their rate ([companion] setpoint_hz 10, on the autopilot's clock)
    assert s["setpoint_rate_hz"] >= 9.0, s["setpoint_rate_hz"]
    # tracking: found, and the estimate on the car after acquisition
    assert s["detections"] >= 5, s
    errors = errors_after_acquisition(comp.out / "steps.jsonl", sim.out / "truth.jsonl")
    assert np.sqrt(np.mean(errors**2)) <= 20.0, (np.median(errors), errors.max())


@pytest.mark.slow
@pytest.mark.e2e
def test_slow_telemetry_sizes_the_pose_gap_and_keeps_the_setpoint_rate(sitl, tmp_path):
    """Telemetry held at 1.5 Hz, in real time: samples 0.67 s apart, beyond the configured 0.5 s
    pose gap (no frame would get a pose unless the gap is sized to the rate) and the 0.4 s
    silence (the link would be lost between every two samples unless that is sized to the
    packet spacing); and setpoints at 10 Hz of the autopilot's clock, not the telemetry's 1.5."""
    mav_port, video_port = free_port(), free_port(socket.SOCK_STREAM)
    args = companion_args(mav_port, f"sim://127.0.0.1:{video_port}", SCENARIO, 30)
    comp = CompanionProcess(args, tmp_path / "companion")
    try:
        sim = sim_for_companion(
            sitl, SCENARIO, mav_port, ["--video-port", str(video_port)],
            speedup=1, duration_s=200, extra=("--max-telemetry-hz", "1.5"),
        )  # fmt: skip
        reengaged = _reengage_after_link_loss(comp, timeout_s=240)
        rc = comp.proc.wait(timeout=30)
    finally:
        comp.stop(signal.SIGTERM, timeout_s=15)
    sim.stop()
    assert rc == 0, comp.log()[-3000:]
    s = json.loads((comp.out / "summary.json").read_text())
    rates = s["telemetry_rates"]
    assert all(1.2 <= hz <= 1.6 for hz in rates["measured_hz"].values()), rates
    assert rates["max_pose_gap_s"] >= 2.5 / 1.6 and rates["pose_wait_s"] >= 2.0 / 1.6, rates
    # once the rate is measured (the first 2 s windows), frames get their poses; at the 0.5 s
    # gap configured, none would (the samples are 0.67 s apart)
    assert s["frames_processed"] >= 150, s["frames_processed"]
    assert rates["silence_timeout_s"] > 0.4, rates  # sized to the packet spacing
    assert s["frames_no_pose"] <= 0.5 * s["frames_processed"], s["frames_no_pose"]
    assert [h[1] for h in s["engagement_history"]][:2] == ["switching", "engaged"]
    # sparse is not silent: at the configured 0.4 s the link would be lost between most pairs
    # of samples; a simulator stall on a loaded machine may still lose it once or twice
    assert reengaged <= 2, s["engagement_history"]
    sp = setpoint_sim_times(sim.out / "flight.tlog")
    sp = sp[sp >= sp[0] + 5.0]  # engaged for a while
    assert len(sp) / (sp[-1] - sp[0]) >= 9.0, (len(sp), sp[-1] - sp[0])
