"""The web view's HTTP server: one page, its event stream and its video, on aiohttp in a thread.

Routes (all GET unless control is on): ``/`` the page and ``/static/*`` its files (package data,
nothing from another host), ``/scene.json`` the roads and camera (once per page), ``/state.json``
one snapshot, ``/events`` Server-Sent Events at ``update_hz``, ``/video.mjpeg`` the overlay video
(multipart/x-mixed-replace, at most the camera's rate). Read-only by default: no route takes a
POST. With a ``WebControl``, ``POST /control/engage`` and ``/control/release`` call its hooks when
the request carries the token (``Authorization: Bearer``, or a ``token`` form / query field).

One ticker builds and encodes the snapshot once per tick for every client; each event-stream
handler sends the newest message when it is free, so a slow client skips messages and never slows
the tracking loop (which only ever touches the feed's lock).
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from aiohttp import web

from companion.web.feed import ViewFeed
from companion.web.shapes import jsonable

log = logging.getLogger(__name__)
STATIC_DIR = Path(__file__).resolve().parent / "static"
SLOW_CLIENT_S = 30.0  # a client that takes no bytes for this long is disconnected
HISTORIES_S = 1.0  # the event stream carries the histories (path, entropy, costs) this often
VIDEO_WIDTH = 480  # the MJPEG is scaled down to this width (the page shows it about this size)
VIDEO_HZ = 5.0  # the MJPEG's most frames per second (the camera's rate when lower)
START_TIMEOUT_S = 10.0
JOIN_TIMEOUT_S = 5.0
CSP = (
    "default-src 'self'; img-src 'self' data:; connect-src 'self'; script-src 'self'; "
    "style-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'"
)
NO_CACHE = {"Cache-Control": "no-cache, no-store"}
SERVER_COUNTERS = (
    "sse_connections",
    "sse_messages",
    "mjpeg_connections",
    "mjpeg_parts",
    "slow_clients_dropped",
    "snapshot_failures",
    "control_accepted",
    "control_refused",
    "control_failed",
)


@dataclass
class WebControl:
    """--web-control: engage / release buttons; every command needs the token."""

    engage: Callable[[], None]
    release: Callable[[], None]
    token: str = field(default_factory=lambda: secrets.token_urlsafe(18))


class Latest:
    """The newest encoded event; each waiter wakes on the next one (or on close)."""

    def __init__(self) -> None:
        self.seq = 0
        self.data = b""
        self.closed = False
        self._cond = asyncio.Condition()

    async def publish(self, data: bytes) -> None:
        async with self._cond:
            self.seq += 1
            self.data = data
            self._cond.notify_all()

    async def close(self) -> None:
        async with self._cond:
            self.closed = True
            self._cond.notify_all()

    async def after(self, seen: int) -> tuple[int, bytes]:
        """The newest message once it is not ``seen`` (skipping any in between)."""
        async with self._cond:
            await self._cond.wait_for(lambda: self.closed or self.seq != seen)
            return self.seq, self.data


class WebView:
    """The page, its event stream and its video, on one aiohttp server in its own thread."""

    def __init__(
        self,
        feed: ViewFeed,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        control: WebControl | None = None,
        update_hz: float = 6.0,
        jpeg_quality: int = 80,
        video_width: int = VIDEO_WIDTH,
        video_hz: float = VIDEO_HZ,
    ) -> None:
        if not update_hz > 0.0:
            raise ValueError(f"update_hz must be > 0, got {update_hz}")
        self.feed = feed
        self.host = host
        self.port = int(port)
        self.control = control
        self.update_hz = float(update_hz)
        self.jpeg_quality = int(jpeg_quality)
        self.video_width = int(video_width)
        self.video_hz = float(video_hz)
        self.url = ""
        self.counters: dict[str, int] = dict.fromkeys(SERVER_COUNTERS, 0)
        self.sse_open = 0
        self.mjpeg_open = 0
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._latest: Latest | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    # ---- life cycle ------------------------------------------------------------------------
    def start(self) -> WebView:
        """Bind (port 0: any free port) and return once serving; OSError if it cannot bind."""
        if self._thread is not None:
            raise RuntimeError("WebView.start: already started")
        self._thread = threading.Thread(target=self._main, name="web-view", daemon=True)
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            self.close()
            raise RuntimeError(f"web view: not serving after {START_TIMEOUT_S:g} s")
        if self._error is not None:
            self._thread.join(JOIN_TIMEOUT_S)
            self._thread = None
            raise self._error
        return self

    def close(self) -> None:
        """Stop serving: streams end, the server shuts down, the thread is joined (bounded)."""
        thread, loop, stop = self._thread, self._loop, self._stop
        if thread is None:
            return
        if loop is not None and stop is not None:
            try:
                loop.call_soon_threadsafe(stop.set)
            except RuntimeError:
                pass  # the loop has already ended
        thread.join(JOIN_TIMEOUT_S)
        if thread.is_alive():
            log.warning("web view: server thread still running after %g s", JOIN_TIMEOUT_S)
        self._thread = None

    @property
    def running(self) -> bool:
        """True from start() until close() has joined the server thread."""
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> WebView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:
            if self._ready.is_set():
                log.exception("web view: server failed")
            self._error = exc
        finally:
            try:
                loop.run_until_complete(loop.shutdown_default_executor())
            finally:
                loop.close()
                self._ready.set()

    async def _serve(self) -> None:
        self._stop = asyncio.Event()
        self._latest = Latest()
        runner = web.AppRunner(self._app(), access_log=None, shutdown_timeout=1.0)
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.host, self.port)
            await site.start()
            self.port = int(runner.addresses[0][1])
            host = f"[{self.host}]" if ":" in self.host else self.host
            self.url = f"http://{host}:{self.port}/"
            self._ready.set()
            ticker = asyncio.create_task(self._tick())
            await self._stop.wait()
            ticker.cancel()
            await asyncio.gather(ticker, return_exceptions=True)
            await self._latest.close()
        finally:
            await runner.cleanup()

    # ---- the app -----------------------------------------------------------------------------
    def _app(self) -> web.Application:
        app = web.Application()
        r = app.router
        r.add_get("/", self._index)
        r.add_get("/scene.json", self._scene)
        r.add_get("/state.json", self._state)
        r.add_get("/events", self._events, allow_head=False)
        r.add_get("/video.mjpeg", self._video, allow_head=False)
        r.add_static("/static/", STATIC_DIR, show_index=False, follow_symlinks=False)
        if self.control is not None:
            r.add_post("/control/engage", self._engage)
            r.add_post("/control/release", self._release)
        app.on_response_prepare.append(self._headers)
        return app

    @staticmethod
    async def _headers(request: web.Request, response: web.StreamResponse) -> None:
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        if response.content_type == "text/html":
            response.headers.setdefault("Content-Security-Policy", CSP)

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html", headers=NO_CACHE)

    async def _scene(self, request: web.Request) -> web.Response:
        scene = {
            **self.feed.scene(),
            "control": self.control is not None,
            "update_hz": self.update_hz,
        }
        return web.json_response(jsonable(scene), headers=NO_CACHE)

    async def _state(self, request: web.Request) -> web.Response:
        body = await asyncio.to_thread(self._encode)
        return web.Response(body=body, content_type="application/json", headers=NO_CACHE)

    def _encode(self, histories: bool = True) -> bytes:
        """One snapshot as JSON bytes (the feed's state plus the server's own counters)."""
        snap = self.feed.snapshot(histories)
        snap["server"] = {**self.counters, "sse_open": self.sse_open, "mjpeg_open": self.mjpeg_open}
        try:
            text = json.dumps(snap, separators=(",", ":"), allow_nan=False)
        except ValueError:  # a non-finite value slipped through: make it null
            text = json.dumps(jsonable(snap), separators=(",", ":"), allow_nan=False)
        return text.encode()

    async def _tick(self) -> None:
        """Every 1 / update_hz: while someone listens, the newest snapshot as one event (rebuilt
        when the feed changed, or each second for the ages); otherwise collect once a second."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.update_hz
        due = loop.time()
        version, built, data, collected = -1, -1e9, b"", -1e9
        histories_at = -1e9
        while True:
            now = loop.time()
            try:
                if self.sse_open > 0:
                    if self.feed.version != version or now - built >= 1.0:
                        version, built = self.feed.version, now
                        full = now - histories_at >= HISTORIES_S
                        histories_at = now if full else histories_at
                        body = await asyncio.to_thread(self._encode, full)
                        data = b"data: " + body + b"\n\n"
                    await self._latest.publish(data)
                elif now - collected >= 1.0:
                    collected = now
                    await asyncio.to_thread(self.feed.collect)
            except Exception:  # a bug in the view must not end it (nor the companion)
                self.counters["snapshot_failures"] += 1
                if self.counters["snapshot_failures"] == 1:
                    log.exception("web view: cannot build the snapshot")
            due += period
            now = loop.time()
            if due < now - period:  # fell behind (a long snapshot): do not burst to catch up
                due = now
            await asyncio.sleep(max(0.0, due - now))

    async def _write(self, request: web.Request, resp: web.StreamResponse, data: bytes) -> bool:
        """Write, or drop a client that has taken nothing for SLOW_CLIENT_S; False when gone."""
        try:
            await asyncio.wait_for(resp.write(data), SLOW_CLIENT_S)
            return True
        except TimeoutError:
            self.counters["slow_clients_dropped"] += 1
            if request.transport is not None:
                request.transport.abort()
            return False
        except (ConnectionError, RuntimeError):
            return False

    async def _events(self, request: web.Request) -> web.StreamResponse:
        resp = web.StreamResponse(
            headers={"Content-Type": "text/event-stream", "X-Accel-Buffering": "no", **NO_CACHE}
        )
        await resp.prepare(request)
        self.sse_open += 1
        self.counters["sse_connections"] += 1
        try:
            if not await self._write(request, resp, b"retry: 2000\n\n"):
                return resp
            seen = 0
            while True:
                seen, data = await self._latest.after(seen)
                if self._latest.closed or not await self._write(request, resp, data):
                    break
                self.counters["sse_messages"] += 1
        finally:
            self.sse_open -= 1
        return resp

    async def _video(self, request: web.Request) -> web.StreamResponse:
        resp = web.StreamResponse(
            headers={"Content-Type": "multipart/x-mixed-replace; boundary=frame", **NO_CACHE}
        )
        await resp.prepare(request)
        loop = asyncio.get_running_loop()
        period = 1.0 / min(max(self.feed.camera.rate_hz, 0.5), self.video_hz, 60.0)
        poll = min(period / 4.0, 0.05)
        self.mjpeg_open += 1
        self.counters["mjpeg_connections"] += 1
        last = 0
        try:
            if not await self._write(request, resp, b"--frame\r\n"):
                return resp
            while not self._stop.is_set():
                if self.feed.frame_number == last:
                    await asyncio.sleep(poll)
                    continue
                sent = loop.time()
                got = await asyncio.to_thread(
                    self.feed.overlay_jpeg, self.jpeg_quality, self.video_width
                )
                if got is not None and got[0] != last:
                    last, jpeg = got
                    head = b"Content-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(jpeg)
                    if not await self._write(request, resp, head + jpeg + b"\r\n--frame\r\n"):
                        break
                    self.counters["mjpeg_parts"] += 1
                await asyncio.sleep(max(0.0, sent + period - loop.time()))  # <= camera rate
        finally:
            self.mjpeg_open -= 1
        return resp

    # ---- control (only with --web-control) -----------------------------------------------------
    async def _engage(self, request: web.Request) -> web.Response:
        return await self._command(request, "engage")

    async def _release(self, request: web.Request) -> web.Response:
        return await self._command(request, "release")

    async def _command(self, request: web.Request, action: str) -> web.Response:
        assert self.control is not None
        peer = request.remote or "?"
        token = await token_of(request)
        if token is None or not secrets.compare_digest(token.encode(), self.control.token.encode()):
            self.counters["control_refused"] += 1
            log.warning("web control: %s from %s refused (missing or wrong token)", action, peer)
            return web.json_response(
                {"ok": False, "error": "missing or wrong token"},
                status=401,
                headers={"WWW-Authenticate": 'Bearer realm="companion"', **NO_CACHE},
            )
        log.info("web control: %s from %s", action, peer)
        hook = self.control.engage if action == "engage" else self.control.release
        try:
            await asyncio.to_thread(hook)
        except Exception:
            self.counters["control_failed"] += 1
            log.exception("web control: %s failed", action)
            return web.json_response({"ok": False, "error": f"{action} failed"}, status=500)
        self.counters["control_accepted"] += 1
        return web.json_response({"ok": True, "action": action}, headers=NO_CACHE)


async def token_of(request: web.Request) -> str | None:
    """The token of a control request: ``Authorization: Bearer``, else a query or form field."""
    auth = request.headers.get("Authorization", "")
    scheme, _, value = auth.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    if "token" in request.query:
        return request.query["token"]
    if request.content_type in ("application/x-www-form-urlencoded", "multipart/form-data"):
        form = await request.post()
        value = form.get("token")
        if isinstance(value, str):
            return value
    return None
