"""Pointing a two-axis gimbal: the angles it can reach, the angles that put the camera's axis on
a ground point, and a rate-limited follower of those angles.

Angles as the MAVLink Gimbal Protocol v2 states them (``camera.gimbal``): pitch from the horizon
(negative down), yaw from the vehicle's heading, positive to the right. Pure: the companion's
link (``companion.link.gimbal``) sends the commands, the planner models them, the experiments
fly them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from camera.gimbal import GimbalSpec, wrap_pi


@dataclass(frozen=True)
class GimbalLimits:
    """The angles a gimbal can reach (radians; pitch from the horizon, yaw from the heading)."""

    pitch_min: float = -math.pi / 2
    pitch_max: float = 0.0
    yaw_min: float = -math.pi
    yaw_max: float = math.pi

    def __post_init__(self) -> None:
        for name in ("pitch_min", "pitch_max", "yaw_min", "yaw_max"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"gimbal limit {name} must be finite")
        if not (self.pitch_min <= self.pitch_max and self.yaw_min <= self.yaw_max):
            raise ValueError(f"gimbal limits out of order: {self}")

    @classmethod
    def of(cls, spec: GimbalSpec) -> GimbalLimits:
        """The angles a ``[camera.gimbal]`` can reach."""
        return cls(spec.pitch_min_rad, spec.pitch_max_rad, spec.yaw_min_rad, spec.yaw_max_rad)

    @classmethod
    def from_information(cls, msg: Any) -> GimbalLimits:
        """From GIMBAL_MANAGER_INFORMATION (or GIMBAL_DEVICE_INFORMATION: same fields)."""
        return cls(
            float(msg.pitch_min), float(msg.pitch_max), float(msg.yaw_min), float(msg.yaw_max)
        )

    @property
    def full_yaw(self) -> bool:
        """A yaw axis that turns all the way round (no end stops in the way)."""
        return self.yaw_max - self.yaw_min >= 2.0 * math.pi - 1e-6

    def clamp(self, pitch: float, yaw: float) -> tuple[float, float]:
        """The nearest reachable angles."""
        yaw = wrap_pi(yaw) if self.full_yaw else min(max(wrap_pi(yaw), self.yaw_min), self.yaw_max)
        return min(max(pitch, self.pitch_min), self.pitch_max), yaw

    def contains(self, pitch: float, yaw: float, tol: float = 1e-9) -> bool:
        if not self.pitch_min - tol <= pitch <= self.pitch_max + tol:
            return False
        return self.full_yaw or self.yaw_min - tol <= wrap_pi(yaw) <= self.yaw_max + tol


def look_at(uav_ned: Any, vehicle_yaw: float, target_ned: Any) -> tuple[float, float]:
    """Pitch (from the horizon, negative down) and vehicle-frame yaw that point the camera's axis
    from the aircraft at ``uav_ned`` to ``target_ned`` (NED metres)."""
    d = np.asarray(target_ned, float) - np.asarray(uav_ned, float)
    horizontal = math.hypot(d[0], d[1])
    pitch = -math.atan2(d[2], horizontal)
    yaw = math.atan2(d[1], d[0]) - vehicle_yaw if horizontal > 1e-9 else 0.0
    return pitch, wrap_pi(yaw)


class RateLimitedPointing:
    """The angles to command: toward the wanted ones by at most ``max_rate_rad_s`` per second of
    the given clock, inside the limits, so the gimbal follows the estimate and not its noise."""

    def __init__(self, limits: GimbalLimits, max_rate_rad_s: float) -> None:
        if not (math.isfinite(max_rate_rad_s) and max_rate_rad_s > 0.0):
            raise ValueError(f"max_rate_rad_s must be > 0, got {max_rate_rad_s}")
        self.limits = limits
        self.max_rate = float(max_rate_rad_s)
        self.pitch: float | None = None
        self.yaw: float | None = None
        self._t: float | None = None

    def step(self, t: float, pitch: float, yaw: float) -> tuple[float, float]:
        """The command at time ``t`` (s) for the wanted ``pitch``, ``yaw`` (radians)."""
        pitch, yaw = self.limits.clamp(pitch, yaw)
        if self.pitch is None or self.yaw is None or self._t is None:
            self.pitch, self.yaw, self._t = pitch, yaw, t
            return pitch, yaw
        room = self.max_rate * max(0.0, t - self._t)
        dp = min(max(pitch - self.pitch, -room), room)
        dy = wrap_pi(yaw - self.yaw) if self.limits.full_yaw else yaw - self.yaw
        dy = min(max(dy, -room), room)
        self.pitch, self.yaw = self.limits.clamp(self.pitch + dp, self.yaw + dy)
        self._t = t
        return self.pitch, self.yaw


__all__ = ["GimbalLimits", "RateLimitedPointing", "look_at"]
