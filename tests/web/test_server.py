"""The web view's server on a real socket (127.0.0.1, any free port), fed by a thread publishing
real frames: the page and its files, the event stream, the video, read-only by default, the
token-guarded control, and a slow client that must not hold the producer up."""

from __future__ import annotations

import http.client
import json
import logging
import re
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager

import cv2
import numpy as np
import pytest

from companion.web.server import STATIC_DIR, VIDEO_WIDTH, WebControl, WebView
from tests.web.frames import CFG, Producer, make_feed, publish

ROUTES = ("/", "/events", "/state.json", "/video.mjpeg", "/control/engage", "/control/release")
URL_IN_TEXT = re.compile(r"""(?:https?:)?//[A-Za-z0-9.\[\]:-]+""")
ATTR = re.compile(r"""(?:src|href)\s*=\s*["']([^"']+)["']""")


@contextmanager
def serving(control: WebControl | None = None) -> Iterator[tuple]:
    """A started view with a producer thread; both stopped whatever happens."""
    feed = make_feed()
    view = WebView(feed, control=control, update_hz=10.0)
    producer = Producer(feed)
    try:
        view.start()
        producer.start()
        deadline = time.monotonic() + 10.0
        while feed.frame_number == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert feed.frame_number > 0, "the producer published nothing"
        yield feed, view
    finally:
        producer.stop()
        view.close()
    assert not view.running  # closed within the bounded join


def get(view: WebView, path: str) -> tuple[int, bytes, dict]:
    try:
        with urllib.request.urlopen(view.url + path.lstrip("/"), timeout=5) as resp:
            return resp.status, resp.read(), dict(resp.headers)
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), dict(exc.headers)


def post(view: WebView, path: str, headers: dict | None = None, body: bytes = b"x=1") -> int:
    req = urllib.request.Request(
        view.url + path.lstrip("/"), data=body, method="POST", headers=headers or {}
    )
    try:
        with urllib.request.urlopen(req, timeout=5) as resp:
            return resp.status
    except urllib.error.HTTPError as exc:
        return exc.code


def sse_messages(view: WebView, count: int, timeout_s: float = 10.0) -> list[dict]:
    """The first ``count`` data messages of /events."""
    conn = http.client.HTTPConnection("127.0.0.1", view.port, timeout=timeout_s)
    try:
        conn.request("GET", "/events")
        resp = conn.getresponse()
        assert resp.status == 200 and resp.getheader("Content-Type") == "text/event-stream"
        out = []
        while len(out) < count:
            line = resp.fp.readline()
            assert line, "the stream ended"
            if line.startswith(b"data: "):
                out.append(json.loads(line[6:]))
        return out
    finally:
        conn.close()


def test_the_page_and_every_file_it_references_are_served_from_here():
    with serving() as (_, view):
        status, html, headers = get(view, "/")
        assert status == 200 and headers["Content-Type"].startswith("text/html")
        assert "default-src 'self'" in headers["Content-Security-Policy"]
        page = html.decode()
        refs = [r for r in ATTR.findall(page) if not r.startswith("data:")]
        assert {"static/view.js", "static/view.css", "video.mjpeg"} <= set(refs)
        for ref in refs:
            if ref != "video.mjpeg":  # a stream: read below
                assert get(view, ref)[0] == 200, ref
        texts = {p.name: p.read_text() for p in STATIC_DIR.iterdir()}
        assert set(texts) == {"index.html", "view.js", "view.css"}
        for name, text in texts.items():
            assert URL_IN_TEXT.findall(text) == [], name  # nothing from another host
        assert "<button" not in page  # the control buttons exist only when control is on
        assert get(view, "/static/")[0] in (403, 404)  # no directory listing
        status, body, _ = get(view, "/scene.json")
        scene = json.loads(body)
        assert scene["control"] is False and len(scene["roads"]) == len(CFG.roads)


def test_events_come_at_the_update_rate_and_change():
    with serving() as (_, view):
        msgs = sse_messages(view, 21)
        frames = [m["frame"] for m in msgs]
        # a stream of fresh states (the rate itself is measured by benchmarks/web_view.py)
        assert len(set(frames)) >= 10 and frames == sorted(frames)
        assert msgs[-1]["particles"]["count"] > 0 and msgs[-1]["uav"] is not None
        status, body, _ = get(view, "/state.json")
        assert status == 200 and json.loads(body)["frame"] >= frames[-1]


def read_jpeg_parts(view: WebView, count: int) -> list[bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", view.port, timeout=10)
    try:
        conn.request("GET", "/video.mjpeg")
        resp = conn.getresponse()
        assert resp.getheader("Content-Type") == "multipart/x-mixed-replace; boundary=frame"
        parts = []
        while len(parts) < count:
            line = resp.fp.readline()
            assert line, "the stream ended"
            if line.lower().startswith(b"content-length:"):
                size = int(line.split(b":")[1])
                assert resp.fp.readline() == b"\r\n"
                parts.append(resp.fp.read(size))
        return parts
    finally:
        conn.close()


def test_the_video_is_a_stream_of_jpeg_overlays():
    with serving() as (feed, view):
        parts = read_jpeg_parts(view, 3)
        assert len(set(parts)) == 3  # a new part only for a new frame
        for part in parts:
            img = cv2.imdecode(np.frombuffer(part, np.uint8), cv2.IMREAD_COLOR)
            w = min(VIDEO_WIDTH, CFG.camera.width)  # scaled down to the page's size
            assert img.shape == (round(CFG.camera.height * w / CFG.camera.width), w, 3)
        assert feed.counters["jpeg_encoded"] >= 3


def test_without_control_nothing_takes_a_post():
    with serving() as (feed, view):
        codes = {route: post(view, route) for route in ROUTES}
        assert all(code in (404, 405) for code in codes.values()), codes
        assert codes["/control/engage"] == 404 and codes["/"] == 405
        assert view.counters["control_accepted"] == view.counters["control_refused"] == 0
        assert feed.snapshot()["engagement"] == "advisory"


def test_control_needs_the_token_and_logs_every_command(caplog):
    calls = {"engage": 0, "release": 0}
    lock = threading.Lock()

    def hook(name: str):
        def run() -> None:
            with lock:
                calls[name] += 1

        return run

    control = WebControl(engage=hook("engage"), release=hook("release"))
    caplog.set_level(logging.INFO, logger="companion.web.server")
    with serving(control) as (_, view):
        assert json.loads(get(view, "/scene.json")[1])["control"] is True
        for path in ("/", "/static/view.js", "/scene.json", "/state.json"):
            assert control.token not in get(view, path)[1].decode()  # never in the page
        assert post(view, "/control/engage") == 401
        assert post(view, "/control/engage", {"Authorization": "Bearer nope"}) == 401
        assert calls == {"engage": 0, "release": 0}
        mine = [r for r in caplog.records if r.name == "companion.web.server"]
        refused = [r for r in mine if r.levelno == logging.WARNING]
        assert len(refused) == 2 and all("127.0.0.1" in r.getMessage() for r in refused)
        auth = {"Authorization": f"Bearer {control.token}"}
        assert post(view, "/control/engage", auth) == 200
        assert calls == {"engage": 1, "release": 0}
        form = f"token={control.token}".encode()
        assert post(view, "/control/release", {}, form) == 200  # the form field also works
        assert calls == {"engage": 1, "release": 1}
        mine = [r for r in caplog.records if r.name == "companion.web.server"]
        accepted = [r for r in mine if r.levelno == logging.INFO]
        assert [("engage" in r.getMessage(), "release" in r.getMessage()) for r in accepted] == [
            (True, False),
            (False, True),
        ]
        assert get(view, "/control/engage")[0] == 405  # GET changes nothing either


def test_a_client_that_reads_nothing_does_not_hold_the_producer_up():
    feed = make_feed()
    view = WebView(feed, update_hz=20.0)
    slow = socket.socket()
    slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # fills after a few messages
    done = threading.Event()
    try:
        view.start()
        slow.settimeout(5)
        slow.connect(("127.0.0.1", view.port))
        slow.sendall(b"GET /events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")  # then never reads

        def produce() -> None:
            for k in range(1000):
                publish(feed, k)
            done.set()

        producer = threading.Thread(target=produce, daemon=True)
        producer.start()
        producer.join(timeout=60)
        assert done.is_set() and not producer.is_alive()
        assert feed.counters["frames_published"] == 1000
        # the server still answers others while the slow one holds its stream open
        assert view.sse_open >= 1
        assert sse_messages(view, 3)[-1]["frame"] == 1000
        assert get(view, "/state.json")[0] == 200
    finally:
        slow.close()
        view.close()
    assert not view.running


def test_a_busy_port_is_an_os_error_and_close_is_idempotent():
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    view = WebView(make_feed(), port=taken.getsockname()[1])
    try:
        with pytest.raises(OSError):
            view.start()
    finally:
        view.close()
        taken.close()
    with WebView(make_feed()) as v:
        assert v.url.startswith("http://127.0.0.1:") and v.running
    assert not v.running
    v.close()


def test_update_hz_must_be_positive():
    with pytest.raises(ValueError):
        WebView(make_feed(), update_hz=0.0)
