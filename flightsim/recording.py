"""What `flightsim run` writes to its output directory.

- ``flight.tlog``: every MAVLink message sent and received, in the standard tlog layout (8-byte
  big-endian wall-clock microseconds since the Unix epoch, then the raw packet), readable by
  pymavlink's ``mavutil.mavlink_connection(path)`` and ``mavlogdump.py``.
- ``truth.jsonl``: one line per autopilot tick: sim time, aircraft true state, target truth.
  Flushed per line, so a crash loses at most the last line.
- with ``--record``: ``camera.mp4`` (H.264, ``infotrack.video_files``: the rendered frames at the
  camera rate) and ``frames.csv``
  (``seq,time_us``: the sequence number and sim timestamp of each video frame, in video order;
  with a gimbal also ``gimbal_pitch_rad,gimbal_yaw_rad``: its attitude at the exposure, pitch from
  the horizon, yaw from the heading).
"""

from __future__ import annotations

import json
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from infotrack.config import UserError
from infotrack.video_files import open_mp4_writer


class TlogWriter:
    """Appends MAVLink packets with wall-clock timestamps (the tlog format)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.fh = self.path.open("wb")
        self.lock = threading.Lock()
        self.count = 0

    def write(self, packet: bytes | bytearray, time_unix_s: float | None = None) -> None:
        """Append one packet stamped with ``time_unix_s`` (now when None)."""
        t = time.time() if time_unix_s is None else time_unix_s
        usec = int(t * 1e6) & ~3
        with self.lock:
            self.fh.write(struct.pack(">Q", usec) + bytes(packet))
            self.count += 1

    def flush(self) -> None:
        with self.lock:
            self.fh.flush()

    def close(self) -> None:
        with self.lock:
            self.fh.close()


def truth_record(
    time_s: float, state: Any, target: Any, mode: int, armed: bool, gimbal: dict | None = None
) -> dict:
    """One truth.jsonl line: sim time, mode, aircraft true state and target truth (SI, radians);
    ``gimbal`` (flightsim.gimbal.SimGimbal.record) when the camera has one."""
    rec: dict[str, Any] = {
        "time_s": float(time_s),
        "mode": int(mode),
        "armed": bool(armed),
        "aircraft": state.to_dict(),
    }
    if target is not None:
        rec["target"] = target.to_dict()
    if gimbal is not None:
        rec["gimbal"] = gimbal
    return rec


class TruthWriter:
    """truth.jsonl, flushed per line."""

    def __init__(self, path: str | Path) -> None:
        self.fh = Path(path).open("w", encoding="utf-8")
        self.count = 0

    def write(self, record: dict) -> None:
        self.fh.write(json.dumps(record, separators=(",", ":")) + "\n")
        self.fh.flush()
        self.count += 1

    def close(self) -> None:
        self.fh.close()


class VideoRecorder:
    """camera.mp4 + frames.csv (seq, sim timestamp in microseconds) of every rendered frame."""

    def __init__(self, out_dir: str | Path, fps: float, gimbal: bool = False) -> None:
        self.dir = Path(out_dir)
        self.fps = fps
        self.gimbal = gimbal
        self.writer = None
        self.csv = (self.dir / "frames.csv").open("w", encoding="utf-8")
        self.csv.write(
            "seq,time_us,gimbal_pitch_rad,gimbal_yaw_rad\n" if gimbal else "seq,time_us\n"
        )
        self.count = 0

    def write(
        self, seq: int, time_s: float, image: np.ndarray, gimbal: tuple[float, float] | None = None
    ) -> None:
        """One frame; ``gimbal`` (pitch, yaw from the heading, radians) when recording one."""
        if self.writer is None:
            h, w = image.shape[:2]
            path = str(self.dir / "camera.mp4")
            self.writer = open_mp4_writer(path, self.fps, (w, h))
            if not self.writer.isOpened():
                raise UserError(f"{path}: cannot open an MP4 writer")
        self.writer.write(image)
        row = f"{seq},{round(time_s * 1e6)}"
        if self.gimbal:
            pitch, yaw = gimbal if gimbal is not None else (float("nan"), float("nan"))
            row += f",{pitch:.6f},{yaw:.6f}"
        self.csv.write(row + "\n")
        self.count += 1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
        self.csv.close()
