"""A lost RTP stream: the simulator's H.264 stream through a relay that, once the companion is
tracking, loses every packet of 5 s of video, then delivers again. The companion counts the
loss, makes no update (so no "no detection") for the unseen time, and tracks again after the
stream returns. Real `flightsim run` and `companion run` processes over 127.0.0.1."""

from __future__ import annotations

import json
import signal
import time

import pytest

from infotrack.rtp_video import RTP_CLOCK_HZ
from tests.sitl.conftest import ROOT, CompanionProcess, companion_args, free_port, sim_for_companion
from tests.video.conftest import UdpRelay, rtp_timestamp

pytest.importorskip("av")

SCENARIO = ROOT / "configs" / "scenarios" / "demo.toml"
LOSS_S = 5.0  # seconds of video (exposure time) lost
TRACKING = 5  # detections used before the loss starts
RESUMED = 3  # detections used after it, to call tracking resumed


def _frames(path) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:  # the line being written
            continue
        if rec.get("kind") == "frame":
            out.append(rec)
    return out


@pytest.mark.e2e
@pytest.mark.slow
def test_five_seconds_of_lost_stream_are_counted_and_tracking_resumes(sitl, tmp_path) -> None:
    mav_port, comp_port = free_port(), free_port()
    state = {"gap": None, "newest": 0.0}
    lost_times: list[float] = []

    def lose(pkt: bytes) -> bool:
        t = rtp_timestamp(pkt) / RTP_CLOCK_HZ  # the simulator's stream: exposure time
        state["newest"] = max(state["newest"], t)
        gap = state["gap"]
        if gap is not None and gap[0] <= t < gap[1]:
            lost_times.append(t)
            return True
        return False

    relay = UdpRelay(comp_port, lambda pkt: None if lose(pkt) else 0.0)
    args = companion_args(mav_port, f"rtp://127.0.0.1:{comp_port}", SCENARIO)
    comp = CompanionProcess(args, tmp_path / "companion")
    steps = comp.out / "steps.jsonl"
    try:
        video = ["--video-port", "-1", "--video-out", f"rtp://127.0.0.1:{relay.port}"]
        sim = sim_for_companion(sitl, SCENARIO, mav_port, video, speedup=1, duration_s=400)
        deadline = time.monotonic() + 200
        while time.monotonic() < deadline and comp.proc.poll() is None:
            time.sleep(0.5)
            used = [f["time_s"] for f in _frames(steps) if f["used"] is not None]
            if state["gap"] is None and len(used) >= TRACKING:
                start = state["newest"] + 0.5  # from the next frames on
                state["gap"] = (start, start + LOSS_S)
            elif state["gap"] is not None:
                end = state["gap"][1]
                if sum(t >= end for t in used) >= RESUMED or state["newest"] > end + 60:
                    break
    finally:
        rc = comp.stop(signal.SIGINT, timeout_s=20)  # a clean stop: the summary is written
        relay.close()
    sim.stop()
    assert rc == 0, comp.log()[-3000:]
    summary = comp.summary()
    history = summary["engagement_history"]
    # a starved machine can make the companion declare the MAVLink link lost, after which it stays
    # advisory and the aircraft loiters away from the car: that is the link's story, not the
    # video's, and it leaves this test nothing to judge tracking by
    link_lost = any(s == "link_lost" for _, s in history)
    if state["gap"] is None and link_lost:
        pytest.skip(
            f"the MAVLink link was declared lost before tracking (loaded machine): {history}"
        )
    assert state["gap"] is not None, "the companion never tracked: no loss was played"
    gap = state["gap"]
    video = summary["video_counters"]
    assert lost_times and min(lost_times) < gap[0] + 0.2 and max(lost_times) > gap[1] - 0.2
    # counted: the packets by their sequence numbers, the silence as a stall
    assert video["packets_lost"] == relay.dropped, (video, relay.dropped)
    assert video["stalls"] >= 1 and video["stall_s_total"] >= 2.0, video

    frames = _frames(steps)
    times = [f["time_s"] for f in frames]
    # no update of any kind (so no "no detection") for the time the stream was lost
    assert not [t for t in times if gap[0] - 1e-6 <= t < gap[1]], "updates inside the gap"
    after = [f for f in frames if f["time_s"] >= gap[1]]
    # frames again within 1.5 s of the stream's return (the next key frame: one a second)
    assert after and after[0]["time_s"] < gap[1] + 1.5, (gap, times[-5:])
    # and tracking resumes: detections used after the gap (judged while the companion steered)
    if link_lost:
        pytest.skip(f"all but the resumption checked; the link was declared lost: {history}")
    assert sum(f["used"] is not None for f in after) >= RESUMED, (gap, summary["detections"])
