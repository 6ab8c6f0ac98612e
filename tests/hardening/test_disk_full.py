"""A full disk under `companion run` (issue 21, part 4): a tmpfs with a size limit holds --out;
while the companion is engaged against `flightsim run` the disk is filled to the last byte. The
companion must keep tracking and commanding at its rate, not exit, warn at most once per
interval per file, count the records and frames it could not write, and still leave its
summary (the room kept for it), with no half-written line in steps.jsonl."""

from __future__ import annotations

import json
import re
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

from tests.sitl.conftest import (
    ROOT,
    CompanionProcess,
    companion_args,
    free_port,
    setpoint_sim_times,
    sim_for_companion,
)

SCENARIO = ROOT / "tests" / "data" / "e2e_track.toml"
SIM_S = 60.0


def _mount_tmpfs(where: Path, size: str) -> None:
    where.mkdir()
    cmd = ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot mount a size-limited tmpfs here ({exc}): no small disk to fill")
    if res.returncode != 0:
        reason = res.stderr.strip() or f"mount exited {res.returncode}"
        print(f"skipped: cannot mount a size-limited tmpfs: {reason}")
        pytest.skip(f"cannot mount a size-limited tmpfs here: {reason}")


def _unmount(where: Path) -> None:
    subprocess.run(["umount", "-l", str(where)], capture_output=True, timeout=20)


def _fill(disk: Path) -> int:
    """Write a filler file until the filesystem refuses another byte; its size."""
    n = 0
    with (disk / "filler").open("wb", buffering=0) as fh:
        for chunk in (1 << 20, 1 << 14, 1 << 10, 1):
            while True:
                try:
                    fh.write(b"\xff" * chunk)
                    n += chunk
                except OSError:
                    break
    return n


def _last_step_time(steps: Path) -> float | None:
    lines = steps.read_text().splitlines() if steps.is_file() else []
    for line in reversed(lines):
        try:
            return float(json.loads(line)["time_s"])
        except (ValueError, KeyError):
            continue
    return None


@pytest.mark.slow
@pytest.mark.e2e
def test_disk_full_during_companion_run(sitl, tmp_path):
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "24m")
    try:
        _run_and_fill(sitl, tmp_path, disk)
    finally:
        _unmount(disk)


def _run_and_fill(sitl, tmp_path: Path, disk: Path) -> None:
    mav_port, video_port = free_port(), free_port(socket.SOCK_STREAM)
    source = f"sim://127.0.0.1:{video_port}"
    args = companion_args(mav_port, source, SCENARIO, SIM_S, overlay=True)  # the overlay fills too
    comp = CompanionProcess(args, disk / "run", log_path=tmp_path / "companion.log")  # off the disk
    filled_at = None
    try:
        # the sim outlives the companion; stopped by PID below
        video = ["--video-port", str(video_port)]
        sim = sim_for_companion(sitl, SCENARIO, mav_port, video, speedup=2, duration_s=300)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and comp.proc.poll() is None:
            t = _last_step_time(comp.out / "steps.jsonl")
            if t is not None and t >= 15.0:  # engaged and tracking for a while: fill the disk
                filled_at = t
                _fill(disk)
                break
            time.sleep(0.2)
        assert filled_at is not None, comp.log()[-3000:]
        rc = comp.proc.wait(timeout=200)  # it must run on to its --duration
    finally:
        comp.stop(signal.SIGTERM, timeout_s=15)
    sim.stop()
    text = comp.log_path.read_text()
    assert rc == 0, text[-3000:]
    summary = comp.out / "summary.json"  # written: its room was kept
    shutil.copy(summary, tmp_path / "summary.json")  # kept after the disk is unmounted
    s = json.loads(summary.read_text())
    assert s["autopilot_time_s"] >= SIM_S - 1.0  # ran to the end, through the full disk
    lost = s["lost_writes"]
    files = lost["files"]
    assert files["steps.jsonl"]["lost"] > 0 and files["companion.tlog"]["lost"] > 0, lost
    assert files["overlay.mp4"]["lost"] > 0, lost
    assert lost["lost"] == sum(f["lost"] for f in files.values())
    assert "No space left on device" in files["steps.jsonl"]["last_error"]
    # what was written is whole: every line of steps.jsonl parses
    lines = (comp.out / "steps.jsonl").read_text().splitlines()
    assert len(lines) == files["steps.jsonl"]["written"]
    records = [json.loads(x) for x in lines]
    frames_logged = sum(r["kind"] == "frame" for r in records)
    # tracking went on after the disk filled: more frames processed than could be logged
    assert s["frames_processed"] > frames_logged + 100, (s["frames_processed"], frames_logged)
    # warned at most once per 10 s per file (plus the first), not once per record
    wall = s["wall_s"]
    for name in ("steps.jsonl", "companion.tlog", "overlay.mp4"):
        n = len(re.findall(rf"{re.escape(name)}: (cannot write|frame not written)", text))
        assert 1 <= n <= 2 + wall / 10.0, (name, n, wall)
    # setpoints kept their rate after the disk filled (on the autopilot's clock)
    sp = setpoint_sim_times(sim.out / "flight.tlog")
    after = sp[sp > filled_at + 2.0]
    span = after[-1] - after[0]
    assert span >= 30.0 and len(after) / span >= 9.0, (len(after), span)
    assert s["setpoint_rate_hz"] >= 9.0
