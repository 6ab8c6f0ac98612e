"""The live web view in a real browser: `flightsim run` and `companion run --web` as real
processes, Debian's headless chromium on the page with every address but the companion's cut off.
"""

from __future__ import annotations

import json
import re
import signal
import socket
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from companion.web.headless import HeadlessChromium, find_browser
from tests.sitl.conftest import ROOT, CompanionProcess, companion_args, free_port, sim_for_companion

SCENARIO = ROOT / "tests" / "data" / "e2e_track.toml"
URL_LINE = re.compile(r"web view at (http://127\.0\.0\.1:\d+/)")
ROUTES = ("/", "/events", "/state.json", "/video.mjpeg", "/control/engage", "/control/release")


def _wait(cond, timeout_s: float, what: str, poll_s: float = 0.25):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"{what}: not within {timeout_s} s")


def _post(url: str) -> int:
    req = urllib.request.Request(url, data=b"mode=engage", method="POST")
    try:
        with urllib.request.urlopen(req, timeout=5) as resp:
            return resp.status
    except urllib.error.HTTPError as exc:
        return exc.code


def start_companion(
    tmp_path: Path, mav_port: int, video_port: int, truth: Path
) -> CompanionProcess:
    """`companion run --web 127.0.0.1:0` (its URL is printed in its log) on the e2e scenario."""
    args = companion_args(mav_port, f"sim://127.0.0.1:{video_port}", SCENARIO, 60, engage=False)
    args += ["--web", "127.0.0.1:0", "--web-truth", str(truth)]
    return CompanionProcess(args, tmp_path / "companion")


def view_url(comp: CompanionProcess) -> str | None:
    m = URL_LINE.search(comp.log())
    return m.group(1) if m else None


@pytest.mark.e2e
@pytest.mark.slow
def test_the_view_in_a_browser_shows_the_flight(sitl, tmp_path):
    if find_browser() is None:
        pytest.skip("no chromium + chromedriver (make test installs them where it may, as root)")
    mav_port, video_port = free_port(), free_port(socket.SOCK_STREAM)
    sim_out = tmp_path / "sim"
    comp = start_companion(tmp_path, mav_port, video_port, sim_out / "truth.jsonl")
    browser = None
    try:
        video = ["--video-port", str(video_port)]
        sim_for_companion(sitl, SCENARIO, mav_port, video, speedup=2, duration_s=200)
        url = _wait(lambda: view_url(comp), 60, f"the companion's web view\n{comp.log()}")
        browser = HeadlessChromium()
        browser.open(url)
        stats = "window.viewStats || {}"
        first = _wait(
            lambda: (
                (s := browser.js(stats)).get("particlesDrawn", 0) > 0
                and s.get("footprintDrawn")
                and s.get("uav")
                and s.get("entropyPoints", 0) > 0
                and s
            ),
            60,
            "particles, footprint, UAV and entropy drawn",
        )
        time.sleep(3.0)
        second = browser.js(stats)
        assert second["updates"] > first["updates"]  # the page keeps updating (rate: benchmark)
        assert second["uav"] != first["uav"]  # the UAV moves on the map
        assert second["entropyPoints"] > first["entropyPoints"]  # the chart grows
        _wait(lambda: browser.js(stats).get("videoChanges", 0) >= 2, 20, "the video is playing")
        assert browser.js("window.viewErrors || []") == []
        shot = browser.screenshot(tmp_path / "view.png")
        assert shot.stat().st_size > 10_000
        # nothing but the companion was fetched (the browser has no other network)
        origin = url.rstrip("/")
        assert all(u.startswith(origin) for u in browser.resources()), browser.resources()
        # read-only: a POST to every route changes nothing
        state = json.loads(urllib.request.urlopen(url + "state.json", timeout=5).read())
        codes = {route: _post(url + route.lstrip("/")) for route in ROUTES}
        assert all(code in (404, 405) for code in codes.values()), codes
        after = json.loads(urllib.request.urlopen(url + "state.json", timeout=5).read())
        assert after.get("engagement") == state.get("engagement") == "advisory"
    finally:
        if browser is not None:
            browser.close()
        rc = comp.stop(signal.SIGTERM)
    assert rc == 0, comp.log()
    summary = json.loads((comp.out / "summary.json").read_text())
    assert summary["web_view"]["url"] == url
    # every frame the companion processed went to the view (the hand-off never skips one)
    assert summary["web_view"]["frames_published"] == summary["frames_processed"] > 0
    assert summary["engagement_history"] == []  # never commanded
