"""Helpers for the video tests: a third-party FFmpeg command line from a package, and a UDP
relay that can play a network outage."""

from __future__ import annotations

import heapq
import shutil
import socket
import struct
import threading
import time

import pytest

from tests.sitl.conftest import sitl  # noqa: F401 (the fixture: `flightsim run` processes)


def ffmpeg_exe() -> str:
    """``ffmpeg``: imageio-ffmpeg's bundled binary (a pip package, in the test extra), else one on
    PATH; the test skips when neither is there."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        pass
    exe = shutil.which("ffmpeg")
    if exe is None:
        pytest.skip(
            "no ffmpeg: pip install imageio-ffmpeg (the test extra) or apt-get install ffmpeg"
        )
    return exe


class UdpRelay:
    """Forwards datagrams from 127.0.0.1:``port`` to 127.0.0.1:``to_port`` as a network would:
    ``release(pkt)`` says when each leaves (a ``time.monotonic()`` time; at once when it has
    passed) or None to lose it; the default forwards everything at once. Counts what it
    forwarded, lost, and sent over 20 ms after its time. Bounded: stops by itself after
    ``max_s``."""

    def __init__(
        self, to_port: int, release=None, max_s: float = 300.0, rcvbuf: int = 4 << 20
    ) -> None:
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.settimeout(0.01)
        self.port = self.rx.getsockname()[1]
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to = ("127.0.0.1", to_port)
        self.release = release or (lambda pkt: 0.0)
        self.forwarded = self.dropped = self.late = 0
        self._heap: list = []
        self._n = 0
        self.deadline = time.monotonic() + max_s
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set() and time.monotonic() < self.deadline:
            try:
                pkt = self.rx.recv(65536)
                when = self.release(pkt)
                if when is None:
                    self.dropped += 1
                else:
                    self._n += 1
                    heapq.heappush(self._heap, (when, self._n, pkt))
            except TimeoutError:
                pass
            except OSError:
                return
            now = time.monotonic()
            while self._heap and self._heap[0][0] <= now:
                when, _, pkt = heapq.heappop(self._heap)
                self.late += when > 0.0 and now - when > 0.02
                try:
                    self.tx.sendto(pkt, self.to)
                    self.forwarded += 1
                except OSError:
                    pass

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.rx.close()
        self.tx.close()


def rtp_timestamp(pkt: bytes) -> int | None:
    return struct.unpack_from(">I", pkt, 4)[0] if len(pkt) >= 12 else None
