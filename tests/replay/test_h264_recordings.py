"""Recordings are H.264 (a browser plays them; FFmpeg's command line says so), and `companion
replay` reads both them and the older MPEG-4 Part 2 (``mp4v``) recordings."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import cv2
import pytest

from companion.cli import main
from tests.video.conftest import ffmpeg_exe

pytest.importorskip("av")


def codec_of(path: Path) -> str:
    r = subprocess.run(
        [ffmpeg_exe(), "-hide_banner", "-i", str(path)],
        capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    m = re.search(r"Stream #0:0.*Video: (\w+)", r.stderr)
    assert m is not None, r.stderr[-2000:]
    return m.group(1)


def _replay(dataset, video: Path, out: Path, *extra: str) -> dict:
    argv = [
        "replay", "--video", str(video), "--telemetry", str(dataset.tlog),
        "--frames", str(dataset.frames), "--config", str(dataset.tiny),
        "--truth", str(dataset.truth), "--out", str(out), "--no-plots", *extra,
    ]  # fmt: skip
    assert main(argv) == 0
    return json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_recordings_are_h264_and_old_mp4v_ones_still_replay(dataset, tmp_path: Path) -> None:
    assert codec_of(dataset.video) == "h264"  # flightsim run --record: camera.mp4
    new = _replay(dataset, dataset.video, tmp_path / "h264")
    assert codec_of(tmp_path / "h264" / "overlay.mp4") == "h264"  # companion replay's overlay

    # the same frames as an older recording: MPEG-4 Part 2 through OpenCV's writer
    old = tmp_path / "camera.mp4"
    cap = cv2.VideoCapture(str(dataset.video))
    fps = cap.get(cv2.CAP_PROP_FPS)
    writer = None
    n = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        if writer is None:
            h, w = img.shape[:2]
            writer = cv2.VideoWriter(str(old), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        writer.write(img)
        n += 1
    cap.release()
    writer.release()
    assert codec_of(old) == "mpeg4"
    legacy = _replay(dataset, old, tmp_path / "mp4v", "--no-overlay")
    assert legacy["frames_read"] == new["frames_read"] == n
    assert legacy["frames_processed"] == new["frames_processed"]
    assert legacy["score"]["acquired"] and new["score"]["acquired"]
    assert legacy["detections"] >= 0.8 * new["detections"]
