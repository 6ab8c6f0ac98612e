"""`companion replay` across an autopilot reboot (issue 21, part 3): a log made by restarting
the simulator mid-flight. One logger (pymavlink on UDP, writing a tlog with its own clock, as a
ground station does) listens while `flightsim run --record` flies 25 s of sim time and is
stopped by PID, and a second `flightsim run` starts again from boot time 0. The two recordings
are joined (video and frames file: the frame clock restarts with the autopilot's, as a recorder
stamping frames on the autopilot clock writes it). The replay must map the second boot onto its
clock and track on both sides of the reboot."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from pymavlink import mavutil

from companion.cli import main

from .conftest import ROOT, SCENARIO, free_udp_port, stop

SEGMENT_S = 25.0  # sim seconds flown by each boot


class TlogLogger:
    """A ground-station logger: every packet to 127.0.0.1:PORT into a tlog (its own clock)."""

    def __init__(self, port: int, path: Path) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
        self.fh = path.open("wb")
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="logger", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() != "BAD_DATA":
                usec = int(time.time() * 1e6) & ~3
                self.fh.write(struct.pack(">Q", usec) + bytes(m.get_msgbuf()))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)
        self.fh.close()
        self.conn.close()


def _sim_time(truth: Path) -> float:
    if not truth.is_file():
        return -1.0
    lines = truth.read_text().splitlines()
    for line in reversed(lines[-3:]):
        try:
            return float(json.loads(line)["time_s"])
        except (ValueError, KeyError):
            continue
    return -1.0


def _fly_one_boot(port: int, out: Path, log: Path) -> None:
    """`flightsim run --record` until SEGMENT_S of sim time, then stopped by PID (SIGTERM)."""
    with log.open("w") as fh:
        sim = subprocess.Popen(
            [
                sys.executable, "-m", "flightsim", "run", str(SCENARIO), "--record",
                "--speedup", "100", "--video-port", "-1",
                "--mavlink", f"udpout:127.0.0.1:{port}", "--out", str(out),
            ],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=fh,
            stderr=subprocess.STDOUT,
            env=os.environ | {"OPENBLAS_NUM_THREADS": "1"},
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 180
            while time.monotonic() < deadline and sim.poll() is None:
                if _sim_time(out / "truth.jsonl") >= SEGMENT_S:
                    break
                time.sleep(0.1)
        finally:
            stop(sim)
    assert sim.returncode == 0, log.read_text()[-2000:]


def _join(boots: list[Path], dst: Path) -> tuple[Path, Path]:
    """One video and one frames file of the boots' recordings, in order."""
    video, frames = dst / "camera.avi", dst / "frames.csv"
    writer = None
    rows = ["seq,time_us"]
    for b in boots:
        lines = (b / "frames.csv").read_text().splitlines()[1:]
        cap = cv2.VideoCapture(str(b / "camera.mp4"))
        n = 0
        while n < len(lines):
            ok, image = cap.read()
            if not ok:
                break
            if writer is None:
                h, w = image.shape[:2]
                writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (w, h))
            writer.write(image)
            n += 1
        cap.release()
        rows += lines[:n]  # a frame row only for a frame in the video
    writer.release()
    frames.write_text("\n".join(rows) + "\n")
    return video, frames


@pytest.fixture(scope="module")
def rebooted(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("reboot")
    port = free_udp_port()
    logger = TlogLogger(port, d / "gcs.tlog")
    try:
        for name in ("boot1", "boot2"):
            _fly_one_boot(port, d / name, d / f"{name}.log")
        time.sleep(0.5)  # the last packets into the logger
    finally:
        logger.close()
    video, frames = _join([d / "boot1", d / "boot2"], d)
    cfg = d / "fast.toml"
    cfg.write_text(SCENARIO.read_text().replace("particles = 500", "particles = 250"))
    return {"dir": d, "tlog": d / "gcs.tlog", "video": video, "frames": frames, "config": cfg}


def _truth(path: Path) -> tuple[np.ndarray, np.ndarray]:
    rows = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return np.array([r["time_s"] for r in rows]), np.array(
        [r["target"]["position_ne"] for r in rows]
    )


def test_replay_tracks_on_both_sides_of_an_autopilot_reboot(rebooted, tmp_path: Path) -> None:
    out = tmp_path / "o"
    argv = [
        "replay", "--video", str(rebooted["video"]), "--telemetry", str(rebooted["tlog"]),
        "--frames", str(rebooted["frames"]), "--config", str(rebooted["config"]),
        "--out", str(out), "--no-overlay", "--no-plots",
    ]  # fmt: skip
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["reboots"] == 1 and s["frame_clock_restarts"] == 1, s["boots"]
    (boot,) = s["boots"]
    assert boot["before_s"] >= SEGMENT_S - 1.0 and boot["after_s"] < 5.0, boot
    assert "logger's clock" in boot["gap_from"]  # the gap the logger saw, not a guess
    assert any("autopilot reboot" in w for w in s["warnings"])
    assert s["frames_processed"] >= 0.95 * s["frames_read"], s
    steps = [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]
    frames = [r for r in steps if r["kind"] == "frame"]
    times = [r["time_s"] for r in frames]
    assert times == sorted(times)  # one continuous replay clock
    for n, name in ((1, "boot1"), (2, "boot2")):
        mine = [r for r in frames if r["boot"] == n]
        assert len(mine) >= 200, (n, len(mine))
        t_truth, target = _truth(rebooted["dir"] / name / "truth.jsonl")
        first = next(i for i, r in enumerate(mine) if r["used"] is not None)
        after = [r for r in mine[first:] if r["boot_time_s"] >= mine[first]["boot_time_s"] + 2.0]
        assert sum(r["used"] is not None for r in after) >= 5, (n, "detections")
        err = []
        for r in after:
            j = min(int(np.searchsorted(t_truth, r["boot_time_s"])), len(t_truth) - 1)
            err.append(np.linalg.norm(np.asarray(r["estimate"]["mean_ne"]) - target[j]))
        rms = float(np.sqrt(np.mean(np.square(err))))
        assert rms <= 15.0, (n, rms, float(np.median(err)))


def test_a_reboot_needs_both_streams_and_maps_the_frames_after_it() -> None:
    """The rule on its own: a restart confirmed in both streams is a reboot, one stream going
    back is a glitch; the boots are shifted by the logger's gap; frames follow their boot."""
    from companion.replay.reboots import (
        boot_offsets,
        epochs_of,
        frame_epochs,
        paired_reboots,
        restart_points,
    )

    first, second = np.arange(0.0, 30.0, 0.1), np.arange(0.5, 10.0, 0.1)
    att = np.concatenate([first, second])
    pos = np.concatenate([first + 0.05, second + 0.05])
    glitch = np.concatenate(
        [first[:100], first[100:130] - 5.0, first[130:]]
    )  # 3 s stamped 5 s back
    restarts_a, restarts_p = restart_points(att), restart_points(pos)
    assert [r[0] for r in restarts_a] == [len(first)] and len(restart_points(glitch)) == 1
    reboots = paired_reboots(restarts_a, restarts_p)
    assert len(reboots) == 1 and paired_reboots(restart_points(glitch), []) == []
    ep_a, ep_p = epochs_of(len(att), [reboots[0][0]]), epochs_of(len(pos), [reboots[0][1]])
    logged_a = np.concatenate([first, 30.0 + 4.0 + (second - 0.5)])  # the logger saw 4 s pass
    logged_p = logged_a + 0.05
    offsets, how = boot_offsets([(att, logged_a, ep_a), (pos, logged_p, ep_p)], 2, 0.5)
    assert offsets[1] + second[0] == pytest.approx(first[-1] + 0.05 + 4.1, abs=0.06)
    assert "logger" in how[0]
    none = np.full(len(att), np.nan)
    offsets, how = boot_offsets([(att, none, ep_a), (pos, none, ep_p)], 2, 0.5)
    assert offsets[1] + second[0] == pytest.approx(first[-1] + 0.05 + 1.0) and "least" in how[0]
    frames = np.concatenate([np.arange(0.0, 30.0, 0.1), np.arange(1.0, 9.0, 0.1)])
    assert frame_epochs(frames).tolist() == [0] * 300 + [1] * 80
