"""Camera frame stream over TCP (127.0.0.1:P) to every connected client.

The wire format (a 28-byte header with seq, sim timestamp in us, encoding, size, then a JPEG or raw
BGR payload) is ``infotrack.frame_wire``, the codec the companion reads with; docs/flightsim.md
"Frame stream" documents it. Each client has a short queue; when it is full the oldest queued frame
is dropped and counted, so a slow client loses frames and the simulation never waits for it.
Encoding happens once per frame in an encoder thread (OpenCV releases the GIL while it compresses,
so it runs beside the simulation loop; if it falls behind, the oldest waiting frame is dropped and
counted too); sending happens in one thread per client.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections import deque

import numpy as np

from infotrack.config import UserError
from infotrack.frame_wire import ENCODINGS, FrameGimbal, encode_frame

log = logging.getLogger(__name__)


class _Client:
    def __init__(self, sock: socket.socket, addr: tuple, queue_len: int) -> None:
        self.sock = sock
        self.addr = addr
        self.queue: deque[bytes] = deque()
        self.queue_len = queue_len
        self.cond = threading.Condition()
        self.closed = False
        self.sent = 0
        self.dropped = 0
        self.thread = threading.Thread(target=self._run, name=f"frames->{addr}", daemon=True)

    def offer(self, message: bytes) -> None:
        with self.cond:
            if len(self.queue) >= self.queue_len:
                self.queue.popleft()
                self.dropped += 1
            self.queue.append(message)
            self.cond.notify()

    def _run(self) -> None:
        try:
            while True:
                with self.cond:
                    while not self.queue and not self.closed:
                        self.cond.wait(0.5)
                    if self.closed:
                        return
                    message = self.queue.popleft()
                self.sock.sendall(message)
                self.sent += 1
        except OSError as exc:
            log.info("frame client %s gone: %s", self.addr, exc)
        finally:
            self.closed = True
            try:
                self.sock.close()
            except OSError:
                pass

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify()
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass


class FrameServer:
    """Serves stamped frames to every TCP client on 127.0.0.1:port (port 0 picks a free one)."""

    def __init__(
        self,
        port: int,
        *,
        host: str = "127.0.0.1",
        encoding: str = "jpeg",
        jpeg_quality: int = 90,
        queue_len: int = 2,
    ) -> None:
        if encoding not in ENCODINGS:
            raise UserError(f"frame encoding {encoding!r}: expected one of {sorted(ENCODINGS)}")
        self.encoding = encoding
        self.jpeg_quality = jpeg_quality
        self.queue_len = queue_len
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind((host, port))
        except OSError as exc:
            self.listener.close()
            raise UserError(f"--video-port {port}: cannot listen on {host}:{port}: {exc}") from None
        self.listener.listen(8)
        self.listener.settimeout(0.2)
        self.port = self.listener.getsockname()[1]
        self.clients: list[_Client] = []
        self.lock = threading.Lock()
        self.frames_published = 0
        self.frames_sent_finished = 0
        self.frames_dropped_finished = 0
        self.frames_dropped_encoder = 0
        self.running = True
        self._pending: deque[tuple[int, float, np.ndarray, FrameGimbal | None]] = deque()
        self._pending_cond = threading.Condition()
        self.accept_thread = threading.Thread(target=self._accept, name="frame-accept", daemon=True)
        self.accept_thread.start()
        self.encoder_thread = threading.Thread(
            target=self._encode, name="frame-encode", daemon=True
        )
        self.encoder_thread.start()
        log.info("frame stream on tcp %s:%d (%s)", host, self.port, encoding)

    def _accept(self) -> None:
        while self.running:
            try:
                sock, addr = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock, addr, self.queue_len)
            with self.lock:
                self.clients.append(client)
            client.thread.start()
            log.info("frame client connected: %s", addr)

    def _live_clients(self) -> list[_Client]:
        with self.lock:
            gone = [c for c in self.clients if c.closed]
            for c in gone:
                self.frames_sent_finished += c.sent
                self.frames_dropped_finished += c.dropped
                self.clients.remove(c)
            return list(self.clients)

    @property
    def has_clients(self) -> bool:
        return bool(self._live_clients())

    def publish(
        self, seq: int, time_s: float, image: np.ndarray, gimbal: FrameGimbal | None = None
    ) -> None:
        """Offer one frame (with the gimbal's attitude at its exposure, if there is a gimbal) to
        every connected client; never blocks on a client or the encoder."""
        self.frames_published += 1
        if not self._live_clients():
            return
        with self._pending_cond:
            if len(self._pending) >= self.queue_len:
                self._pending.popleft()
                self.frames_dropped_encoder += 1
            image = np.array(image, dtype=np.uint8, copy=True)
            self._pending.append((seq, time_s, image, gimbal))
            self._pending_cond.notify()

    def _encode(self) -> None:
        while True:
            with self._pending_cond:
                while not self._pending and self.running:
                    self._pending_cond.wait(0.5)
                if not self._pending:
                    return
                seq, time_s, image, gimbal = self._pending.popleft()
            message = encode_frame(seq, time_s, image, self.encoding, self.jpeg_quality, gimbal)
            for c in self._live_clients():
                c.offer(message)

    def drain(self, timeout_s: float = 5.0) -> bool:
        """Wait (bounded) until every published frame has been encoded and queued to clients."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._pending_cond:
                if not self._pending:
                    return True
            time.sleep(0.005)
        return False

    def stats(self) -> dict[str, int]:
        """Frames published, sent and dropped (summed over every client so far)."""
        clients = self._live_clients()
        by_clients = self.frames_dropped_finished + sum(c.dropped for c in clients)
        return {
            "published": self.frames_published,
            "sent": self.frames_sent_finished + sum(c.sent for c in clients),
            "dropped": by_clients + self.frames_dropped_encoder,
            "dropped_encoder": self.frames_dropped_encoder,
            "clients": len(clients),
        }

    def close(self) -> None:
        """Stop accepting, disconnect every client, join the threads (bounded)."""
        self.drain(2.0)
        self.running = False
        with self._pending_cond:
            self._pending_cond.notify_all()
        try:
            self.listener.close()
        except OSError:
            pass
        self.accept_thread.join(timeout=2.0)
        self.encoder_thread.join(timeout=2.0)
        for c in self._live_clients():
            c.close()
            c.thread.join(timeout=2.0)
