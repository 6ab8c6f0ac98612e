"""A scripted MAVLink autopilot peer for link tests (the stand-in for a physical ArduPlane/PX4,
which cannot run here): real pymavlink over real UDP on 127.0.0.1, in a thread of the test."""

from __future__ import annotations

import math
import threading
import time

from pymavlink import mavutil

mavlink = mavutil.mavlink
PX4_HOLD = (4 << 16) | (3 << 24)
PX4_OFFBOARD = 6 << 16


class FakeAutopilot:
    """Streams HEARTBEAT, ATTITUDE, GLOBAL_POSITION_INT, HOME_POSITION; records what it receives.
    Answers PARAM_REQUEST_READ for the names in ``params`` (an older ArduPlane's, say).

    ``autopilot`` is MAV_AUTOPILOT_PX4 (12) or ARDUPILOTMEGA (3). DO_SET_MODE switches its mode
    (PX4 refuses OFFBOARD unless setpoints arrived in the last 0.5 s, as PX4 does). ATTITUDE and
    GLOBAL_POSITION_INT go at ``telemetry_hz`` (at most 50) whatever SET_MESSAGE_INTERVAL asks:
    the command is acknowledged ACCEPTED and ignored, as a capped link does.
    """

    def __init__(
        self,
        port: int,
        autopilot: int,
        custom_mode: int,
        params: dict[str, float] | None = None,
        telemetry_hz: float = 50.0,
    ) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect="ardupilotmega"
        )
        self.autopilot = autopilot
        self.custom_mode = custom_mode
        self.silent = False  # neither sends nor hears
        self.mute = False  # stops sending but still records what arrives
        self.setpoints: list[tuple[float, int]] = []  # (wall time, custom mode at arrival)
        self.mode_commands: list[tuple[float, tuple[float, float, float]]] = []
        self.params = dict(params or {})  # answered to PARAM_REQUEST_READ by name
        self.param_requests: list[str] = []
        self.speed_commands: list[float] = []  # DO_CHANGE_SPEED airspeeds
        self.received: list[str] = []
        self.last: dict = {}  # message type -> the newest message of it received
        self.interval_requests: list[tuple[float, int, float]] = []  # (time, msg id, interval us)
        self.telemetry_every = max(1, round(50.0 / telemetry_hz))  # in 20 ms ticks
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True) for f in (self._tx, self._rx)]
        for t in self._threads:
            t.start()

    def _tx(self) -> None:
        k = 0
        while not self._stop.wait(0.02):
            if self.silent or self.mute:
                continue
            now = time.monotonic()
            boot_ms = int((now - self.t0) * 1000)
            m = self.conn.mav
            if k % 50 == 0:
                base = (
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                )
                m.heartbeat_send(
                    mavlink.MAV_TYPE_FIXED_WING,
                    self.autopilot,
                    base,
                    self.custom_mode,
                    mavlink.MAV_STATE_ACTIVE,
                )
                m.home_position_send(473977000, 85456000, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
            t = now - self.t0
            yaw = 0.1 * t
            if k % self.telemetry_every:
                k += 1
                continue
            m.attitude_send(
                boot_ms, 0.0, 0.05, math.atan2(math.sin(yaw), math.cos(yaw)), 0.0, 0.0, 0.1
            )
            m.global_position_int_send(
                boot_ms, 473977000 + int(100 * t), 85456000, 638000, 150000, 200, 0, 0, 0
            )
            k += 1

    def _rx(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or self.silent:
                continue
            kind = msg.get_type()
            self.received.append(kind)
            self.last[kind] = msg
            now = time.monotonic()
            if kind == "SET_ATTITUDE_TARGET":
                self.setpoints.append((now, self.custom_mode))
            elif kind == "PARAM_REQUEST_READ":
                name = msg.param_id
                self.param_requests.append(name)
                if name in self.params:  # a name the firmware lacks is not answered
                    self.conn.mav.param_value_send(
                        name.encode(),
                        self.params[name],
                        mavlink.MAV_PARAM_TYPE_INT16,
                        len(self.params),
                        sorted(self.params).index(name),
                    )
            elif kind == "COMMAND_LONG":
                result = mavlink.MAV_RESULT_ACCEPTED
                if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                    self.mode_commands.append((now, (msg.param1, msg.param2, msg.param3)))
                    result = self._set_mode(now, msg.param2, msg.param3)
                elif msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.interval_requests.append((now, int(msg.param1), float(msg.param2)))
                elif msg.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
                    self.speed_commands.append(float(msg.param2))
                self.conn.mav.command_ack_send(msg.command, result)

    def _set_mode(self, now: float, main: float, sub: float) -> int:
        if self.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            recent = [t for t, _ in self.setpoints if now - t < 0.5]
            if int(main) == 6 and not recent:
                return mavlink.MAV_RESULT_DENIED
            self.custom_mode = (int(main) << 16) | (int(sub) << 24)
        else:
            self.custom_mode = int(main)
        return mavlink.MAV_RESULT_ACCEPTED

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        self.conn.close()
