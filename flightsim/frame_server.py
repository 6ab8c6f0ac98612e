"""Camera frame stream over TCP (127.0.0.1:P) to every connected client.

Wire format (little-endian), one message per frame: a 28-byte header then the payload.

    offset size field
    0      4    magic          b"IFRM"
    4      1    version        1
    5      1    encoding       0 = raw BGR8 (height x width x 3, row-major), 1 = JPEG
    6      2    header_size    28 (payload starts here; later versions may append fields)
    8      4    seq            frame sequence number (uint32, +1 per rendered frame)
    12     8    timestamp_us   sim time of the exposure in microseconds (the clock of time_boot_ms)
    20     2    width          pixels
    22     2    height         pixels
    24     4    payload_size   bytes that follow

Each client has a short queue; when it is full the oldest queued frame is dropped and counted, so a
slow client loses frames and the simulation never waits for it. Encoding happens once per frame
in the caller's thread; sending happens in one thread per client.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from camera.config import UserError

log = logging.getLogger(__name__)

MAGIC = b"IFRM"
VERSION = 1
HEADER = struct.Struct("<4sBBHIQHHI")
ENCODINGS = {"raw": 0, "jpeg": 1}


@dataclass(frozen=True)
class FrameHeader:
    """A decoded frame header."""

    seq: int
    timestamp_us: int
    encoding: int
    width: int
    height: int
    payload_size: int
    header_size: int = HEADER.size


def pack_header(
    seq: int, timestamp_us: int, encoding: int, width: int, height: int, size: int
) -> bytes:
    """The 28-byte header of one frame message."""
    return HEADER.pack(
        MAGIC, VERSION, encoding, HEADER.size, seq & 0xFFFFFFFF, timestamp_us, width, height, size
    )


def unpack_header(data: bytes) -> FrameHeader:
    """Parse a header; ValueError on a wrong magic or version."""
    magic, version, enc, hsize, seq, ts, w, h, size = HEADER.unpack(data[: HEADER.size])
    if magic != MAGIC or version != VERSION or hsize < HEADER.size:
        raise ValueError(f"not a frame header (magic {magic!r}, version {version})")
    return FrameHeader(seq, ts, enc, w, h, size, hsize)


def encode_frame(
    seq: int, time_s: float, image: np.ndarray, encoding: str = "jpeg", jpeg_quality: int = 90
) -> bytes:
    """One complete wire message for a BGR uint8 image."""
    h, w = image.shape[:2]
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError("JPEG encoding failed")
        payload = buf.tobytes()
    else:
        payload = np.ascontiguousarray(image, dtype=np.uint8).tobytes()
    ts = round(time_s * 1e6)
    return pack_header(seq, ts, ENCODINGS[encoding], w, h, len(payload)) + payload


def decode_payload(header: FrameHeader, payload: bytes) -> np.ndarray:
    """The BGR image of a frame message."""
    if header.encoding == ENCODINGS["jpeg"]:
        img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"frame {header.seq}: undecodable JPEG")
        return img
    return np.frombuffer(payload, np.uint8).reshape(header.height, header.width, 3)


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    chunks = bytearray()
    while len(chunks) < n:
        chunk = sock.recv(n - len(chunks))
        if not chunk:
            raise ConnectionError("frame stream closed")
        chunks += chunk
    return bytes(chunks)


def read_frame(sock: socket.socket) -> tuple[FrameHeader, np.ndarray]:
    """Read one frame message from a connected socket (blocking); ConnectionError at the end."""
    header = unpack_header(_recv_exact(sock, HEADER.size))
    if header.header_size > HEADER.size:
        _recv_exact(sock, header.header_size - HEADER.size)
    return header, decode_payload(header, _recv_exact(sock, header.payload_size))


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
