"""Camera frame stream over TCP (127.0.0.1:P) to every connected client.

The wire format (a 28-byte header with seq, sim timestamp in us, encoding, size, then a JPEG or raw
BGR payload) is ``camera.frame_wire``, the codec the companion reads with; README "Frame stream"
documents it. Each client has a short queue; when it is full the oldest queued frame is dropped
and counted, so a slow client loses frames and the simulation never waits for it. Encoding
happens once per frame in the caller's thread; sending happens in one thread per client.
"""

from __future__ import annotations

import logging
import socket
import threading
from collections import deque

import numpy as np

from camera.config import UserError
from camera.frame_wire import ENCODINGS, encode_frame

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
        self.running = True
        self.accept_thread = threading.Thread(target=self._accept, name="frame-accept", daemon=True)
        self.accept_thread.start()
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

    def publish(self, seq: int, time_s: float, image: np.ndarray) -> None:
        """Offer one frame to every connected client; never blocks on a client."""
        self.frames_published += 1
        clients = self._live_clients()
        if not clients:
            return
        message = encode_frame(seq, time_s, image, self.encoding, self.jpeg_quality)
        for c in clients:
            c.offer(message)

    def stats(self) -> dict[str, int]:
        """Frames published, sent and dropped (summed over every client so far)."""
        clients = self._live_clients()
        return {
            "published": self.frames_published,
            "sent": self.frames_sent_finished + sum(c.sent for c in clients),
            "dropped": self.frames_dropped_finished + sum(c.dropped for c in clients),
            "clients": len(clients),
        }

    def close(self) -> None:
        """Stop accepting, disconnect every client, join the threads (bounded)."""
        self.running = False
        try:
            self.listener.close()
        except OSError:
            pass
        self.accept_thread.join(timeout=2.0)
        for c in self._live_clients():
            c.close()
            c.thread.join(timeout=2.0)
