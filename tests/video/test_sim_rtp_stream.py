"""`flightsim run --video-out rtp://...` read by a third-party client (the FFmpeg command line,
through the SDP file the simulator writes) and by the companion's RTP source; its recordings are
H.264. A real `flightsim run` process over 127.0.0.1."""

from __future__ import annotations

import csv
import itertools
import re
import subprocess
import time

import pytest

from tests.sitl.conftest import free_port
from tests.video.conftest import ffmpeg_exe

pytest.importorskip("av")

from companion.video.rtp import RtpSource

FRAMES = 100


def _probe(ffmpeg: str, path) -> str:
    """What ``ffmpeg -i`` says of a file (it exits 1 for want of an output: that is fine)."""
    r = subprocess.run(
        [ffmpeg, "-hide_banner", "-protocol_whitelist", "file,udp,rtp", "-i", str(path)],
        capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    return r.stderr


@pytest.mark.e2e
@pytest.mark.slow
def test_ffmpeg_and_the_companion_read_the_rtp_stream(sitl, tmp_path) -> None:
    ffmpeg = ffmpeg_exe()
    p1, p2 = free_port(), free_port()
    sim = sitl(
        "demo", "--vehicle", "kinematic", "--duration", "16", "--video-port", "-1",
        "--video-out", f"rtp://127.0.0.1:{p1}", "--video-out", f"rtp://127.0.0.1:{p2}",
        "--record", "--mavlink", f"udpout:127.0.0.1:{free_port()}",
    )  # fmt: skip
    ready = sim.wait_ready()
    assert [v["url"] for v in ready["video_out"]] == [f"rtp://127.0.0.1:{p}" for p in (p1, p2)]
    sdp, sdp2 = sim.out / "stream.sdp", sim.out / "stream-2.sdp"
    # the third-party client: FFmpeg decodes FRAMES frames through the SDP file
    ff = subprocess.Popen(
        [ffmpeg, "-hide_banner", "-protocol_whitelist", "file,udp,rtp", "-i", str(sdp),
         "-copyts", "-fps_mode", "passthrough", "-frames:v", str(FRAMES), "-vf", "showinfo",
         "-f", "null", "-"],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    src = RtpSource.from_uri(str(sdp2), lambda t: None, queue_size=256).start()
    got = []
    deadline = time.monotonic() + 60
    try:
        while len(got) < FRAMES and time.monotonic() < deadline:
            f = src.read(0.2)
            if f is not None:
                got.append(f)
    finally:
        src.close()
    try:
        err = ff.communicate(timeout=60)[1]
    finally:
        if ff.poll() is None:
            ff.kill()
    assert sim.proc.wait(timeout=120) == 0, sim.log()
    summary = sim.summary()

    # FFmpeg: H.264 at the configured size and rate, FRAMES frames decoded
    info = re.search(r"Stream #0:0.*Video: (.*)", err)
    assert info is not None, err[-3000:]
    assert "h264" in info.group(1) and "640x480" in info.group(1) and "10 fps" in info.group(1)
    by_n = {int(n): int(t) for n, t in re.findall(r"\] n:\s*(\d+) pts:\s*(\d+)", err)}
    pts = [by_n[n] for n in sorted(by_n)][:FRAMES]  # showinfo also sees one frame past the end
    assert len(pts) == FRAMES and sorted(by_n)[:FRAMES] == list(range(FRAMES)), err[-3000:]
    # its timestamps (counted from the first packet it saw, as every RTP reader does without
    # RTCP) step exactly as the simulator's exposure times: 9000 ticks of 90 kHz = 0.1 s
    rows = [
        (int(r["seq"]), int(r["time_us"])) for r in csv.DictReader((sim.out / "frames.csv").open())
    ]
    exposure_us = {t for _, t in rows}
    first = min(t for t in exposure_us if t >= 0) if exposure_us else 0
    assert all(b - a == 9000 for a, b in itertools.pairwise(pts)), pts[:20]
    assert first == 100_000  # the first frame is exposed at 0.1 s

    # the companion's reader: FRAMES frames, each stamped exactly with its exposure time
    assert len(got) == FRAMES, dict(src.counters)
    for f in got:
        t_us = round(f.time_s * 1e6)
        assert t_us in exposure_us and f.time_s == t_us / 1e6, f.time_s
        assert f.rtp_timestamp == t_us * 9 // 100
    assert src.counters["packets_lost"] == 0 and src.counters["frames_corrupt"] == 0

    out = summary["video_out"]
    assert [o["codec"] for o in out] == ["h264", "h264"] and out[0]["encoded"] >= FRAMES
    # the SDP: what ffmpeg and players read
    text = sdp.read_text()
    assert f"m=video {p1} RTP/AVP 96" in text and "H264/90000" in text
    assert "sprop-parameter-sets=" in text
    # the recording is H.264 (and OpenCV, the replay's reader, decodes it)
    assert re.search(r"Video: h264", _probe(ffmpeg, sim.out / "camera.mp4"))
    import cv2

    cap = cv2.VideoCapture(str(sim.out / "camera.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == len(rows) == summary["recorded_frames"]
