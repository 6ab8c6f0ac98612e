"""What each message the endpoint sends says, built from the simulation's state at sim time.

Telemetry knows every message the endpoint can send (streamed or on request) by its MAVLink
name; which of them goes out when is flightsim.mavlink.streams' business. Time in every
message (time_boot_ms, time_usec) is sim time; SYSTEM_TIME's unix time is the wall clock at
start plus sim time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from flightsim.mavlink.ardupilot import FIRMWARE_VERSION, arduplane_base_mode
from flightsim.mavlink.common import SimLike, mavlink
from infotrack.geodesy import Home, ned_to_geodetic
from infotrack.quaternion import quaternion_from_euler


class Telemetry:
    """Builds the messages of the simulated ArduPlane, one method ``_msg_<name>`` per message."""

    def __init__(self, sim: SimLike, home: Home) -> None:
        self.sim = sim
        self.home = home
        self.unix_base_s = time.time()  # SYSTEM_TIME unix time = wall clock at start + sim time
        self.extra: dict[str, Callable[[], Any]] = {}  # builders of other components (gimbal)

    @property
    def time_boot_ms(self) -> int:
        return round(self.sim.time_s * 1000.0) & 0xFFFFFFFF

    def knows(self, name: str) -> bool:
        """True if the endpoint can send the message of this MAVLink name."""
        return name in self.extra or hasattr(self, "_msg_" + name.lower())

    def build(self, name: str) -> Any | None:
        """The message of this MAVLink name as of now (None if the endpoint cannot send it)."""
        builder = self.extra.get(name) or getattr(self, "_msg_" + name.lower(), None)
        return None if builder is None else builder()

    def _state(self) -> Any:
        return self.sim.vehicle_state()

    def _msg_heartbeat(self) -> Any:
        ap = self.sim.autopilot
        flying = self._state().airspeed_mps > 5.0
        status = mavlink.MAV_STATE_ACTIVE if flying else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_FIXED_WING,
            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            arduplane_base_mode(int(ap.mode), bool(ap.armed)),
            int(ap.mode),
            status,
            3,
        )

    def _msg_attitude(self) -> Any:
        s = self._state()
        return mavlink.MAVLink_attitude_message(
            self.time_boot_ms, s.roll, s.pitch, s.yaw, s.p, s.q, s.r
        )

    def _msg_attitude_quaternion(self) -> Any:
        s = self._state()
        return mavlink.MAVLink_attitude_quaternion_message(
            self.time_boot_ms, *quaternion_from_euler(s.roll, s.pitch, s.yaw), s.p, s.q, s.r
        )

    def _geodetic(self, ned: np.ndarray) -> tuple[int, int, int]:
        lat, lon, alt = ned_to_geodetic(np.asarray(ned, float), self.home)
        return round(float(lat) * 1e7), round(float(lon) * 1e7), float(alt)

    def _msg_global_position_int(self) -> Any:
        s = self._state()
        lat, lon, alt = self._geodetic(s.position_ned)
        v = np.asarray(s.velocity_ned, float)
        hdg = round(math.degrees(s.yaw) * 100.0) % 36000
        return mavlink.MAVLink_global_position_int_message(
            self.time_boot_ms,
            lat,
            lon,
            round(alt * 1000.0),
            round(-float(s.position_ned[2]) * 1000.0),
            round(v[0] * 100),
            round(v[1] * 100),
            round(v[2] * 100),
            hdg,
        )

    def _msg_local_position_ned(self) -> Any:
        s = self._state()
        p = np.asarray(s.position_ned, float)
        v = np.asarray(s.velocity_ned, float)
        return mavlink.MAVLink_local_position_ned_message(self.time_boot_ms, *p, *v)

    def _msg_vfr_hud(self) -> Any:
        s = self._state()
        _, _, alt = self._geodetic(s.position_ned)
        heading = round(math.degrees(s.yaw)) % 360
        return mavlink.MAVLink_vfr_hud_message(
            s.airspeed_mps,
            s.groundspeed_mps,
            heading,
            round(100 * min(max(s.throttle, 0.0), 1.0)),
            alt,
            s.climb_rate_mps,
        )

    def _msg_gps_raw_int(self) -> Any:
        s = self._state()
        lat, lon, alt = self._geodetic(s.position_ned)
        v = np.asarray(s.velocity_ned, float)
        cog = round(math.degrees(math.atan2(v[1], v[0])) * 100.0) % 36000
        return mavlink.MAVLink_gps_raw_int_message(
            round(self.sim.time_s * 1e6),
            mavlink.GPS_FIX_TYPE_3D_FIX,
            lat,
            lon,
            round(alt * 1000.0),
            121,
            200,
            round(s.groundspeed_mps * 100),
            cog,
            12,
        )

    def _msg_sys_status(self) -> Any:
        sensors = (
            mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | mavlink.MAV_SYS_STATUS_AHRS
        )
        return mavlink.MAVLink_sys_status_message(
            sensors, sensors, sensors, 100, 12600, 1000, 100, 0, 0, 0, 0, 0, 0
        )

    def _msg_system_time(self) -> Any:
        unix_us = int((self.unix_base_s + self.sim.time_s) * 1e6)
        return mavlink.MAVLink_system_time_message(unix_us, self.time_boot_ms)

    def _msg_wind(self) -> Any:
        w = np.asarray(self.sim.wind_ned(), float)
        # WIND.direction is where the wind comes FROM, degrees; wind_ned is the air's velocity.
        direction = math.degrees(math.atan2(-w[1], -w[0])) % 360.0
        return mavlink.MAVLink_wind_message(direction, float(math.hypot(w[0], w[1])), -w[2])

    def _msg_home_position(self) -> Any:
        h = self.home
        return mavlink.MAVLink_home_position_message(
            round(h.lat_deg * 1e7),
            round(h.lon_deg * 1e7),
            round(h.alt_m * 1000.0),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            round(self.sim.time_s * 1e6),
        )

    def _msg_autopilot_version(self) -> Any:
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        )
        major, minor, patch = FIRMWARE_VERSION
        sw = (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        git = list(b"infotrak")
        return mavlink.MAVLink_autopilot_version_message(
            caps, sw, 0, 0, 0, git, [0] * 8, [0] * 8, 0, 0, 0x494E464F
        )

    def _msg_protocol_version(self) -> Any:
        return mavlink.MAVLink_protocol_version_message(200, 100, 200, [0] * 8, [0] * 8)
