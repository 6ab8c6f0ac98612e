"""The Gimbal Protocol v2 as ArduPilot 4.5 presents a gimbal it drives itself (AP_Mount).

The autopilot (this endpoint, component 1) is the gimbal manager of one gimbal device, reported as
``gimbal_device_id`` 1 (ArduPilot's instance + 1; a non-MAVLink gimbal has no component of its
own, so there is no MAV_COMP_ID_GIMBAL 154 here). It sends GIMBAL_MANAGER_INFORMATION and
GIMBAL_DEVICE_INFORMATION on request, GIMBAL_MANAGER_STATUS and GIMBAL_DEVICE_ATTITUDE_STATUS
streamed (and on request), and obeys MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW (COMMAND_LONG or _INT),
MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, GIMBAL_MANAGER_SET_PITCHYAW and GIMBAL_MANAGER_SET_ATTITUDE.

As AP_Mount: a gimbal device id of 0 (the primary) or 1 is this gimbal, any other is FAILED (a
message: ignored); the RETRACT and NEUTRAL flags win over angles; a pitch/yaw angle pair (both
not NaN) is an angle target, clamped to the limits; else a rate pair is a rate target; all four
NaN set the yaw lock; anything else (one angle of a pair, or angles and rates both in a message)
is refused. Primary control is recorded and reported, not enforced (AP_Mount obeys any sender).
Where this endpoint is stricter: a yaw frame comes from YAW_IN_VEHICLE_FRAME / YAW_IN_EARTH_FRAME
when one is set (both at once is refused), else from YAW_LOCK; an infinite angle or rate, flags
that are not a whole number, a non-unit quaternion are refused (DENIED). Every refused request is
counted (``GimbalStats``, summary.json ``mavlink.gimbal``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from flightsim.gimbal import MODE_NEUTRAL, MODE_RETRACT, SimGimbal
from flightsim.mavlink.common import mavlink
from infotrack.quaternion import euler_from_quaternion, quaternion_from_euler

DEVICE_ID = 1  # gimbal_device_id of the one gimbal (ArduPilot: instance 0 + 1)
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
FAILED = mavlink.MAV_RESULT_FAILED
DENIED = mavlink.MAV_RESULT_DENIED


class Malformed(ValueError):
    """A request the protocol does not allow (refused and counted)."""


@dataclass
class GimbalStats:
    """What the gimbal manager was asked and what it did with it."""

    commands_accepted: int = 0
    commands_refused: int = 0  # ACKed FAILED or DENIED
    messages_obeyed: int = 0  # GIMBAL_MANAGER_SET_PITCHYAW / _SET_ATTITUDE
    messages_ignored: int = 0
    malformed: int = 0  # refused or ignored as malformed (NaN/inf where not allowed, bad flags)

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def _device_ok(value: float) -> bool:
    """AP_Mount's gimbal_device_id lookup: a whole number, 0 (primary) or ours."""
    return math.isfinite(value) and value == math.floor(value) and int(value) in (0, DEVICE_ID)


def _yaw_in_earth_frame(flags: int) -> bool:
    """The frame a request's yaw is in, from its GIMBAL_MANAGER_FLAGS."""
    vehicle = bool(flags & mavlink.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME)
    earth = bool(flags & mavlink.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME)
    if vehicle and earth:
        raise Malformed("YAW_IN_VEHICLE_FRAME and YAW_IN_EARTH_FRAME both set")
    if vehicle or earth:
        return earth
    return bool(flags & mavlink.GIMBAL_MANAGER_FLAGS_YAW_LOCK)


def _whole_flags(value: float) -> int:
    if not (math.isfinite(value) and value == math.floor(value) and 0 <= value < 2**32):
        raise Malformed(f"flags {value!r} are not a 32-bit whole number")
    return int(value)


class GimbalManager:
    """The endpoint's gimbal manager: message builders, command and message handlers."""

    def __init__(self, sim: Any) -> None:
        self.sim = sim
        self.gimbal: SimGimbal = sim.gimbal
        self.stats = GimbalStats()

    # ---- what the endpoint registers ----------------------------------------------------------
    def builders(self) -> dict[str, Callable[[], Any]]:
        """Message name -> builder of the message as of now (Telemetry.extra)."""
        return {
            "GIMBAL_MANAGER_INFORMATION": self.manager_information,
            "GIMBAL_MANAGER_STATUS": self.manager_status,
            "GIMBAL_DEVICE_INFORMATION": self.device_information,
            "GIMBAL_DEVICE_ATTITUDE_STATUS": self.device_attitude_status,
        }

    def commands(self) -> dict[int, Callable[[Any, Any], int]]:
        """MAV_CMD -> handler(endpoint, Command) returning a MAV_RESULT."""
        return {
            mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: self._counted(self.do_pitchyaw),
            mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: self._counted(self.do_configure),
        }

    def message_handlers(self, for_us: Callable[[Any], bool]) -> dict[str, Callable]:
        """MAVLink name -> handler(link, msg) of the two setpoint messages."""

        def handle(obey: Callable[[Any], bool]) -> Callable[[Any, Any], None]:
            def handler(link: Any, msg: Any) -> None:
                if not for_us(msg):
                    return
                try:
                    obeyed = obey(msg)
                except Malformed:
                    self.stats.malformed += 1
                    obeyed = False
                if obeyed:
                    self.stats.messages_obeyed += 1
                else:
                    self.stats.messages_ignored += 1

            return handler

        return {
            "GIMBAL_MANAGER_SET_PITCHYAW": handle(self.set_pitchyaw),
            "GIMBAL_MANAGER_SET_ATTITUDE": handle(self.set_attitude),
        }

    def _counted(self, handler: Callable[[Any, Any], int]) -> Callable[[Any, Any], int]:
        def run(ep: Any, c: Any) -> int:
            try:
                result = handler(ep, c)
            except Malformed:
                self.stats.malformed += 1
                result = DENIED
            if result == ACCEPTED:
                self.stats.commands_accepted += 1
            else:
                self.stats.commands_refused += 1
            return result

        return run

    # ---- requests -----------------------------------------------------------------------------
    def _point(self, flags: int, values: tuple[float, ...], *, command: bool) -> bool:
        """AP_Mount's reading of a pitch/yaw request (pitch, yaw, pitch rate, yaw rate: radians,
        rad/s); False for half a pair (FAILED). A message with angles and rates is malformed; a
        command with both takes the angles."""
        if flags & mavlink.GIMBAL_MANAGER_FLAGS_RETRACT:
            self.gimbal.set_mode(MODE_RETRACT)
            return True
        if flags & mavlink.GIMBAL_MANAGER_FLAGS_NEUTRAL:
            self.gimbal.set_mode(MODE_NEUTRAL)
            return True
        pitch, yaw, pitch_rate, yaw_rate = values
        if any(math.isinf(v) for v in values):
            raise Malformed("an infinite angle or rate")
        earth = _yaw_in_earth_frame(flags)
        given = [not math.isnan(v) for v in values]
        if all(given) and not command:
            raise Malformed("angles and rates both given")
        if given[0] and given[1]:
            self.gimbal.set_angle_target(pitch, yaw, earth)
        elif given[2] and given[3]:
            self.gimbal.set_rate_target(pitch_rate, yaw_rate, earth)
        elif not any(given):
            self.gimbal.yaw_lock = earth
        else:
            self.stats.malformed += 1  # half of an angle or rate pair
            return False
        return True

    def do_pitchyaw(self, ep: Any, c: Any) -> int:
        """MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: param1/2 pitch/yaw deg, param3/4 rates deg/s,
        param5 flags, param7 gimbal device id."""
        p = [float(v) for v in c.p]
        if not _device_ok(p[6]):
            return FAILED
        flags = _whole_flags(p[4])
        values = tuple(math.radians(v) for v in p[:4])
        return ACCEPTED if self._point(flags, values, command=True) else FAILED

    def do_configure(self, ep: Any, c: Any) -> int:
        """MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: param1/2 primary control sysid/compid (-1 leave,
        -2 take it, -3 release it if held), param7 gimbal device id; secondary control is not
        kept (as AP_Mount)."""
        p = [float(v) for v in c.p]
        if not _device_ok(p[6]):
            return FAILED
        if math.isnan(p[0]) or math.isnan(p[1]):
            raise Malformed("NaN control ids")
        if not (-3 <= p[0] <= 255 and -3 <= p[1] <= 255):
            return FAILED
        sender = (c.msg.get_srcSystem(), c.msg.get_srcComponent())
        before = self.gimbal.primary_control
        sysid = int(p[0])
        if sysid == -2:
            self.gimbal.primary_control = sender
        elif sysid == -3:
            if before == sender:
                self.gimbal.primary_control = (0, 0)
        elif sysid >= 0:
            self.gimbal.primary_control = (sysid, max(int(p[1]), 0))
        if self.gimbal.primary_control != before:
            c.follow_up.append("GIMBAL_MANAGER_STATUS")
        return ACCEPTED

    def set_pitchyaw(self, msg: Any) -> bool:
        """GIMBAL_MANAGER_SET_PITCHYAW (radians, rad/s; NaN unused)."""
        if not _device_ok(float(msg.gimbal_device_id)):
            return False
        values = (msg.pitch, msg.yaw, msg.pitch_rate, msg.yaw_rate)
        return self._point(int(msg.flags), tuple(float(v) for v in values), command=False)

    def set_attitude(self, msg: Any) -> bool:
        """GIMBAL_MANAGER_SET_ATTITUDE: a quaternion (NaN: unused) or angular rates (rad/s)."""
        if not _device_ok(float(msg.gimbal_device_id)):
            return False
        flags = int(msg.flags)
        if flags & (mavlink.GIMBAL_MANAGER_FLAGS_RETRACT | mavlink.GIMBAL_MANAGER_FLAGS_NEUTRAL):
            return self._point(flags, (math.nan,) * 4, command=False)
        q = [float(v) for v in msg.q]
        rates = [
            float(msg.angular_velocity_x),
            float(msg.angular_velocity_y),
            float(msg.angular_velocity_z),
        ]
        q_given = not any(math.isnan(v) for v in q)
        rates_given = not any(math.isnan(v) for v in rates)
        if q_given and rates_given:
            raise Malformed("attitude and rates both given")
        earth = _yaw_in_earth_frame(flags)
        if q_given:
            if not all(math.isfinite(v) for v in q) or abs(math.fsum(v * v for v in q) - 1.0) > 0.1:
                raise Malformed("not a unit quaternion")
            _, pitch, yaw = euler_from_quaternion(q)
            self.gimbal.set_angle_target(pitch, yaw, earth)
            return True
        if not all(math.isfinite(v) for v in rates[1:]):
            raise Malformed("NaN or infinite pitch or yaw rate")
        self.gimbal.set_rate_target(rates[1], rates[2], earth)
        return True

    # ---- messages -----------------------------------------------------------------------------
    def _time_boot_ms(self) -> int:
        return round(self.sim.time_s * 1000.0) & 0xFFFFFFFF

    def _cap_flags(self) -> int:
        """What the gimbal has: retract, neutral, pitch and yaw axes with follow and lock."""
        m = mavlink
        return (
            m.GIMBAL_MANAGER_CAP_FLAGS_HAS_RETRACT
            | m.GIMBAL_MANAGER_CAP_FLAGS_HAS_NEUTRAL
            | m.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
            | m.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_FOLLOW
            | m.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK
            | m.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
            | m.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW
            | m.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
        )

    def _limits(self) -> tuple[float, ...]:
        """roll, pitch, yaw min / max (rad): no roll axis."""
        s = self.gimbal.spec
        return (0.0, 0.0, s.pitch_min_rad, s.pitch_max_rad, s.yaw_min_rad, s.yaw_max_rad)

    def manager_information(self) -> Any:
        return mavlink.MAVLink_gimbal_manager_information_message(
            self._time_boot_ms(), self._cap_flags(), DEVICE_ID, *self._limits()
        )

    def device_information(self) -> Any:
        return mavlink.MAVLink_gimbal_device_information_message(
            self._time_boot_ms(),
            b"infotrack",
            b"flightsim gimbal",
            b"",
            0,
            0,
            0,
            self._cap_flags() | mavlink.GIMBAL_DEVICE_CAP_FLAGS_SUPPORTS_YAW_IN_EARTH_FRAME,
            0,
            *self._limits(),
            DEVICE_ID,
        )

    def manager_status(self) -> Any:
        g = self.gimbal
        flags = mavlink.GIMBAL_MANAGER_FLAGS_ROLL_LOCK | mavlink.GIMBAL_MANAGER_FLAGS_PITCH_LOCK
        if g.yaw_lock:
            flags |= mavlink.GIMBAL_MANAGER_FLAGS_YAW_LOCK
        sysid, compid = g.primary_control
        return mavlink.MAVLink_gimbal_manager_status_message(
            self._time_boot_ms(), flags, DEVICE_ID, sysid, compid, 0, 0
        )

    def device_attitude_status(self) -> Any:
        """Roll and pitch from the horizon, yaw from the heading (YAW_IN_VEHICLE_FRAME, as
        ArduPilot); delta_yaw is the vehicle's heading, so q_earth = q(delta_yaw) q."""
        g = self.gimbal
        m = mavlink
        flags = m.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | m.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
        flags |= m.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
        if g.mode == MODE_RETRACT:
            flags |= m.GIMBAL_DEVICE_FLAGS_RETRACT
        elif g.mode == MODE_NEUTRAL:
            flags |= m.GIMBAL_DEVICE_FLAGS_NEUTRAL
        state = self.sim.vehicle_state()
        return m.MAVLink_gimbal_device_attitude_status_message(
            0,
            0,
            self._time_boot_ms(),
            flags,
            list(quaternion_from_euler(0.0, g.pitch, g.yaw)),
            0.0,
            g.pitch_rate,
            g.yaw_rate,
            0,
            float(state.yaw),
            g.vehicle_yaw_rate,
            DEVICE_ID,
        )


__all__ = ["DEVICE_ID", "GimbalManager", "GimbalStats"]
