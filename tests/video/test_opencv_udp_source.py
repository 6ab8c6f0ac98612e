"""`--video udp://HOST:PORT` (MPEG-TS over UDP, what many encoders send) through OpenCV's FFmpeg
backend, fed by the FFmpeg command line: frames arrive, stamped on arrival through the clock map."""

from __future__ import annotations

import subprocess
import time

from companion.video.sources import OpenCVSource, open_source
from tests.sitl.conftest import free_port
from tests.video.conftest import ffmpeg_exe


def test_mpegts_over_udp_from_ffmpeg() -> None:
    port = free_port()
    ff = subprocess.Popen(
        [ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-re", "-f", "lavfi",
         "-i", "testsrc=size=320x240:rate=10", "-t", "20", "-c:v", "libx264", "-preset",
         "ultrafast", "-tune", "zerolatency", "-g", "10", "-f", "mpegts",
         f"udp://127.0.0.1:{port}?pkt_size=1316"],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    src = None
    try:
        src = open_source(f"udp://127.0.0.1:{port}?overrun_nonfatal=1", lambda t: t + 50.0, 0.02)
        assert isinstance(src, OpenCVSource)
        src.start()
        got, deadline = [], time.monotonic() + 20
        while len(got) < 20 and time.monotonic() < deadline:
            f = src.read(0.2)
            if f is not None:
                got.append(f)
        assert len(got) == 20, dict(src.counters)
        assert got[0].image.shape == (240, 320, 3)
        for f in got:  # arrival - video_latency_s, on the autopilot clock
            assert abs(f.time_s - (f.received_s - 0.02 + 50.0)) < 1e-9
    finally:
        if src is not None:
            src.close()
        ff.kill()
        ff.wait(timeout=10)
