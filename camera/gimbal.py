"""A two-axis camera gimbal: its attitude (what the geometry needs) and its limits (config).

``GimbalAttitude`` is the camera's attitude as the MAVLink Gimbal Protocol v2 states it: roll and
pitch relative to the horizon (earth frame: the gimbal stabilises them), yaw relative to the
vehicle's heading (``yaw_in_earth_frame`` False, GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME) or to
north (True, ..._YAW_IN_EARTH_FRAME). Pitch 0 looks at the horizon, -90 deg straight down; yaw is
positive to the right. A ``camera.geometry.Pose`` carrying one renders and projects with it.

``GimbalSpec`` is the ``[camera.gimbal]`` table (``GIMBAL_FIELDS``): angle limits, rate limits, the
first-order response time constant and the attitude it starts in. The simulator moves a gimbal
with it (flightsim.gimbal); the companion may read the same limits.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from infotrack.config import ConfigError, Field, read_table

YAW_MODES = ("follow", "lock")

GIMBAL_FIELDS: tuple[Field, ...] = (
    Field("pitch_min_deg", float, -90.0, lo=-180.0, hi=180.0, doc="lowest pitch (-90: down)"),
    Field("pitch_max_deg", float, 30.0, lo=-180.0, hi=180.0, doc="highest pitch (0: horizon)"),
    Field("yaw_min_deg", float, -180.0, lo=-180.0, hi=180.0, doc="yaw limit left of the nose"),
    Field("yaw_max_deg", float, 180.0, lo=-180.0, hi=180.0, doc="yaw limit right of the nose"),
    Field(
        "pitch_rate_max_dps", float, 90.0, lo=0.0, hi=2000.0, lo_open=True, doc="pitch slew limit"
    ),
    Field("yaw_rate_max_dps", float, 90.0, lo=0.0, hi=2000.0, lo_open=True, doc="yaw slew limit"),
    Field(
        "time_constant_s",
        float,
        0.2,
        lo=0.0,
        hi=10.0,
        doc="first-order response to the target angle (0: at the rate limit, no lag)",
    ),
    Field("initial_pitch_deg", float, -90.0, lo=-180.0, hi=180.0, doc="pitch at start"),
    Field("initial_yaw_deg", float, 0.0, lo=-180.0, hi=180.0, doc="yaw at start"),
    Field(
        "initial_yaw_mode",
        str,
        "follow",
        choices=YAW_MODES,
        doc="follow (yaw relative to the heading, vehicle frame) or lock (relative to north, "
        "earth frame) at start",
    ),
)


def wrap_pi(angle: float) -> float:
    """An angle in radians wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class GimbalAttitude:
    """Camera attitude on a gimbal (radians): roll and pitch from the horizon, yaw from the
    heading (``yaw_in_earth_frame`` False) or from north (True)."""

    pitch: float
    yaw: float
    yaw_in_earth_frame: bool = False
    roll: float = 0.0

    def __post_init__(self) -> None:
        for name in ("pitch", "yaw", "roll"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"GimbalAttitude.{name}: non-finite value {value}")
            object.__setattr__(self, name, value)
        object.__setattr__(self, "yaw_in_earth_frame", bool(self.yaw_in_earth_frame))

    def yaw_earth(self, vehicle_yaw: float) -> float:
        """Yaw from north (rad) with the vehicle heading ``vehicle_yaw``."""
        return wrap_pi(self.yaw if self.yaw_in_earth_frame else self.yaw + vehicle_yaw)

    def yaw_vehicle(self, vehicle_yaw: float) -> float:
        """Yaw from the heading (rad) with the vehicle heading ``vehicle_yaw``."""
        return wrap_pi(self.yaw - vehicle_yaw if self.yaw_in_earth_frame else self.yaw)


@dataclass(frozen=True)
class GimbalSpec:
    """What a gimbal can do (radians, seconds): angle limits, slew limits, response, start."""

    pitch_min_rad: float = math.radians(-90.0)
    pitch_max_rad: float = math.radians(30.0)
    yaw_min_rad: float = -math.pi
    yaw_max_rad: float = math.pi
    pitch_rate_max_rad_s: float = math.radians(90.0)
    yaw_rate_max_rad_s: float = math.radians(90.0)
    time_constant_s: float = 0.2
    initial: GimbalAttitude = GimbalAttitude(math.radians(-90.0), 0.0)

    @classmethod
    def from_config(
        cls, table: Mapping[str, Any] | None, where: str = "camera.gimbal"
    ) -> GimbalSpec:
        """Build from the ``[camera.gimbal]`` table (keys: GIMBAL_FIELDS)."""
        cfg = read_table(table, GIMBAL_FIELDS, where)
        for axis in ("pitch", "yaw"):
            if cfg[f"{axis}_min_deg"] >= cfg[f"{axis}_max_deg"]:
                raise ConfigError(
                    f"key '{where}.{axis}_min_deg': {cfg[f'{axis}_min_deg']:g} must be below "
                    f"'{where}.{axis}_max_deg' ({cfg[f'{axis}_max_deg']:g})"
                )
        if not cfg["pitch_min_deg"] <= cfg["initial_pitch_deg"] <= cfg["pitch_max_deg"]:
            raise ConfigError(
                f"key '{where}.initial_pitch_deg': {cfg['initial_pitch_deg']:g} is outside "
                f"[{cfg['pitch_min_deg']:g}, {cfg['pitch_max_deg']:g}]"
            )
        lock = cfg["initial_yaw_mode"] == "lock"
        if not lock and not cfg["yaw_min_deg"] <= cfg["initial_yaw_deg"] <= cfg["yaw_max_deg"]:
            raise ConfigError(
                f"key '{where}.initial_yaw_deg': {cfg['initial_yaw_deg']:g} is outside "
                f"[{cfg['yaw_min_deg']:g}, {cfg['yaw_max_deg']:g}]"
            )
        return cls(
            math.radians(cfg["pitch_min_deg"]),
            math.radians(cfg["pitch_max_deg"]),
            math.radians(cfg["yaw_min_deg"]),
            math.radians(cfg["yaw_max_deg"]),
            math.radians(cfg["pitch_rate_max_dps"]),
            math.radians(cfg["yaw_rate_max_dps"]),
            cfg["time_constant_s"],
            GimbalAttitude(
                math.radians(cfg["initial_pitch_deg"]), math.radians(cfg["initial_yaw_deg"]), lock
            ),
        )

    def clamp_pitch(self, pitch: float) -> float:
        """Pitch (rad) inside the limits."""
        return min(max(pitch, self.pitch_min_rad), self.pitch_max_rad)

    def clamp_yaw(self, yaw_vehicle: float) -> float:
        """Yaw relative to the heading (rad, wrapped first) inside the limits."""
        return min(max(wrap_pi(yaw_vehicle), self.yaw_min_rad), self.yaw_max_rad)


__all__ = ["GIMBAL_FIELDS", "YAW_MODES", "GimbalAttitude", "GimbalSpec", "wrap_pi"]
