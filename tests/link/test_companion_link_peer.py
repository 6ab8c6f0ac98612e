"""`companion run` against a scripted autopilot peer: PX4 offboard sequence, advisory mode,
release on a pilot's mode change, heartbeat loss and re-engagement."""

from __future__ import annotations

import json
import signal
import socket
import time
from pathlib import Path

import numpy as np

from tests.link.fake_autopilot import PX4_HOLD, PX4_OFFBOARD, FakeAutopilot
from tests.sitl.conftest import CompanionProcess

ROOT = Path(__file__).resolve().parents[2]
ARDUPILOT, PX4 = 3, 12


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_companion(port: int, video: Path, out: Path, *extra: str) -> CompanionProcess:
    args = ["--connect", f"udpin:127.0.0.1:{port}", "--video", str(video), "--no-overlay"]
    return CompanionProcess([*args, *extra], out)


def finish(comp: CompanionProcess) -> dict:
    """Stop the companion cleanly (SIGINT) and return its summary; it must exit 0."""
    assert comp.stop() == 0, comp.log()
    return comp.summary()


def _rate(times: list[float]) -> float:
    return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0


def _wait(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return False


def test_px4_streams_setpoints_before_and_after_offboard(tmp_path, video):
    port = _free_udp_port()
    ap = FakeAutopilot(port, PX4, PX4_HOLD)
    comp = start_companion(port, video, tmp_path / "px4", "--engage")
    try:
        assert _wait(lambda: ap.custom_mode == PX4_OFFBOARD, 25), ap.received[-20:]
        time.sleep(3.0)
    finally:
        summary = finish(comp)
        ap.close()
    assert summary["autopilot_profile"] == "px4"
    switch_t = next(t for t, p in ap.mode_commands if int(p[1]) == 6)
    before = [t for t, m in ap.setpoints if t < switch_t]
    after = [t for t, m in ap.setpoints if m == PX4_OFFBOARD]
    assert before and switch_t - before[0] >= 1.0  # streamed > 1 s before asking OFFBOARD
    assert _rate(before) >= 2.0 and _rate(after) >= 2.0
    assert max(np.diff(after)) < 0.5  # never a gap that would drop PX4 out of offboard
    # on exit it hands back to HOLD (AUTO.LOITER)
    last = ap.mode_commands[-1][1]
    assert (int(last[1]), int(last[2])) == (4, 3)


def test_advisory_mode_sends_no_setpoint(tmp_path, video):
    port = _free_udp_port()
    ap = FakeAutopilot(port, ARDUPILOT, 12)
    comp = start_companion(port, video, tmp_path / "advisory")
    try:
        assert _wait(
            lambda: (
                (comp.out / "steps.jsonl").is_file()
                and (comp.out / "steps.jsonl").stat().st_size > 2000
            ),
            25,
        )
        time.sleep(2.0)
    finally:
        summary = finish(comp)
        ap.close()
    assert "SET_ATTITUDE_TARGET" not in ap.received
    assert ap.mode_commands == [] and ap.custom_mode == 12
    assert summary["setpoints_sent"] == 0 and summary["frames_processed"] > 5
    assert "HEARTBEAT" in ap.received  # the companion is on the link all the same


def test_release_on_pilot_mode_change(tmp_path, video):
    port = _free_udp_port()
    ap = FakeAutopilot(port, ARDUPILOT, 12)
    comp = start_companion(port, video, tmp_path / "release", "--engage")
    try:
        assert _wait(lambda: ap.custom_mode == 15 and len(ap.setpoints) > 10, 25)
        ap.custom_mode = 5  # the pilot takes over in FBWA
        changed = time.monotonic()
        time.sleep(3.5)
    finally:
        summary = finish(comp)
        ap.close()
    late = [t for t, _ in ap.setpoints if t > changed + 2.0]
    assert late == []  # stopped streaming (the heartbeat carrying the change comes at 1 Hz)
    assert all(t < changed for t, _ in ap.mode_commands)  # never fought back, no LOITER on exit
    assert "released" in [s for _, s in summary["engagement_history"]]


def test_heartbeat_loss_stops_commanding_and_waits_to_be_told(tmp_path, video):
    """An outage longer than [companion] link_resume_s (3 s by default) waits for a new engage;
    a short one, the autopilot still in GUIDED, resumes by itself."""
    port = _free_udp_port()
    ap = FakeAutopilot(port, ARDUPILOT, 12)
    comp = start_companion(port, video, tmp_path / "loss", "--engage")
    try:
        assert _wait(lambda: ap.custom_mode == 15 and len(ap.setpoints) > 10, 25)
        time.sleep(2.5)  # the GUIDED heartbeat has arrived: engaged
        ap.mute = True  # the autopilot goes quiet
        lost = time.monotonic()
        time.sleep(4.5)
        n_frames_lost = sum(1 for _ in (comp.out / "steps.jsonl").open())
        ap.mute = False
        back = time.monotonic()
        time.sleep(3.0)
        quiet_after_back = [t for t, _ in ap.setpoints if back < t]
        comp.proc.send_signal(signal.SIGUSR1)  # told to engage again
        assert _wait(lambda: any(t > back + 3.0 for t, _ in ap.setpoints), 10)
        time.sleep(1.0)
        ap.mute = True  # a short outage: 1 s
        time.sleep(1.0)
        ap.mute = False
        back_short = time.monotonic()
        assert _wait(lambda: any(t > back_short + 0.5 for t, _ in ap.setpoints), 5)
    finally:
        summary = finish(comp)
        ap.close()
    # the companion decided within 1 s of the silence (its history is on the same monotonic clock)
    loss_t = next(t for t, s in summary["engagement_history"] if s == "link_lost")
    assert 0.0 < loss_t - lost <= 1.0
    # and nothing it sent arrived after that (0.3 s of delivery slack on a loaded machine)
    assert [t for t, _ in ap.setpoints if loss_t + 0.3 < t < back] == []
    assert quiet_after_back == []  # link back, but no commanding until told
    states = [s for _, s in summary["engagement_history"]]
    assert "link_lost" in states and states[-1] == "advisory"
    assert states.index("engaged") < states.index("link_lost")
    assert states[states.index("link_lost") + 1] == "engaged"  # only after SIGUSR1
    assert states.count("link_lost") == 2 and summary["engagement_resumed"] == 1  # the short one
    # estimating went on by prediction: frames kept being logged while the link was down
    assert n_frames_lost > 0 and summary["frames_processed"] > 0
    loss = [
        r
        for r in map(json.loads, (comp.out / "steps.jsonl").open())
        if r["kind"] == "frame" and r["engagement"] == "link_lost"
    ]
    assert loss  # frames kept being processed (prediction + updates) while the link was down


def test_speed_law_kept_inside_the_autopilots_airspeed_limits(tmp_path, video):
    """An ArduPlane before 4.5 (ARSPD_FBW_MIN/MAX, no AIRSPEED_MIN/MAX) allowing 16-20 m/s and a
    [speed] law of 12-22 m/s cruising at 14: the companion reads the old names and every
    command it sends lies inside the autopilot's range (here its cruise, raised to 16)."""
    cfg = tmp_path / "speed.toml"
    cfg.write_text("[speed]\ncontrol = true\ncruise_mps = 14.0\nmin_mps = 12.0\nmax_mps = 22.0\n")
    port = _free_udp_port()
    params = {"ARSPD_FBW_MIN": 16.0, "ARSPD_FBW_MAX": 20.0}
    ap = FakeAutopilot(port, ARDUPILOT, 12, params)
    comp = start_companion(port, video, tmp_path / "speed", "--engage", "--config", str(cfg))
    try:
        assert _wait(lambda: ap.custom_mode == 15 and len(ap.speed_commands) >= 1, 25)
        time.sleep(2.0)
    finally:
        summary = finish(comp)
        ap.close()
    assert {"AIRSPEED_MIN", "AIRSPEED_MAX", "ARSPD_FBW_MIN", "ARSPD_FBW_MAX"} <= set(
        ap.param_requests
    )
    assert summary["autopilot_airspeed_limits_mps"] == [16.0, 20.0]
    assert summary["airspeed_range_mps"] == [16.0, 20.0]
    assert summary["counters"]["speed_range_narrowed"] == 1
    assert ap.speed_commands and set(ap.speed_commands) == {16.0}
