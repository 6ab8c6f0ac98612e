"""Shared by the link tests that run `companion run` or the link itself against the scripted
autopilot peer."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.link.mavlink_link import AutopilotLink
from tests.link.fake_autopilot import FakeAutopilot, mavlink
from tests.sitl.conftest import free_port


def until(cond, timeout_s: float = 5.0):
    """The first truthy ``cond()`` within ``timeout_s`` of wall time, else fail."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if v := cond():
            return v
        time.sleep(0.02)
    raise AssertionError(f"not within {timeout_s} s")


@pytest.fixture
def link_and_peer() -> Iterator[tuple[AutopilotLink, FakeAutopilot]]:
    """An open ``AutopilotLink`` on real UDP with an ArduPlane-like peer (LOITER); both closed
    afterwards."""
    port = free_port()
    link = AutopilotLink(f"udpin:127.0.0.1:{port}")
    peer = FakeAutopilot(port, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 12)
    try:
        link.open(wait_s=10.0)
        yield link, peer
    finally:
        link.close()
        peer.close()


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> Path:
    """A short grass-coloured video file (OpenCV source, stamped on arrival)."""
    path = tmp_path_factory.mktemp("video") / "ground.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (640, 480))
    rng = np.random.default_rng(0)
    for _ in range(400):
        img = np.full((480, 640, 3), (40, 120, 60), np.uint8)
        img += rng.integers(0, 10, img.shape, dtype=np.uint8)
        w.write(img)
    w.release()
    return path
