"""The companion tracks from an RTP stream that FFmpeg itself sends from a recorded flight: the
recorded `camera.mp4` (H.264) goes out with `ffmpeg -re -i camera.mp4 -c copy -f rtp` while the
recorded telemetry (`flight.tlog`) is replayed to `companion run` over UDP as a live autopilot
would send it. FFmpeg is not the simulator, so the companion stamps frames by their arrival
(through its clock map of the autopilot), as it would a real camera's.

On an aircraft the camera and the autopilot run on the same real time; here they are two
recordings started by two programs. A delay line between FFmpeg and the companion puts each
packet on the wire at the moment the replayed telemetry reaches that frame's recorded time (the
frame's RTP timestamp counted from the first, plus the first frame's time from frames.csv), as
a camera with no transport delay would: FFmpeg's own start-up delay would otherwise shift every
stamp by an arbitrary amount. The companion is given nothing else: it reads plain
`rtp://127.0.0.1:PORT` (SPS/PPS in-band, from FFmpeg's h264_mp4toannexb filter).

Scored against the recorded truth as `companion replay --truth` of the same recording is: the
RMS error after acquisition within 2x of the replay's."""

from __future__ import annotations

import csv
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from companion.cli import main
from companion.pipeline.config import load_companion_config
from companion.pipeline.scoring import read_jsonl, score_run
from tests.replay.conftest import ROOT, free_udp_port, stop
from tests.video.conftest import UdpRelay, ffmpeg_exe, rtp_timestamp

pytest.importorskip("av")

LEAD_S = 1.5  # FFmpeg starts this much wall time before the first frame is due


class TelemetryReplay:
    """The autopilot's messages of a tlog (system 1), sent to ``port`` at their recorded boot
    times: boot time t leaves at ``wall0 + (t - t_first)``. Bounded by the log's length."""

    def __init__(self, tlog: Path, port: int) -> None:
        from pymavlink import mavutil

        conn = mavutil.mavlink_connection(str(tlog))
        self.msgs: list[tuple[float, bytes]] = []
        t = None
        while (m := conn.recv_match()) is not None:
            if m.get_srcSystem() != 1 or m.get_type() == "BAD_DATA":
                continue
            if hasattr(m, "time_boot_ms"):
                t = m.time_boot_ms / 1000.0
            if t is not None:
                self.msgs.append((t, bytes(m.get_msgbuf())))
        conn.close()
        self.t_first = self.msgs[0][0]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port = port
        self.wall0: float | None = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def wall_of(self, t: float) -> float:
        return self.wall0 + (t - self.t_first)

    def start(self, wall0: float) -> None:
        self.wall0 = wall0
        self.thread.start()

    def _run(self) -> None:
        for t, buf in self.msgs:
            delay = self.wall_of(t) - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            try:
                self.sock.sendto(buf, ("127.0.0.1", self.port))
            except OSError:
                pass

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.sock.close()


class FrameTimeRelease:
    """When each of FFmpeg's RTP packets leaves the relay: at ``due(frame time)``, the frame time
    being the first frame's recorded time plus the RTP clock since the first packet (RTCP is
    not passed on)."""

    def __init__(self, first_frame_s: float, due) -> None:
        self.first_frame_s, self.due = first_frame_s, due
        self.ts0: int | None = None

    def __call__(self, pkt: bytes) -> float | None:
        ts = rtp_timestamp(pkt)
        if ts is None or 200 <= pkt[1] <= 204:
            return None
        self.ts0 = ts if self.ts0 is None else self.ts0
        return self.due(self.first_frame_s + ((ts - self.ts0) & 0xFFFFFFFF) / 90000.0)


@pytest.mark.e2e
@pytest.mark.slow
def test_companion_tracks_an_rtp_stream_that_ffmpeg_sends_from_a_recording(
    dataset, tmp_path: Path
) -> None:
    ffmpeg = ffmpeg_exe()
    # the reference: companion replay of the same recording
    ref = tmp_path / "replay"
    argv = [
        "replay", "--video", str(dataset.video), "--telemetry", str(dataset.tlog),
        "--frames", str(dataset.frames), "--config", str(dataset.config),
        "--truth", str(dataset.truth), "--out", str(ref), "--no-overlay", "--no-plots",
    ]  # fmt: skip
    assert main(argv) == 0
    replay_rms = json.loads((ref / "summary.json").read_text())["score"][
        "rms_position_error_m_after_acquisition"
    ]
    assert replay_rms is not None

    rows = list(csv.DictReader(dataset.frames.open()))
    first_frame_s = int(rows[0]["time_us"]) * 1e-6
    mav_port, video_port = free_udp_port(), free_udp_port()
    telemetry = TelemetryReplay(dataset.tlog, mav_port)
    span = telemetry.msgs[-1][0] - telemetry.t_first
    out = tmp_path / "live"
    log = (tmp_path / "companion.log").open("w")
    comp = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--connect", f"udpin:127.0.0.1:{mav_port}",
         "--video", f"rtp://127.0.0.1:{video_port}", "--config", str(dataset.config),
         "--out", str(out), "--no-overlay"],
        cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    ff_log = (tmp_path / "ffmpeg.log").open("w")
    ff = delay = None
    try:
        time.sleep(2.0)  # the companion's start-up (imports) before the autopilot "boots"
        wall0 = time.monotonic() + LEAD_S
        delay = UdpRelay(
            video_port, FrameTimeRelease(first_frame_s, telemetry.wall_of), rcvbuf=8 << 20
        )
        telemetry.start(wall0)
        ff = subprocess.Popen(
            [ffmpeg, "-hide_banner", "-loglevel", "warning", "-re", "-i", str(dataset.video),
             "-c", "copy", "-bsf:v", "h264_mp4toannexb", "-f", "rtp",
             f"rtp://127.0.0.1:{delay.port}?pkt_size=1400"],
            stdout=ff_log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        telemetry.thread.join(timeout=span + 60)  # the recording played to its end
        time.sleep(1.0)
        comp.send_signal(signal.SIGINT)  # a clean stop: the summary is written
        rc = comp.wait(timeout=60)
    finally:
        stop(comp)
        if ff is not None:
            stop(ff)
        telemetry.close()
        if delay is not None:
            delay.close()
        log.close()
        ff_log.close()
    assert rc == 0, (tmp_path / "companion.log").read_text()[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    video = summary["video_counters"]
    assert video["stamped_arrival"] > 0 and video.get("stamped_rtp_clock", 0) == 0, video
    cfg = load_companion_config(dataset.config)
    score = score_run(read_jsonl(out / "steps.jsonl"), read_jsonl(dataset.truth), cfg.camera)
    live_rms = score["rms_position_error_m_after_acquisition"]
    late = f"{delay.late} of {delay.forwarded} packets left the delay line over 20 ms late"
    print(
        f"RMS after acquisition: live over FFmpeg RTP {live_rms} m, replay {replay_rms} m; {late}"
    )
    assert score["acquired"], (score, summary["detections"], video, late)
    assert live_rms <= 2.0 * replay_rms, (live_rms, replay_rms, score, late)
    # the harness itself kept time (a starved test process delays packets, which is not the
    # companion's doing): most packets on time
    assert delay.late <= 0.3 * max(delay.forwarded, 1), late
