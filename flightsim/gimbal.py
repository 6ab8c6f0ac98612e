"""The simulated two-axis gimbal: targets as ArduPilot's AP_Mount takes them, and its motion.

Targets (``set_angle_target``, ``set_rate_target``) follow AP_Mount_Backend: an angle target's
pitch is clamped to the pitch limits; a vehicle-frame yaw above 180 deg is wrapped once (-360) and
clamped to the yaw limits, an earth-frame (locked) yaw is kept and limited only when it is turned
into a vehicle-frame yaw each update. A rate target is integrated into the angle it drives (held
inside the limits, so it never winds up). Retract and neutral both return to the configured
initial attitude (the sim's neutral; a retracted gimbal reports the RETRACT flag).

Motion (``update``, once per autopilot tick): each axis moves toward its target with a first-order
lag (``time_constant_s``), its rate clipped to the axis's rate limit, its angle to the axis's
limits. The attitude after the tick is the attitude at the exposure of the frames of that tick.
A yaw range that covers the whole circle (-180..180 deg) is a continuous axis (a slip ring): it
turns the short way across the tail, as the companion's ``camera.pointing.GimbalLimits`` takes
it; a narrower range has end stops and goes round the other way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from camera.gimbal import GimbalAttitude, GimbalSpec, wrap_pi

# MAV_MOUNT_MODE values (ArduPilot reports them as the mount's mode)
MODE_RETRACT = 0
MODE_NEUTRAL = 1
MODE_MAVLINK_TARGETING = 2


@dataclass
class GimbalTarget:
    """What the gimbal is asked to do: ``kind`` "angle" or "rate"; yaw in the earth frame when
    ``yaw_in_earth_frame`` (radians, rad/s)."""

    kind: str
    pitch: float
    yaw: float
    yaw_in_earth_frame: bool


class SimGimbal:
    """One gimbal: its target, its attitude (pitch from the horizon, yaw from the heading) and
    the gimbal manager's state (yaw lock, primary control)."""

    def __init__(self, spec: GimbalSpec) -> None:
        self.spec = spec
        self.full_yaw = spec.yaw_max_rad - spec.yaw_min_rad >= 2.0 * math.pi - 1e-6  # no stops
        self.reset(0.0)

    def _limit_yaw(self, yaw: float) -> float:
        """A yaw inside the axis: wrapped on a continuous one, else held at its end stops."""
        if self.full_yaw:
            return wrap_pi(yaw)
        return min(max(yaw, self.spec.yaw_min_rad), self.spec.yaw_max_rad)

    def reset(self, vehicle_yaw: float) -> None:
        """Back to the initial attitude (and mode, no one in control) at a vehicle heading."""
        init = self.spec.initial
        self.pitch = self.spec.clamp_pitch(init.pitch)
        self.yaw = self.spec.clamp_yaw(init.yaw_vehicle(vehicle_yaw))
        self.pitch_rate = 0.0
        self.yaw_rate = 0.0
        self.vehicle_yaw_rate = 0.0
        self.mode = MODE_NEUTRAL
        self.yaw_lock = init.yaw_in_earth_frame
        self.target = self._neutral_target()
        self._rate_goal = [self.pitch, self.yaw]  # the angle a rate target drives
        self.primary_control = (0, 0)  # (sysid, compid) of the primary control, 0 = none

    def _neutral_target(self) -> GimbalTarget:
        init = self.spec.initial
        return GimbalTarget("angle", init.pitch, init.yaw, init.yaw_in_earth_frame)

    # ---- targets ------------------------------------------------------------------------------
    def set_angle_target(self, pitch: float, yaw: float, yaw_in_earth_frame: bool) -> None:
        """Point at (pitch, yaw) radians, clamped as AP_Mount_Backend::set_angle_target."""
        pitch = self.spec.clamp_pitch(pitch)
        if not yaw_in_earth_frame:
            if yaw > math.pi:
                yaw -= 2.0 * math.pi
            yaw = min(max(yaw, self.spec.yaw_min_rad), self.spec.yaw_max_rad)
        self.target = GimbalTarget("angle", pitch, yaw, bool(yaw_in_earth_frame))
        self.mode = MODE_MAVLINK_TARGETING

    def set_rate_target(self, pitch_rate: float, yaw_rate: float, yaw_in_earth_frame: bool) -> None:
        """Turn at (pitch_rate, yaw_rate) rad/s from where the gimbal points now."""
        self.target = GimbalTarget("rate", pitch_rate, yaw_rate, bool(yaw_in_earth_frame))
        self._rate_goal = [self.pitch, self.yaw]  # the angle the rates drive (vehicle frame)
        self.mode = MODE_MAVLINK_TARGETING

    def set_mode(self, mode: int) -> None:
        """Retract or neutral: back to the initial attitude, reported with that mode's flag."""
        self.mode = mode
        self.target = self._neutral_target()

    # ---- motion -------------------------------------------------------------------------------
    def advance(self, dt: float, state: Any) -> None:
        """``update`` with a vehicle state's heading and heading rate (ZYX Euler: psi' =
        (q sin(roll) + r cos(roll)) / cos(pitch))."""
        rate = (state.q * math.sin(state.roll) + state.r * math.cos(state.roll)) / max(
            math.cos(state.pitch), 1e-6
        )
        self.update(dt, state.yaw, rate)

    def update(self, dt: float, vehicle_yaw: float, vehicle_yaw_rate: float = 0.0) -> None:
        """Advance ``dt`` seconds with the vehicle at heading ``vehicle_yaw`` (rad) turning at
        ``vehicle_yaw_rate`` (rad/s)."""
        goal_pitch, goal_yaw = self._goal(dt, vehicle_yaw, vehicle_yaw_rate)
        spec = self.spec
        old_pitch, old_yaw = self.pitch, self.yaw
        self.pitch = spec.clamp_pitch(
            old_pitch + self._step(goal_pitch - old_pitch, spec.pitch_rate_max_rad_s, dt)
        )
        error = wrap_pi(goal_yaw - old_yaw) if self.full_yaw else goal_yaw - old_yaw
        self.yaw = self._limit_yaw(old_yaw + self._step(error, spec.yaw_rate_max_rad_s, dt))
        self.pitch_rate = (self.pitch - old_pitch) / dt
        moved = self.yaw - old_yaw
        self.yaw_rate = (wrap_pi(moved) if self.full_yaw else moved) / dt
        self.vehicle_yaw_rate = vehicle_yaw_rate

    def _goal(self, dt: float, vehicle_yaw: float, vehicle_yaw_rate: float) -> tuple[float, float]:
        """The (pitch, vehicle-frame yaw) the gimbal moves toward this tick, inside the limits."""
        spec, t = self.spec, self.target
        if t.kind == "rate":
            yaw_rate = t.yaw - vehicle_yaw_rate if t.yaw_in_earth_frame else t.yaw
            goal = self._rate_goal
            goal[0] = spec.clamp_pitch(goal[0] + t.pitch * dt)
            goal[1] = self._limit_yaw(goal[1] + yaw_rate * dt)
            return goal[0], goal[1]
        yaw = wrap_pi(t.yaw - vehicle_yaw) if t.yaw_in_earth_frame else t.yaw
        return spec.clamp_pitch(t.pitch), self._limit_yaw(yaw)

    def _step(self, error: float, rate_max: float, dt: float) -> float:
        """One tick's move toward the goal: first-order lag, rate-limited, never past the goal."""
        rate = error / max(self.spec.time_constant_s, dt)
        return max(-rate_max, min(rate_max, rate)) * dt

    # ---- observers ----------------------------------------------------------------------------
    def attitude(self) -> GimbalAttitude:
        """The camera's attitude now (vehicle-frame yaw, as GIMBAL_DEVICE_ATTITUDE_STATUS)."""
        return GimbalAttitude(self.pitch, self.yaw, False)

    def record(self, vehicle_yaw: float) -> dict[str, float | bool | int]:
        """JSON-ready state (radians): truth.jsonl's ``gimbal``."""
        return {
            "pitch": self.pitch,
            "yaw": self.yaw,
            "yaw_earth": wrap_pi(self.yaw + vehicle_yaw),
            "pitch_rate": self.pitch_rate,
            "yaw_rate": self.yaw_rate,
            "mode": self.mode,
            "yaw_lock": self.yaw_lock,
        }


__all__ = ["MODE_MAVLINK_TARGETING", "MODE_NEUTRAL", "MODE_RETRACT", "GimbalTarget", "SimGimbal"]
