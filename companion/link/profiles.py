"""Autopilot profiles: how ArduPlane and PX4 are engaged, commanded and released.

ArduPlane: GUIDED is custom mode 15; SET_ATTITUDE_TARGET is obeyed only in GUIDED. Its reading of
type_mask (ArduPlane GCS_Mavlink.cpp, handle_set_attitude_target) takes the roll from the
quaternion when the body-roll-rate bit is clear, and takes pitch and yaw too whenever the attitude
bit is clear. The roll-only mask is therefore "ignore pitch rate, yaw rate, throttle and attitude"
(0xC6): the autopilot keeps its own altitude and airspeed control. Released to LOITER (12).

PX4: OFFBOARD is main mode 6 (custom_mode = main << 16 | sub << 24); it needs setpoints streaming
for > 1 s before the switch and >= 2 Hz during. Fixed-wing attitude offboard takes the quaternion
and a thrust, so the profile sends a configured cruise thrust. Released to HOLD (AUTO.LOITER:
main 4, sub 3).

Airspeed (``[speed] control``): ArduPlane takes MAV_CMD_DO_CHANGE_SPEED (speed type 0) in GUIDED
and drops it at the next mode change; PX4 is left at its cruise thrust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from infotrack.quaternion import quaternion_from_euler

ROLL_ONLY_MASK_ARDUPLANE = 0x02 | 0x04 | 0x40 | 0x80
ATTITUDE_AND_THRUST_MASK_PX4 = 0x01 | 0x02 | 0x04

ARDUPLANE_MODES = {
    "MANUAL": 0,
    "CIRCLE": 1,
    "STABILIZE": 2,
    "FBWA": 5,
    "FBWB": 6,
    "CRUISE": 7,
    "AUTO": 10,
    "RTL": 11,
    "LOITER": 12,
    "GUIDED": 15,
}
PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, PX4_SUB_LOITER = 4, 6, 3


@dataclass(frozen=True)
class Setpoint:
    """A SET_ATTITUDE_TARGET payload."""

    type_mask: int
    q: list[float]
    thrust: float


@dataclass(frozen=True)
class AutopilotProfile:
    """Mode numbers and setpoint encoding for one autopilot family."""

    name: str
    pre_stream_s: float  # setpoints streamed before the mode switch
    min_rate_hz: float  # setpoint rate the autopilot needs while engaged
    px4_cruise_thrust: float = 0.55

    def engage_mode(self) -> tuple[int, int, int]:
        """(base_mode, custom main, custom sub) for MAV_CMD_DO_SET_MODE params 1-3."""
        if self.name == "px4":
            return 1, PX4_MAIN_OFFBOARD, 0
        return 1, ARDUPLANE_MODES["GUIDED"], 0

    def release_mode(self) -> tuple[int, int, int]:
        if self.name == "px4":
            return 1, PX4_MAIN_AUTO, PX4_SUB_LOITER
        return 1, ARDUPLANE_MODES["LOITER"], 0

    def is_engaged_mode(self, custom_mode: int) -> bool:
        if self.name == "px4":
            return (custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD
        return custom_mode == ARDUPLANE_MODES["GUIDED"]

    def setpoint(self, roll_rad: float) -> Setpoint:
        if not math.isfinite(roll_rad):
            raise ValueError("non-finite roll setpoint")
        if self.name == "px4":
            return Setpoint(
                ATTITUDE_AND_THRUST_MASK_PX4,
                quaternion_from_euler(roll_rad, 0.0, 0.0),
                self.px4_cruise_thrust,
            )
        return Setpoint(ROLL_ONLY_MASK_ARDUPLANE, quaternion_from_euler(roll_rad, 0.0, 0.0), 0.0)

    @property
    def speed_command(self) -> bool:
        """Whether the companion may command the airspeed (MAV_CMD_DO_CHANGE_SPEED): ArduPlane
        holds it in GUIDED. PX4's offboard attitude setpoint carries a thrust, not an airspeed,
        so a speed law there would need a thrust law of its own (not done)."""
        return self.name == "ardupilot"

    @property
    def airspeed_limit_params(self) -> tuple[tuple[str, str], ...]:
        """Parameter pairs (min, max) naming the airspeed range a speed command must stay in,
        newest firmware first: ArduPlane 4.5+ AIRSPEED_MIN / AIRSPEED_MAX, earlier
        ARSPD_FBW_MIN / ARSPD_FBW_MAX (m/s both)."""
        if self.name != "ardupilot":
            return ()
        return (("AIRSPEED_MIN", "AIRSPEED_MAX"), ("ARSPD_FBW_MIN", "ARSPD_FBW_MAX"))

    def mode_name(self, custom_mode: int) -> str:
        if self.name == "px4":
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            return f"px4:{main}.{sub}"
        for k, v in ARDUPLANE_MODES.items():
            if v == custom_mode:
                return k
        return f"mode{custom_mode}"


ARDUPILOT = AutopilotProfile("ardupilot", pre_stream_s=0.0, min_rate_hz=5.0)
PX4 = AutopilotProfile("px4", pre_stream_s=1.2, min_rate_hz=2.0)


def profile_for(autopilot_enum: int, requested: str = "auto") -> AutopilotProfile:
    """Pick the profile from the heartbeat's autopilot field unless one is forced."""
    if requested == "ardupilot":
        return ARDUPILOT
    if requested == "px4":
        return PX4
    return PX4 if autopilot_enum == 12 else ARDUPILOT  # MAV_AUTOPILOT_PX4 = 12
