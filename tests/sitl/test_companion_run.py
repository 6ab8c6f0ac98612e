"""`companion run` end to end: `flightsim run` and the companion as two real processes over UDP
and TCP on 127.0.0.1; the companion must find the target and keep an accurate estimate."""

from __future__ import annotations

import json
import signal
import socket
from pathlib import Path

import numpy as np
import pytest

from tests.sitl.conftest import (
    ROOT,
    CompanionProcess,
    companion_args,
    errors_after_acquisition,
    free_port,
    sim_for_companion,
)

SCENARIO = ROOT / "tests" / "data" / "e2e_track.toml"


def _speed_commands(tlog: Path) -> set[float]:
    """The airspeeds of the MAV_CMD_DO_CHANGE_SPEED commands the simulator received."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog))
    out = set()
    try:
        while (m := conn.recv_match(type="COMMAND_LONG", blocking=False)) is not None:
            if m.command == mavutil.mavlink.MAV_CMD_DO_CHANGE_SPEED:
                out.add(round(m.param2, 1))
    finally:
        conn.close()
    return out


@pytest.mark.slow
@pytest.mark.e2e
def test_companion_acquires_and_tracks(sitl, tmp_path):
    mav_port, video_port = free_port(), free_port(socket.SOCK_STREAM)
    # the companion starts first and waits for the sim's heartbeat, and the sim's clock holds
    # until the companion speaks: the filter's prior then holds the car, however slowly the
    # companion starts (the car drove out of it when the sim's clock ran while it started)
    args = companion_args(mav_port, f"sim://127.0.0.1:{video_port}", SCENARIO, 65)
    comp = CompanionProcess(args, tmp_path / "companion")
    out = comp.out
    try:
        # the sim outlives the companion's 65 s; stopped by PID below
        video = ["--video-port", str(video_port)]
        sim = sim_for_companion(sitl, SCENARIO, mav_port, video, speedup=2, duration_s=200)
        rc = comp.proc.wait(timeout=120)
    finally:
        comp.stop(signal.SIGTERM, timeout_s=15)
    sim.stop()
    text = comp.log()
    assert rc == 0, text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["handed_back"] is True  # GUIDED -> LOITER on exit
    assert summary["setpoint_rate_hz"] >= 5.0
    brief = {
        k: summary.get(k)
        for k in (
            "detections",
            "frames_processed",
            "time_to_first_detection_s",
            "engagement_history",
            "counters",
        )
    }
    assert summary["detections"] >= 5, brief
    assert summary["frames_processed"] >= 400
    # the proportional controller predicts no cost: no calibration block, no figure
    assert summary["calibration"] is None and not (out / "calibration.png").exists()
    assert (out / "costs.png").exists()

    steps = [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]
    # the airspeed law: commands sent (DO_CHANGE_SPEED), none refused, and flown
    assert summary["airspeed_commands_sent"] >= 2, summary
    assert summary["counters"].get("speed_commands_refused", 0) == 0
    # the simulator's AIRSPEED_MIN / AIRSPEED_MAX (14 / 25) were read; [speed] 15-24 fits
    assert summary["autopilot_airspeed_limits_mps"] == [14.0, 25.0]
    assert summary["airspeed_range_mps"] == [15.0, 24.0]
    lo, hi = summary["airspeed_commanded_mps"]
    assert 15.0 <= lo < hi <= 24.0
    flown = [
        json.loads(x)["aircraft"]["airspeed_mps"]
        for x in (sim.out / "truth.jsonl").read_text().splitlines()
        if x.strip()
    ]
    assert min(flown) < 20.0 - 1.0 or max(flown) > 20.0 + 1.0, (min(flown), max(flown))
    # every value the law chose (each held for a control period, sent at the next setpoint)
    # reached the autopilot; the first plan may come before the engagement
    received = _speed_commands(sim.out / "flight.tlog")
    chosen = {s["airspeed_cmd"] for s in steps if s["kind"] == "plan" and s["airspeed_cmd"]}
    first = next(s["airspeed_cmd"] for s in steps if s["kind"] == "plan")
    assert len(chosen) >= 3 and chosen - {first} <= received, (sorted(chosen), sorted(received))

    errors = errors_after_acquisition(out / "steps.jsonl", sim.out / "truth.jsonl")
    # before acquisition the estimate is the prior's mean, far from a car 100+ m down the road
    assert np.sqrt(np.mean(errors**2)) <= 20.0, (np.median(errors), errors.max())
    assert {"plan", "frame"} <= {s["kind"] for s in steps}
