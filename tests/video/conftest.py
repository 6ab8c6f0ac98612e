"""Helpers for the video tests: a third-party FFmpeg command line from a package, and a UDP
relay that can play a network outage."""

from __future__ import annotations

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
    """Forwards datagrams from 127.0.0.1:``port`` to 127.0.0.1:``to_port``; ``drop(pkt)`` decides
    per packet whether the "network" loses it. Bounded: stops by itself after ``max_s``."""

    def __init__(self, to_port: int, drop=None, max_s: float = 300.0) -> None:
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.settimeout(0.2)
        self.port = self.rx.getsockname()[1]
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to = ("127.0.0.1", to_port)
        self.drop = drop or (lambda pkt: False)
        self.forwarded = 0
        self.dropped = 0
        self.deadline = time.monotonic() + max_s
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set() and time.monotonic() < self.deadline:
            try:
                pkt = self.rx.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if self.drop(pkt):
                self.dropped += 1
                continue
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
