"""What a client asks the vehicle to do: COMMAND_LONG/COMMAND_INT, SET_MODE, SET_ATTITUDE_TARGET.

Every COMMAND_LONG/COMMAND_INT gets a COMMAND_ACK (UNSUPPORTED for a command not listed in
COMMANDS, DENIED for absurd parameters), and messages it asks for follow the ACK, as in
ArduPilot. Modes are read as ArduPilot reads them (custom modes only), SET_ATTITUDE_TARGET with
ArduPlane's type_mask and only in GUIDED, and MAV_CMD_GUIDED_CHANGE_HEADING is flown by
``Guidance.steer``. The handlers are functions of the endpoint (``CommandEndpoint``: what they
use of flightsim.mavlink.endpoint.MavlinkEndpoint) and of the command.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from flightsim.mavlink.ardupilot import FORCE_DISARM_MAGIC, GUIDED, RTL, read_attitude_target
from flightsim.mavlink.common import EndpointStats, SimLike, mavlink, message_name
from flightsim.mavlink.streams import Link, message_interval_us, set_message_interval
from flightsim.mavlink.telemetry import Telemetry
from infotrack.geodesy import Home, geodetic_to_ned


class Guidance:
    """What the commands set beyond the autopilot: loiter radius, roll limit, a heading to hold."""

    def __init__(self, sim: SimLike, loiter_radius_m: float, max_roll_deg: float) -> None:
        self.sim = sim
        self.loiter_radius_m = loiter_radius_m
        self.max_roll_deg = max_roll_deg
        self.heading_target: tuple[float, float] | None = None  # (heading rad, lateral accel)

    def set_mode(self, base_mode: int, custom_mode: int) -> int:
        """ArduPilot's reading: only custom modes; an unknown custom mode FAILED."""
        if base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            if not self.sim.autopilot.set_mode(custom_mode):
                return mavlink.MAV_RESULT_FAILED
            self.heading_target = None
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_DENIED

    def set_loiter_radius(self, value: float) -> bool:
        """WP_LOITER_RAD: 10..1000 m, else refused."""
        if not 10.0 <= value <= 1000.0:
            return False
        self.loiter_radius_m = float(value)
        return True

    def steer(self) -> None:
        """Fly an active MAV_CMD_GUIDED_CHANGE_HEADING: bank-limited proportional heading hold."""
        if self.heading_target is None:
            return
        ap = self.sim.autopilot
        if int(ap.mode) != GUIDED:
            self.heading_target = None
            return
        s = self.sim.vehicle_state()
        target, accel = self.heading_target
        err = (target - float(s.yaw) + math.pi) % (2 * math.pi) - math.pi
        max_roll = min(math.atan(accel / 9.80665), math.radians(self.max_roll_deg))
        roll = max(-max_roll, min(max_roll, 1.5 * err))
        ap.set_attitude_target(self.sim.time_s, roll)


class CommandEndpoint(Protocol):
    """What the handlers use of the endpoint."""

    sim: SimLike
    home: Home
    sysid: int
    stats: EndpointStats
    guidance: Guidance
    telemetry: Telemetry
    commands: dict[int, Callable[[CommandEndpoint, Command], int]]  # COMMANDS and the gimbal's

    def for_us(self, msg: Any) -> bool: ...
    def send(self, link: Link, msg: Any) -> None: ...
    def send_named(self, link: Link, name: str) -> bool: ...


@dataclass
class Command:
    """One COMMAND_LONG or COMMAND_INT as the handlers read it."""

    link: Link
    msg: Any
    p: list[Any]  # param1..param4, then param5..7 (COMMAND_LONG) or x, y, z (COMMAND_INT)
    is_int: bool
    follow_up: list[str] = field(default_factory=list)  # messages to send after the ACK


def on_command(ep: CommandEndpoint, link: Link, msg: Any) -> None:
    """Handle a COMMAND_LONG or COMMAND_INT addressed to us and ack it."""
    if not ep.for_us(msg):
        return
    ep.stats.commands += 1
    cmd = int(msg.command)
    is_int = msg.get_type() == "COMMAND_INT"
    p = [msg.param1, msg.param2, msg.param3, msg.param4]
    if is_int:
        p += [msg.x, msg.y, msg.z]
    else:
        p += [msg.param5, msg.param6, msg.param7]
    handler = ep.commands.get(cmd)
    command = Command(link, msg, p, is_int)
    if handler is None:
        ep.stats.commands_unsupported += 1
        result = mavlink.MAV_RESULT_UNSUPPORTED
    else:
        try:
            result = handler(ep, command)
        except (ValueError, OverflowError, TypeError):  # int(NaN), int(inf): absurd parameters
            ep.stats.bad_packets += 1
            command.follow_up.clear()
            result = mavlink.MAV_RESULT_DENIED
    ep.send(
        link,
        mavlink.MAVLink_command_ack_message(
            cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        ),
    )
    for name in command.follow_up:  # requested messages follow the ACK, as in ArduPilot
        ep.send_named(link, name)


def on_set_mode(ep: CommandEndpoint, link: Link, msg: Any) -> None:
    """Handle SET_MODE; acked as ArduPilot does, with the SET_MODE message id as command."""
    if msg.target_system not in (0, ep.sysid):
        return
    result = ep.guidance.set_mode(int(msg.base_mode), int(msg.custom_mode))
    # ArduPilot acks SET_MODE with COMMAND_ACK whose command is the SET_MODE message id (11).
    ep.send(
        link,
        mavlink.MAVLink_command_ack_message(
            mavlink.MAVLINK_MSG_ID_SET_MODE,
            result,
            0,
            0,
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        ),
    )


def on_attitude_target(ep: CommandEndpoint, link: Link, msg: Any) -> None:
    """Handle SET_ATTITUDE_TARGET: GUIDED only, a unit quaternion, roll at least in use."""
    if msg.target_system not in (0, ep.sysid):
        return
    ep.stats.attitude_targets += 1
    ap = ep.sim.autopilot
    if int(ap.mode) != GUIDED:
        ep.stats.attitude_targets_ignored += 1
        return
    q = [float(v) for v in msg.q]
    if not all(math.isfinite(v) for v in q) or abs(math.fsum(v * v for v in q) - 1.0) > 0.1:
        ep.stats.attitude_targets_invalid += 1  # not a rotation: never reaches the loops
        ep.stats.attitude_targets_ignored += 1
        return
    fields = read_attitude_target(msg.type_mask, q, msg.thrust)
    if "roll" not in fields:
        ep.stats.attitude_targets_ignored += 1
        return
    ep.guidance.heading_target = None
    ok = ap.set_attitude_target(
        ep.sim.time_s, fields["roll"], fields.get("pitch"), fields.get("throttle")
    )
    if not ok:
        ep.stats.attitude_targets_ignored += 1


# ---------------------------------------------------------------- the command handlers
def _do_set_mode(ep: CommandEndpoint, c: Command) -> int:
    return ep.guidance.set_mode(int(c.p[0]), int(c.p[1]))


def _rtl(ep: CommandEndpoint, c: Command) -> int:
    return ep.guidance.set_mode(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, RTL)


def _arm_disarm(ep: CommandEndpoint, c: Command) -> int:
    ap = ep.sim.autopilot
    p = c.p
    if p[0] == 1.0:
        if ap.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_ACCEPTED if ap.arm(True) else mavlink.MAV_RESULT_FAILED
    if p[0] == 0.0:
        if not ap.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        forced = p[1] == FORCE_DISARM_MAGIC
        if not forced and ep.sim.vehicle_state().airspeed_mps > 5.0:
            return mavlink.MAV_RESULT_FAILED  # ArduPlane refuses a MAVLink disarm in flight
        return mavlink.MAV_RESULT_ACCEPTED if ap.arm(False) else mavlink.MAV_RESULT_FAILED
    return mavlink.MAV_RESULT_UNSUPPORTED


def _reposition(ep: CommandEndpoint, c: Command) -> int:
    p, is_int = c.p, c.is_int
    lat = p[4] / 1e7 if is_int else p[4]
    lon = p[5] / 1e7 if is_int else p[5]
    if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
        return mavlink.MAV_RESULT_DENIED
    frame = int(getattr(c.msg, "frame", mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT))
    alt = float(p[6])
    if not math.isfinite(alt):
        return mavlink.MAV_RESULT_DENIED
    ap = ep.sim.autopilot
    change_mode = (
        int(p[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE if math.isfinite(p[1]) else 0
    )
    if not change_mode and int(ap.mode) != GUIDED:
        return mavlink.MAV_RESULT_FAILED
    if int(ap.mode) != GUIDED and not ap.set_mode(GUIDED):
        return mavlink.MAV_RESULT_FAILED
    ned = geodetic_to_ned(lat, lon, ep.home.alt_m, ep.home)
    if alt == 0.0:
        altitude_m = None  # ArduPilot keeps the current altitude for a zero altitude
    elif frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
        altitude_m = alt - ep.home.alt_m
    else:
        altitude_m = alt
    radius = float(p[2]) if math.isfinite(p[2]) and p[2] > 0 else ep.guidance.loiter_radius_m
    ep.guidance.heading_target = None
    ap.set_loiter(np.asarray(ned[:2], float), radius, altitude_m)
    return mavlink.MAV_RESULT_ACCEPTED


def _change_heading(ep: CommandEndpoint, c: Command) -> int:
    p = c.p
    if int(ep.sim.autopilot.mode) != GUIDED:
        return mavlink.MAV_RESULT_FAILED
    if not (0.0 <= p[1] < 360.0):
        return mavlink.MAV_RESULT_DENIED
    if p[0] not in (0.0, 1.0):  # HEADING_TYPE_COURSE_OVER_GROUND, HEADING_TYPE_HEADING
        return mavlink.MAV_RESULT_DENIED
    accel = max(float(p[2]), 0.05) if math.isfinite(p[2]) else 0.05
    ep.guidance.heading_target = (math.radians(p[1]), accel)
    return mavlink.MAV_RESULT_ACCEPTED


def _change_speed(ep: CommandEndpoint, c: Command) -> int:
    """Airspeed (speed type 0) only, as ArduPlane's do_change_speed: -2 restores cruise, a
    value outside [AIRSPEED_MIN, AIRSPEED_MAX] is FAILED; the throttle parameter is ignored.
    The value holds in GUIDED until the next mode change."""
    p = c.p
    if p[0] != 0.0:
        return mavlink.MAV_RESULT_DENIED  # ground/climb/descent speed: not simulated
    ap = ep.sim.autopilot
    ok = ap.set_airspeed(None if p[1] == -2.0 else float(p[1]))
    return mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_FAILED


# Unknown message ids: FAILED, as ArduPilot answers (GCS_Common.cpp).
def _set_message_interval(ep: CommandEndpoint, c: Command) -> int:
    name = message_name(int(c.p[0]))
    if name is None or not ep.telemetry.knows(name):
        return mavlink.MAV_RESULT_FAILED
    return set_message_interval(c.link, name, float(c.p[1]), ep.sim.time_s)


def _get_message_interval(ep: CommandEndpoint, c: Command) -> int:
    msg_id = int(c.p[0])
    name = message_name(msg_id)
    if name is None or not ep.telemetry.knows(name):
        ep.send(c.link, mavlink.MAVLink_message_interval_message(msg_id & 0xFFFF, 0))
        return mavlink.MAV_RESULT_FAILED
    us = message_interval_us(c.link, name)
    ep.send(c.link, mavlink.MAVLink_message_interval_message(msg_id, us))
    return mavlink.MAV_RESULT_ACCEPTED


def _request_message(ep: CommandEndpoint, c: Command) -> int:
    name = message_name(int(c.p[0]))
    if name is None or not ep.telemetry.knows(name):
        return mavlink.MAV_RESULT_FAILED
    c.follow_up.append(name)
    return mavlink.MAV_RESULT_ACCEPTED


def _request_version(ep: CommandEndpoint, c: Command) -> int:
    c.follow_up.append("AUTOPILOT_VERSION")
    return mavlink.MAV_RESULT_ACCEPTED


def _request_protocol(ep: CommandEndpoint, c: Command) -> int:
    c.follow_up.append("PROTOCOL_VERSION")
    return mavlink.MAV_RESULT_ACCEPTED


# The commands the endpoint answers (anything else: UNSUPPORTED); a handler returns a MAV_RESULT.
COMMANDS: dict[int, Callable[[CommandEndpoint, Command], int]] = {
    mavlink.MAV_CMD_DO_SET_MODE: _do_set_mode,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    mavlink.MAV_CMD_DO_REPOSITION: _reposition,
    mavlink.MAV_CMD_GUIDED_CHANGE_HEADING: _change_heading,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_version,
    mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: _request_protocol,
}
