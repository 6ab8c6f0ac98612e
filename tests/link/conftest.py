"""Shared by the link tests that run `companion run` against the scripted autopilot peer."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest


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
