"""A real recorded dataset for the replay tests: `flightsim run --record` of the bundled
flight-experiment scenario (30 s of sim time; the target is first in view at about 12 s) while
MAVProxy logs its own tlog from the same flight. Made once per session in a tmp dir; both
processes are stopped by PID with bounded waits."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "configs" / "scenarios" / "flight-experiment.toml"
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
SIM_S = 30.0


@dataclass(frozen=True)
class Dataset:
    dir: Path
    video: Path
    frames: Path
    tlog: Path
    truth: Path
    mavproxy_tlog: Path | None
    config: Path  # the scenario with 250 particles (tracking tests)
    tiny: Path  # with 100 particles (robustness tests: alignment, skipping, counting)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_udp_bound(port: int, timeout_s: float = 20.0) -> None:
    """Until some process has bound 127.0.0.1:``port`` (MAVProxy listening), bounded."""
    needle = f":{port:04X} "
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if needle in Path("/proc/net/udp").read_text():
            return
        time.sleep(0.05)


def last_attitude_ms(tlog: Path) -> int:
    """The newest ATTITUDE time_boot_ms in a tlog (-1 if none or no file yet)."""
    from pymavlink import mavutil

    if not tlog.is_file():
        return -1
    conn = mavutil.mavlink_connection(str(tlog))
    last = -1
    try:
        while (m := conn.recv_match(type="ATTITUDE", blocking=False)) is not None:
            last = max(last, int(m.time_boot_ms))
    finally:
        conn.close()
    return last


def wait_tlog_reaches(tlog: Path, time_ms: int, timeout_s: float = 30.0) -> None:
    """Until MAVProxy's tlog holds the flight's last ATTITUDE (a busy machine delays its relay by
    seconds: stopped earlier, it lost the last 3 s of the flight), bounded."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and last_attitude_ms(tlog) < time_ms:
        time.sleep(0.2)


def stop(proc: subprocess.Popen, timeout_s: float = 15.0) -> None:
    """SIGTERM, bounded wait, SIGKILL."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.fixture(scope="session")
def dataset(tmp_path_factory) -> Dataset:
    d = tmp_path_factory.mktemp("replay_dataset")
    port = free_udp_port()
    mp = None
    mp_log = None
    if MAVPROXY.is_file():
        (d / "mavproxy").mkdir()
        mp_log = (d / "mavproxy.log").open("w")
        mp = subprocess.Popen(
            [
                sys.executable,
                str(MAVPROXY),
                f"--master=udpin:127.0.0.1:{port}",
                f"--logfile={d / 'mavproxy' / 'mavproxy.tlog'}",
                f"--state-basedir={d / 'mavproxy'}",
                "--default-modules=link",
                "--daemon",
                "--non-interactive",
            ],
            cwd=d,
            stdin=subprocess.DEVNULL,
            stdout=mp_log,
            stderr=subprocess.STDOUT,
        )
        wait_udp_bound(port)  # else the first packets of the flight are missing from its tlog
    sim_log = (d / "flightsim.log").open("w")
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "flightsim",
            "run",
            str(SCENARIO),
            "--record",
            "--duration",
            str(SIM_S),
            "--speedup",
            "100",
            "--video-port",
            "-1",
            "--mavlink",
            f"udpout:127.0.0.1:{port}",
            "--out",
            str(d / "sim"),
        ],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=sim_log,
        stderr=subprocess.STDOUT,
        env=os.environ | {"OPENBLAS_NUM_THREADS": "1"},
    )
    try:
        rc = sim.wait(timeout=240)
    except subprocess.TimeoutExpired:
        rc = None
    finally:
        stop(sim)
        sim_log.close()
        if mp is not None:
            wait_tlog_reaches(
                d / "mavproxy" / "mavproxy.tlog", last_attitude_ms(d / "sim" / "flight.tlog")
            )
            stop(mp)
            mp_log.close()
    assert rc == 0, (d / "flightsim.log").read_text()[-2000:]
    cfg = d / "fast.toml"
    text = SCENARIO.read_text()
    assert "particles = 500" in text
    cfg.write_text(text.replace("particles = 500", "particles = 250"))
    tiny = d / "tiny.toml"
    tiny.write_text(text.replace("particles = 500", "particles = 100"))
    mp_tlog = d / "mavproxy" / "mavproxy.tlog"
    return Dataset(
        d,
        d / "sim" / "camera.mp4",
        d / "sim" / "frames.csv",
        d / "sim" / "flight.tlog",
        d / "sim" / "truth.jsonl",
        mp_tlog if mp_tlog.is_file() and mp_tlog.stat().st_size > 0 else None,
        cfg,
        tiny,
    )


@pytest.fixture
def work(tmp_path: Path, dataset: Dataset) -> Path:
    """A private copy of the recorded files (tests may damage them)."""
    for p in (dataset.video, dataset.frames, dataset.tlog, dataset.truth):
        shutil.copy(p, tmp_path / p.name)
    return tmp_path
