"""`companion run` pointing the simulator's gimbal over the MAVLink Gimbal Protocol v2: two real
processes over UDP/TCP on 127.0.0.1. Engaged, look-at commands go out at their rate, the
simulator obeys every one and its gimbal leaves the nadir, every frame is placed on a reported
gimbal attitude and the car is found; advisory, not one gimbal command is sent."""

from __future__ import annotations

import json
import signal
import socket

import pytest

from tests.sitl.conftest import ROOT, CompanionProcess, companion_args, free_port, sim_for_companion

SCENARIO = ROOT / "tests" / "data" / "e2e_gimbal.toml"


def _fly(sitl, tmp_path, engage: bool, duration_s: float) -> tuple[dict, dict, list[dict]]:
    mav_port, video_port = free_port(), free_port(socket.SOCK_STREAM)
    args = companion_args(
        mav_port, f"sim://127.0.0.1:{video_port}", SCENARIO, duration_s, engage=engage
    )
    comp = CompanionProcess(args, tmp_path / "companion")
    try:
        video = ["--video-port", str(video_port)]
        sim = sim_for_companion(sitl, SCENARIO, mav_port, video, speedup=2, duration_s=200)
        rc = comp.proc.wait(timeout=120)
    finally:
        comp.stop(signal.SIGTERM, timeout_s=15)
    sim.stop()
    assert rc == 0, comp.log()[-3000:]
    summary = json.loads((comp.out / "summary.json").read_text())
    truth = [json.loads(x) for x in (sim.out / "truth.jsonl").read_text().splitlines()]
    return summary, sim.summary(), truth


@pytest.mark.e2e
def test_engaged_the_companion_points_the_gimbal_and_tracks(sitl, tmp_path):
    s, sim, truth = _fly(sitl, tmp_path, engage=True, duration_s=50)
    sent = s["link_counters"].get("gimbal_commands", 0)
    engaged_s = s["engagement_history"][-1][0] - s["engagement_history"][1][0]
    assert sent >= 0.8 * 5.0 * 2.0 * engaged_s, (sent, engaged_s)  # 5 Hz of sim time, at 2x
    gimbal = sim["mavlink"]["gimbal"]
    assert gimbal["messages_obeyed"] == sent, gimbal
    assert gimbal["malformed"] == 0 and gimbal["messages_ignored"] == 0
    assert max(r["gimbal"]["pitch"] for r in truth) > -1.3  # it left the nadir (-pi / 2)
    assert s["link_counters"]["rx_GIMBAL_MANAGER_INFORMATION"] >= 1
    assert s["counters"].get("frames_no_gimbal", 0) <= 0.02 * s["frames_received"]
    assert s["detections"] >= 5, {k: s[k] for k in ("detections", "frames_processed", "counters")}


@pytest.mark.e2e
def test_advisory_the_companion_sends_no_gimbal_command(sitl, tmp_path):
    s, sim, truth = _fly(sitl, tmp_path, engage=False, duration_s=20)
    assert s["link_counters"].get("gimbal_commands", 0) == 0
    gimbal = sim["mavlink"]["gimbal"]
    assert gimbal["messages_obeyed"] == 0 and gimbal["commands_accepted"] == 0, gimbal
    assert all(r["gimbal"]["pitch"] == pytest.approx(-1.5707963) for r in truth)
    assert s["frames_processed"] >= 100  # the frames were placed on the reported attitude
