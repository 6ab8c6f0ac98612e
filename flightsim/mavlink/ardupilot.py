"""ArduPlane's readings that the endpoint copies, as pure functions and constants.

Kept apart from the I/O so they can be checked on their own (tests/sitl/test_endpoint_units.py):
the custom mode numbers, HEARTBEAT base_mode as ArduPlane computes it, how ArduPlane reads a
SET_ATTITUDE_TARGET type_mask, and the quaternion <-> Euler conversions MAVLink uses.
"""

from __future__ import annotations

from collections.abc import Sequence

from flightsim.mavlink.common import mavlink
from infotrack.quaternion import euler_from_quaternion

# ArduPlane custom modes this endpoint names (the autopilot decides which it supports).
MODE_NAMES: dict[int, str] = {
    0: "MANUAL",
    1: "CIRCLE",
    2: "STABILIZE",
    5: "FBWA",
    6: "FBWB",
    10: "AUTO",
    11: "RTL",
    12: "LOITER",
    15: "GUIDED",
}
GUIDED = 15
RTL = 11
_MANUAL_MODES = {0, 4}  # MANUAL, ACRO: MAV_MODE_FLAG_MANUAL_INPUT_ENABLED only
_STABILIZED_MODES = {2, 3, 5, 6, 7, 8}
_NAV_MODES = {1, 10, 11, 12, 15}  # CIRCLE, AUTO, RTL, LOITER, GUIDED: guided + stabilize flags

FORCE_DISARM_MAGIC = 21196.0  # ArduPilot's param2 for a forced disarm
FIRMWARE_VERSION = (4, 5, 7)  # reported in AUTOPILOT_VERSION and HEARTBEAT-era STATUSTEXT

# SET_ATTITUDE_TARGET type_mask bits (set = ignore), as ArduPlane reads them after inverting.
_TM_ROLL_RATE = 0x01
_TM_PITCH_RATE = 0x02
_TM_THROTTLE = 0x40
_TM_ATTITUDE = 0x80


def read_attitude_target(type_mask: int, q: Sequence[float], thrust: float) -> dict[str, float]:
    """The fields ArduPlane takes from SET_ATTITUDE_TARGET, as it reads type_mask.

    ArduPlane inverts the mask (set = use) and takes roll from the quaternion when the attitude
    bit or the roll-rate bit is in use, pitch likewise with the pitch-rate bit, and throttle
    (thrust 0..1) when the throttle bit is in use. Returns a subset of roll/pitch/throttle.
    """
    use = (int(type_mask) ^ 0xFF) & 0xFF
    roll, pitch, _ = euler_from_quaternion(q)
    out: dict[str, float] = {}
    if use & (_TM_ATTITUDE | _TM_ROLL_RATE):
        out["roll"] = roll
    if use & (_TM_ATTITUDE | _TM_PITCH_RATE):
        out["pitch"] = pitch
    if use & _TM_THROTTLE:
        out["throttle"] = float(thrust)
    return out


def arduplane_base_mode(mode: int, armed: bool) -> int:
    """HEARTBEAT base_mode as ArduPlane computes it (stick mixing on, the default)."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode in _MANUAL_MODES:
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif mode in _STABILIZED_MODES:
        flags |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    elif mode in _NAV_MODES:
        flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode not in _MANUAL_MODES:
        flags |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED  # stick mixing: manual override possible
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return flags
