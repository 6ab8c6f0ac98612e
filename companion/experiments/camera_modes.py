"""The camera of the lockstep experiments (``--camera fixed|level|gimbal``) and the look-at mount
that points the gimballed one.

- ``fixed``: the paper's camera, fixed to the airframe looking straight down (its footprint
  swings to the outside of every turn); the scenarios as bundled, eq. (18) exactly.
- ``level``: the same camera on a levelling mount (``[camera] stabilise = "level"``: roll and
  pitch removed, the nadir footprint stays under the aircraft).
- ``gimbal``: the camera on a two-axis gimbal (``GIMBAL_TABLE``) that looks at the filter's aim
  point (``planning.aim.aim_point``, the densest part of the particle mass within the camera's
  reach). A camera that can look to the horizon needs a range limit, so this mode adds the
  tracker's detection range (the p_miss ramp with slant range, ``tracking.camera_sensor``), the
  same ramp thins the simulator's eq. (18) detections (the truth and the filter's model agree),
  and the footprint is cut at the range where detection has fallen to 0.

The gimbal (a small belly-mounted pan-tilt, ``GIMBAL_TABLE``): pitch -90 (down) .. 0 deg (the
horizon; the fuselage is above it), yaw +-170 deg from the nose (end stops, no slip ring: the
aft 20 deg are out of reach), 60 deg/s slew on each axis and a 0.2 s first-order response (the
bundled ``demo-gimbal`` values), starting straight down. The look-at command is rate limited to
the same 60 deg/s (``camera.pointing.RateLimitedPointing``) and is the planner's modelled slew
(``RhcConfig.gimbal_rate_dps``).

The detection range (``detection_range_for``): the project's colour classifier, first measured
with a 60 deg, 640 px camera, found the car out to 170 m slant range every time and hardly ever
past 260 m; the same pixels on the target put a camera of focal length f at 170 f / f_demo ..
260 f / f_demo: 462 .. 706 m for the 24 deg camera of Table 2. (A finer measurement since, over
about 5000 frames, put the ramp at 165 .. 215 m, which ``configs/scenarios/demo-gimbal.toml``
now uses; the experiments keep the first one, with which their published study was run.)
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from camera.geometry import CameraModel
from camera.gimbal import wrap_pi
from camera.pointing import GimbalLimits, RateLimitedPointing, look_at
from infotrack.config import UserError

CAMERA_MODES = ("fixed", "level", "gimbal")
GIMBAL_POINTINGS = ("look-at", "planned")  # the planner's models of a pointed gimbal
GIMBAL_RATE_DPS = 60.0  # the look-at command's slew limit, as the gimbal's own
GIMBAL_TABLE: dict[str, Any] = {
    "pitch_min_deg": -90.0,
    "pitch_max_deg": 0.0,
    "yaw_min_deg": -170.0,
    "yaw_max_deg": 170.0,
    "pitch_rate_max_dps": GIMBAL_RATE_DPS,
    "yaw_rate_max_dps": GIMBAL_RATE_DPS,
    "time_constant_s": 0.2,
    "initial_pitch_deg": -90.0,
    "initial_yaw_deg": 0.0,
    "initial_yaw_mode": "follow",
}
# the classifier's measured range (slant, m) and the camera it was measured with (demo-gimbal)
CLASSIFIER_RANGE_M = (170.0, 260.0)
CLASSIFIER_HFOV_DEG, CLASSIFIER_WIDTH_PX = 60.0, 640


def detection_range_for(camera: CameraModel) -> tuple[float, float]:
    """The slant ranges (full, zero) of the p_miss ramp for ``camera``: the classifier's
    measured range scaled by the focal length (the same pixels on the target)."""
    f_ref = (CLASSIFIER_WIDTH_PX / 2.0) / math.tan(math.radians(CLASSIFIER_HFOV_DEG) / 2.0)
    scale = float(camera.K[0, 0]) / f_ref
    return CLASSIFIER_RANGE_M[0] * scale, CLASSIFIER_RANGE_M[1] * scale


@dataclass(frozen=True)
class CameraSetup:
    """One ``--camera`` mode: what it changes in the scenario's ``[camera]`` table and the
    tracker's detection range (``configure`` fills that in from the camera it is given)."""

    mode: str = "fixed"
    rate_dps: float = GIMBAL_RATE_DPS
    detection_range_m: tuple[float, float] | None = None
    # how the gimbal mode's planner models the pointing (``RhcConfig.pointing``)
    pointing: str = "look-at"

    def __post_init__(self) -> None:
        if self.mode not in CAMERA_MODES:
            raise ValueError(f"camera mode must be one of {CAMERA_MODES}, got {self.mode!r}")
        if self.pointing not in GIMBAL_POINTINGS:
            raise ValueError(f"pointing must be one of {GIMBAL_POINTINGS}, got {self.pointing!r}")

    @property
    def gimbal(self) -> bool:
        return self.mode == "gimbal"

    def camera_keys(self, camera_table: Mapping[str, Any]) -> dict[str, Any]:
        """The ``[camera]`` keys this mode sets on the scenario's ``camera_table``."""
        if self.mode == "level":
            return {"stabilise": "level"}
        if not self.gimbal:
            return {}
        r_zero = self.range_for(camera_table)[1]
        return {"gimbal": dict(GIMBAL_TABLE), "footprint_max_range_m": r_zero}

    def range_for(self, camera_table: Mapping[str, Any]) -> tuple[float, float] | None:
        """The detection range of the camera ``camera_table`` describes (None: not gimbal)."""
        if not self.gimbal:
            return None
        if self.detection_range_m is not None:
            return self.detection_range_m
        plain = {k: v for k, v in camera_table.items() if k != "gimbal"}
        return detection_range_for(CameraModel.from_config(plain))

    def record(self, camera_table: Mapping[str, Any]) -> dict[str, Any]:
        """JSON-ready: the mode and, for the gimbal, its table, slew and ranges."""
        out: dict[str, Any] = {"mode": self.mode}
        if self.mode == "level":
            out["stabilise"] = "level"
        if self.gimbal:
            r = self.range_for(camera_table)
            out.update(
                gimbal=dict(GIMBAL_TABLE),
                look_at_rate_dps=self.rate_dps,
                planner_pointing=self.pointing,
                detection_range_m=list(r),
                footprint_max_range_m=r[1],
                truth_range_thinned=True,
            )
        return out


def camera_setup(args: argparse.Namespace) -> CameraSetup:
    """The ``--camera`` (and ``--pointing``) of an experiment's arguments; ``fixed`` without."""
    mode = getattr(args, "camera", "fixed")
    pointing = getattr(args, "pointing", None)
    if pointing is not None and mode != "gimbal":
        raise UserError(f"--pointing {pointing}: needs --camera gimbal, got --camera {mode}")
    return CameraSetup(mode, pointing=pointing or GIMBAL_POINTINGS[0])


def add_camera_flags(p: argparse.ArgumentParser, pointing: bool = True) -> None:
    """``--camera fixed|level|gimbal`` (and the gimbal planner's ``--pointing``)."""
    p.add_argument(
        "--camera",
        choices=CAMERA_MODES,
        default="fixed",
        help="fixed: the paper's camera on the airframe, looking down (default); level: on a "
        "levelling mount; gimbal: on a two-axis gimbal that looks at the filter's aim point, "
        "with a detection range (docs/experiments.md)",
    )
    if pointing:
        p.add_argument(
            "--pointing",
            choices=GIMBAL_POINTINGS,
            default=None,
            help="with --camera gimbal: the planner's model of the pointing (RhcConfig.pointing; "
            "default look-at, the policy the lockstep flies)",
        )


class LookAtMount:
    """The simulator's gimbal (flightsim's ``SimGimbal``, wrapped) pointed at a ground point:
    at every autopilot tick the look-at angles from the aircraft's state to ``aim_ne`` (as an
    autopilot's mount does in ROI mode), rate limited and kept inside the limits, become the
    gimbal's angle target; the gimbal then moves with its own slew limits and lag. The
    lockstep ``Simulation`` calls ``reset``, ``advance`` and ``attitude`` as it would the bare
    gimbal's, so each frame's pose carries the attitude the mount had at its exposure.

    At a yaw end stop a look-at angle in the unreachable aft sector is held at the stop on the
    side the gimbal is on (no slew round the front each time the target crosses the tail)."""

    def __init__(self, gimbal: Any, rate_dps: float = GIMBAL_RATE_DPS) -> None:
        spec = gimbal.spec
        self.gimbal = gimbal
        self.limits = GimbalLimits.of(spec)
        self.rate_rad_s = math.radians(rate_dps)
        self.aim_ne: np.ndarray | None = None
        self.pointing = RateLimitedPointing(self.limits, self.rate_rad_s)

    def reset(self, vehicle_yaw: float) -> None:
        """As ``SimGimbal.reset``; forgets the aim point and the command."""
        self.gimbal.reset(vehicle_yaw)
        self.aim_ne = None
        self.pointing = RateLimitedPointing(self.limits, self.rate_rad_s)

    def advance(self, dt: float, state: Any) -> None:
        """Command the look-at at ``state`` (the tick's new vehicle state), then move."""
        if self.aim_ne is not None:
            target = np.array([self.aim_ne[0], self.aim_ne[1], 0.0])
            pitch, yaw = look_at(state.position_ned, state.yaw, target)
            yaw = self._reachable_yaw(yaw)
            cmd_pitch, cmd_yaw = self.pointing.step(float(state.time_s), pitch, yaw)
            self.gimbal.set_angle_target(cmd_pitch, cmd_yaw, False)
        self.gimbal.advance(dt, state)

    def _reachable_yaw(self, yaw: float) -> float:
        lim = self.limits
        if lim.full_yaw or lim.yaw_min <= wrap_pi(yaw) <= lim.yaw_max:
            return yaw
        now = self.gimbal.yaw if self.pointing.yaw is None else self.pointing.yaw
        return lim.yaw_max if now >= 0.5 * (lim.yaw_min + lim.yaw_max) else lim.yaw_min

    def attitude(self) -> Any:
        """The camera's attitude now (``SimGimbal.attitude``)."""
        return self.gimbal.attitude()

    @property
    def angles(self) -> tuple[float, float]:
        """(pitch from the horizon, yaw from the heading) radians now: ``PlatformState.gimbal``."""
        return float(self.gimbal.pitch), float(self.gimbal.yaw)


__all__ = [
    "CAMERA_MODES",
    "GIMBAL_POINTINGS",
    "GIMBAL_RATE_DPS",
    "GIMBAL_TABLE",
    "CameraSetup",
    "LookAtMount",
    "add_camera_flags",
    "camera_setup",
    "detection_range_for",
]
