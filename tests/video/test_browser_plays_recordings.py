"""The H.264 recordings play in a browser (headless Debian chromium, as tests/web drives it):
`camera.mp4`'s settings and `overlay.mp4`'s (the ``ultrafast`` preset) both decode and play."""

from __future__ import annotations

import functools
import http.server
import threading
import time

import numpy as np
import pytest

from companion.web.headless import HeadlessChromium, find_browser
from infotrack.video_files import H264Writer

pytest.importorskip("av")


def _clip(path, preset: str) -> None:
    w = H264Writer(path, 10.0, (640, 480), preset=preset)
    for k in range(30):
        img = np.full((480, 640, 3), (40, 120, 60), np.uint8)
        img[200:240, 10 + 20 * k : 60 + 20 * k] = (0, 0, 255)
        w.write(img)
    w.release()


@pytest.mark.slow
def test_recordings_play_in_chromium(tmp_path) -> None:
    if find_browser() is None:
        pytest.skip("no chromium + chromedriver (make test installs them where it may, as root)")
    _clip(tmp_path / "camera.mp4", "superfast")  # flightsim run --record's settings
    _clip(tmp_path / "overlay.mp4", "ultrafast")  # companion run's overlay
    (tmp_path / "index.html").write_text(
        '<video id="a" src="camera.mp4" muted></video>'
        '<video id="b" src="overlay.mp4" muted></video>'
    )
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    browser = None
    try:
        browser = HeadlessChromium(800, 600)
        browser.open(f"http://127.0.0.1:{server.server_address[1]}/index.html")
        for vid in ("a", "b"):
            v = f"document.getElementById('{vid}')"
            browser.js(f"{v}.play()")
            deadline = time.monotonic() + 30
            state = None
            while time.monotonic() < deadline:
                state = browser.js(
                    f"{{error: {v}.error && {v}.error.code, ready: {v}.readyState, "
                    f"w: {v}.videoWidth, h: {v}.videoHeight, t: {v}.currentTime}}"
                )
                if state["error"] or (state["ready"] >= 2 and state["t"] > 0.5):
                    break
                time.sleep(0.2)
            assert state and not state["error"], state  # MEDIA_ERR_* codes: not decodable
            assert (state["w"], state["h"]) == (640, 480) and state["t"] > 0.5, state
    finally:
        if browser is not None:
            browser.close()
        server.shutdown()
        server.server_close()
