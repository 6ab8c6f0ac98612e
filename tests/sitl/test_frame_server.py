"""Frame server over real TCP on 127.0.0.1: wire format, every client, slow clients lose frames."""

from __future__ import annotations

import socket
import time

import cv2
import numpy as np
import pytest

from flightsim.frame_server import FrameServer
from infotrack.frame_wire import HEADER, encode_frame, read_frame, unpack_header


def _image(seed: int, h: int = 48, w: int = 64) -> np.ndarray:
    """A smooth random colour field (JPEG-friendly, different per seed)."""
    coarse = np.random.default_rng(seed).integers(0, 256, (4, 4, 3), dtype=np.uint8)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)


def _connect(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=5.0)
    s.settimeout(5.0)
    return s


def _wait_clients(server: FrameServer, n: int) -> None:
    deadline = time.monotonic() + 5.0
    while server.stats()["clients"] < n:
        assert time.monotonic() < deadline, "clients never registered"
        time.sleep(0.01)


def test_header_round_trip_and_size() -> None:
    msg = encode_frame(7, 12.345678, _image(1), "raw")
    h = unpack_header(msg)
    assert HEADER.size == 28
    assert (h.seq, h.timestamp_us, h.width, h.height, h.encoding) == (7, 12345678, 64, 48, 0)
    assert h.payload_size == 48 * 64 * 3 == len(msg) - HEADER.size
    with pytest.raises(ValueError):
        unpack_header(b"XXXX" + msg[4:])


@pytest.mark.parametrize("encoding", ["raw", "jpeg"])
def test_every_client_gets_the_frames_in_order(encoding: str) -> None:
    server = FrameServer(0, encoding=encoding, queue_len=8)
    try:
        a, b = _connect(server.port), _connect(server.port)
        _wait_clients(server, 2)
        images = [_image(i) for i in range(5)]
        for i, img in enumerate(images):
            server.publish(100 + i, 0.1 * i, img)
        assert server.drain()
        for sock in (a, b):
            for i, img in enumerate(images):
                h, got = read_frame(sock)
                assert h.seq == 100 + i
                assert h.timestamp_us == round(0.1 * i * 1e6)
                assert got.shape == img.shape
                if encoding == "raw":
                    assert np.array_equal(got, img)
                else:  # lossy, but close to the original on average
                    assert np.abs(got.astype(int) - img).mean() < 4
        a.close()
        b.close()
    finally:
        server.close()


def test_slow_client_loses_frames_and_publish_never_blocks() -> None:
    server = FrameServer(0, encoding="raw", queue_len=2)
    try:
        slow = _connect(server.port)
        _wait_clients(server, 1)
        big = _image(3, 480, 640)
        n = 200  # 184 MB offered: far more than the socket buffers can hold
        for i in range(n):
            server.publish(i, i / 10.0, big)  # must return although nobody reads
            assert server.drain()  # the encoder keeps up: what is lost, the client lost
        st = server.stats()
        assert st["published"] == n
        assert st["dropped_encoder"] == 0
        assert st["dropped"] > n // 2
        # the client still reads whole, valid frames with increasing sequence numbers
        seqs = [read_frame(slow)[0].seq for _ in range(3)]
        assert seqs == sorted(seqs) and len(set(seqs)) == 3
        slow.close()
    finally:
        server.close()


def test_encoder_never_blocks_publish_and_counts_what_it_skips() -> None:
    server = FrameServer(0, encoding="jpeg", queue_len=2)
    try:
        c = _connect(server.port)
        _wait_clients(server, 1)
        big = _image(5, 480, 640)
        for i in range(100):  # far faster than JPEG encoding
            server.publish(i, i / 10.0, big)
        assert server.drain()
        st = server.stats()
        assert st["dropped_encoder"] > 0
        seqs = []
        c.settimeout(2.0)
        try:
            while True:
                seqs.append(read_frame(c)[0].seq)
        except (TimeoutError, ConnectionError):
            pass
        assert seqs == sorted(seqs) and seqs[-1] == 99  # the newest frame always gets through
        assert len(seqs) + st["dropped"] == 100
        c.close()
    finally:
        server.close()


def test_disconnected_client_is_forgotten() -> None:
    server = FrameServer(0, encoding="raw")
    try:
        c = _connect(server.port)
        _wait_clients(server, 1)
        c.close()
        deadline = time.monotonic() + 5.0
        while server.stats()["clients"]:
            server.publish(0, 0.0, _image(0))
            assert time.monotonic() < deadline
            time.sleep(0.02)
    finally:
        server.close()
