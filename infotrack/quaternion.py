"""Attitude quaternions as MAVLink carries them: (w, x, y, z) of a ZYX Euler rotation.

One copy for the simulator's endpoint and the companion's link, which may not import each other.
Pure arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """ZYX Euler angles (rad) -> quaternion (w, x, y, z), MAVLink order."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion(q: Sequence[float]) -> tuple[float, float, float]:
    """Quaternion (w, x, y, z), taken as given (unit), -> ZYX Euler (roll, pitch, yaw) in rad."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
