"""Helpers for the SITL tests: free 127.0.0.1 ports, `flightsim run` as a real process."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[2]
mavlink = mavutil.mavlink


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (bind port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SitlProcess:
    """`flightsim run` started with Popen; stopped by PID with bounded waits."""

    def __init__(self, args: list[str], out: Path) -> None:
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        self.log_path = out / "process.log"
        self._log = self.log_path.open("w")
        cmd = [sys.executable, "-m", "flightsim", "run", *args, "--out", str(out)]
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )

    def wait_ready(self, timeout_s: float = 60.0) -> dict:
        """The endpoints the process announced (endpoints.json), once it is serving."""
        deadline = time.monotonic() + timeout_s
        path = self.out / "endpoints.json"
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"flightsim run exited early:\n{self.log()}")
            if path.is_file() and path.read_text().endswith("\n"):
                return json.loads(path.read_text())
            time.sleep(0.05)
        raise AssertionError(f"flightsim run not ready in {timeout_s} s:\n{self.log()}")

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def stop(self, timeout_s: float = 20.0) -> int:
        """SIGTERM (clean shutdown writes summary.json), then SIGKILL after timeout_s."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._log.close()
        return self.proc.returncode

    def summary(self) -> dict:
        return json.loads((self.out / "summary.json").read_text())


class CompanionProcess:
    """`companion run ARGS... --out OUT` started with Popen (console in OUT.log beside OUT, or
    in ``log_path``); stopped by PID with bounded waits."""

    def __init__(self, args: list[str], out: Path, log_path: Path | None = None) -> None:
        self.out = out
        self.log_path = log_path or out.parent / f"{out.name}.log"
        self._log = self.log_path.open("w")
        cmd = [sys.executable, "-m", "companion", "run", *args, "--out", str(out)]
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 20.0) -> int:
        """``sig`` (a clean stop: hand-back, summary), then SIGKILL after timeout_s."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log.close()
        return self.proc.returncode

    def summary(self) -> dict:
        return json.loads((self.out / "summary.json").read_text())


def errors_after_acquisition(steps_path: Path, truth_path: Path) -> np.ndarray:
    """Distance (m) from each frame's estimate to the true target, from the first frame with a
    detection on (steps.jsonl of `companion run` against the truth.jsonl of `flightsim run`)."""
    truth = [json.loads(x) for x in truth_path.read_text().splitlines() if x.strip()]
    t_truth = np.array([r["time_s"] for r in truth])
    target = np.array([r["target"]["position_ne"] for r in truth])
    steps = [json.loads(x) for x in steps_path.read_text().splitlines()]
    frames = [s for s in steps if s["kind"] == "frame"]
    first = next(i for i, s in enumerate(frames) if s["used"] is not None)
    errors = []
    for s in frames[first:]:
        j = min(int(np.searchsorted(t_truth, s["time_s"])), len(t_truth) - 1)
        errors.append(np.linalg.norm(np.asarray(s["estimate"]["mean_ne"]) - target[j]))
    return np.asarray(errors)


def setpoint_sim_times(tlog: Path) -> np.ndarray:
    """Sim times of the SET_ATTITUDE_TARGETs `flightsim run` received: the newest telemetry
    stamp it had sent before each, read from its flight.tlog."""
    conn = mavutil.mavlink_connection(str(tlog))
    out, boot = [], 0.0
    try:
        while (m := conn.recv_match(blocking=False)) is not None:
            if m.get_type() == "SET_ATTITUDE_TARGET":
                out.append(boot)
            elif hasattr(m, "time_boot_ms") and m.get_srcComponent() == 1:  # the sim's own
                boot = m.time_boot_ms / 1000.0
    finally:
        conn.close()
    return np.asarray(out)


@pytest.fixture
def sitl(tmp_path: Path) -> Iterator:
    """Factory: start `flightsim run ARGS...`; every process started is stopped afterwards."""
    started: list[SitlProcess] = []

    def start(*args: str, name: str = "run") -> SitlProcess:
        p = SitlProcess(list(args), tmp_path / name)
        started.append(p)
        return p

    yield start
    for p in started:
        p.stop()


def sim_for_companion(
    sitl,
    scenario: Path,
    mav_port: int,
    video: list[str],
    *,
    speedup: float,
    duration_s: float,
    extra: tuple[str, ...] = (),
) -> SitlProcess:
    """`flightsim run` for a companion started first, ready: its clock holds at 0 until the
    companion speaks (--wait-for-peer), so however long the companion takes to start, the
    target is where its prior says when the flight begins. ``video`` is the sim's video args."""
    sim = sitl(
        str(scenario), "--speedup", str(speedup), "--duration", str(duration_s),
        "--mavlink", f"udpout:127.0.0.1:{mav_port}", *video, "--wait-for-peer", *extra,
        name="sim",
    )  # fmt: skip
    sim.wait_ready()
    return sim


def companion_args(
    mav_port: int,
    video: str,
    scenario: Path,
    duration_s: float | None = None,
    *,
    engage: bool = True,
    overlay: bool = False,
) -> list[str]:
    """`companion run`'s arguments for a flight test: MAVLink in on ``mav_port`` (the simulator
    sends to it), frames from ``video`` (a source URL: sim://..., rtp://...), ``scenario``'s
    config, ``duration_s`` of flight (None: until stopped); engaged and without the overlay
    recording unless told."""
    args = ["--connect", f"udpin:127.0.0.1:{mav_port}", "--video", video, "--config", str(scenario)]
    args += ["--duration", str(duration_s)] if duration_s is not None else []
    args += ["--engage"] if engage else []
    return args + ([] if overlay else ["--no-overlay"])


def recv(conn, kind: str | list[str], timeout_s: float = 10.0, cond=None):
    """The next message of a type (and condition) within a bounded wall time, else fail."""
    kinds = [kind] if isinstance(kind, str) else kind
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kinds, blocking=True, timeout=0.2)
        if m is not None and (cond is None or cond(m)):
            return m
    raise AssertionError(f"no {kinds} within {timeout_s} s")


def command_long(conn, command: int, *params: float, timeout_s: float = 10.0):
    """Send COMMAND_LONG to 1/1 and return its COMMAND_ACK."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, command, 0, *p)
    return recv(conn, "COMMAND_ACK", timeout_s, cond=lambda m: m.command == command)
