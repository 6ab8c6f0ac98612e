"""Real ground-station software against a real `flightsim run` on 127.0.0.1 (issue 5, item 5).

MAVProxy (a subprocess, driven on its console) sees the vehicle, its mode and arming state, and
changes mode and arming; MAVSDK (native v4 binding, in process) discovers an ArduPilot fixed-wing,
reads position, attitude and flight mode, the version (AUTOPILOT_VERSION) and every parameter,
as a QGroundControl-style connection does, and commands RTL. A pymavlink observer on the second
(TCP) link checks that the vehicle really did what the clients asked.
"""

from __future__ import annotations

import math
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flightsim.scenario import load_scenario

from .conftest import free_port, mavlink, mavutil, recv

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
MAVPROXY_MODULES = "mode,arm,param,cmdlong,link,signing,ftp,wp"


class Console:
    """A MAVProxy console over pipes: send lines, wait (bounded) for text in its output."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        self.proc = subprocess.Popen(
            args,
            cwd=cwd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
        )
        os.set_blocking(self.proc.stdout.fileno(), False)
        self.text = ""
        self.mark = 0

    def wait_for(self, needle: str, timeout_s: float = 30.0) -> None:
        """Wait for ``needle`` in the output printed since the last wait_for."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            i = self.text.find(needle, self.mark)
            if i >= 0:
                self.mark = i + len(needle)
                return
            ready, _, _ = select.select([self.proc.stdout], [], [], 0.2)
            if ready:
                self.text += self.proc.stdout.read() or ""
            if self.proc.poll() is not None:
                break
        raise AssertionError(f"MAVProxy never printed {needle!r}; output:\n{self.text}")

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
            except OSError:
                pass
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout=5)


def _start_pair(sitl):
    """A sim with a UDP link for the client and a TCP link for our observer."""
    udp, tcp = free_port(), free_port(socket.SOCK_STREAM)
    proc = sitl(
        "demo", "--mavlink", f"udpout:127.0.0.1:{udp}", "--mavlink", f"tcpin:127.0.0.1:{tcp}",
        "--video-port", "-1",
    )  # fmt: skip
    proc.wait_ready()
    observer = mavutil.mavlink_connection(
        f"tcp:127.0.0.1:{tcp}", source_system=250, source_component=190
    )
    recv(observer, "HEARTBEAT", 60.0)
    return proc, udp, observer


def _heartbeat(observer, cond, timeout_s: float = 15.0):
    return recv(observer, "HEARTBEAT", timeout_s, cond=lambda m: m.get_srcSystem() == 1 and cond(m))


def test_mavproxy_shows_vehicle_mode_and_arming(sitl, tmp_path: Path) -> None:
    assert MAVPROXY.is_file(), "MAVProxy missing: `make test` installs it (see Makefile)"
    proc, udp, observer = _start_pair(sitl)
    console = Console(
        [
            sys.executable,
            str(MAVPROXY),
            f"--master=udpin:127.0.0.1:{udp}",
            f"--state-basedir={tmp_path}",
            f"--default-modules={MAVPROXY_MODULES}",
        ],
        tmp_path,
    )
    try:
        console.wait_for("Detected vehicle 1:1", 60)
        console.wait_for("ARMED")
        console.wait_for("Mode LOITER")
        console.send("mode GUIDED")
        console.wait_for("DO_SET_MODE: ACCEPTED")
        _heartbeat(observer, lambda m: m.custom_mode == 15)
        console.wait_for("GUIDED>")
        console.send("disarm")  # in flight, not forced: refused like ArduPlane
        console.wait_for("COMPONENT_ARM_DISARM: FAILED")
        console.send("disarm force")
        console.wait_for("COMPONENT_ARM_DISARM: ACCEPTED")
        console.wait_for("DISARMED")
        _heartbeat(observer, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        console.send("arm throttle")
        console.wait_for("COMPONENT_ARM_DISARM: ACCEPTED")
        _heartbeat(observer, lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        console.send("mode RTL")
        console.wait_for("RTL>")
        _heartbeat(observer, lambda m: m.custom_mode == 11)
        console.send("param show SYSID_THISMAV")
        console.wait_for("SYSID_THISMAV")
    finally:
        console.stop()
        observer.close()
        assert proc.stop() == 0, proc.log()
    assert (tmp_path / "mav.tlog").stat().st_size > 0  # MAVProxy's own log of the session


def _eventually(check, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, f"{check} never became true"
        time.sleep(0.1)


def test_mavsdk_discovers_ardupilot_plane_and_reads_it(sitl) -> None:
    from mavsdk import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.info import Info
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    home = load_scenario("demo").home
    proc, udp, observer = _start_pair(sitl)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{udp}")) == 0  # SUCCESS
        system = sdk.first_autopilot(30.0)
        assert system is not None and system.get_system_id() == 1
        assert system.autopilot_type() == Autopilot.ARDUPILOT
        assert system.vehicle_type() == Vehicle.FIXED_WING
        telemetry = Telemetry(system)
        deadline = time.monotonic() + 20.0
        while telemetry.attitude_euler().timestamp_us == 0 or math.isnan(
            telemetry.position().latitude_deg
        ):
            assert time.monotonic() < deadline, "no attitude/position from MAVSDK"
            time.sleep(0.2)
        pos = telemetry.position()
        assert abs(pos.latitude_deg - home.lat_deg) < 0.02
        assert abs(pos.longitude_deg - home.lon_deg) < 0.03
        assert abs(pos.relative_altitude_m - 150.0) < 25.0
        att = telemetry.attitude_euler()
        assert abs(att.roll_deg) < 60.0 and abs(att.pitch_deg) < 30.0
        _eventually(telemetry.armed)  # from HEARTBEAT, 1 Hz
        _eventually(lambda: telemetry.flight_mode() == FlightMode.HOLD)  # ArduPlane LOITER
        version = Info(system).get_version()
        assert version.flight_sw_major == 4
        params = Param(system).get_all_params()
        names = {p.name for p in params.int_params} | {p.name for p in params.float_params}
        assert {"SYSID_THISMAV", "SR0_EXTRA1", "WP_LOITER_RAD"} <= names
        Action(system).return_to_launch()
        _heartbeat(observer, lambda m: m.custom_mode == 11)
    finally:
        sdk.destroy()
        observer.close()
        assert proc.stop() == 0, proc.log()
