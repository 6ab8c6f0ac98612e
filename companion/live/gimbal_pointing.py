"""`companion run` with a gimballed camera (``[camera.gimbal]``): each frame is placed on the
gimbal attitude the autopilot reported for its exposure time (GIMBAL_DEVICE_ATTITUDE_STATUS, in
the link's pose history), and while engaged the gimbal is pointed at the estimate
(``[companion] gimbal_policy = "look-at"``), rate limited. Advisory mode commands no gimbal.

Look-at aims at the weighted mean of the particles within reach of the camera, which is the
estimate's mean once the target is tracked; during a search the mean of a spread cloud is often
empty ground (the middle of a ring of roads), while the mass within reach is where a look can
find the target. The reach is where the slant range is the middle of the tracker's detection
range (``[tracker] detection_full_range_m`` .. ``detection_zero_range_m``: the classifier finds a
car at 150 m and rarely past 250 m with the demo's camera), or ``REACH_ALT`` altitudes without
one."""

from __future__ import annotations

import logging
import math

import numpy as np

from camera.geometry import CameraModel
from companion.link.gimbal import GimbalLimits, RateLimitedPointing, look_at

log = logging.getLogger(__name__)
ATTITUDE_STATUS_HZ = 20.0  # asked of the autopilot: frames interpolate between reports
REACH_ALT = 2.0  # without a detection range: particles within this many altitudes count
MIN_MASS = 0.01  # ... when they hold at least this share of the weight, else the whole cloud


def reach_m(altitude_m: float, detection_range_m: tuple[float, float] | None) -> float:
    """How far from the point below the aircraft look-at considers the particles (m)."""
    alt = max(altitude_m, 1.0)
    if detection_range_m is None:
        return REACH_ALT * alt
    slant = 0.5 * (detection_range_m[0] + detection_range_m[1])
    return math.sqrt(max(slant * slant - alt * alt, 0.0))


def aim_point(positions: np.ndarray, weights: np.ndarray, uav_ne: np.ndarray, reach_m: float):
    """Where look-at points (north, east): the weighted mean of the particles within ``reach_m``
    of ``uav_ne``, or of all of them when those hold under ``MIN_MASS`` of the weight."""
    near = np.sum((positions - uav_ne) ** 2, axis=1) <= reach_m * reach_m
    w = weights * near
    if w.sum() < MIN_MASS * weights.sum():
        w = weights
    return (w @ positions) / w.sum()


class LookAtPointing:
    """Points the gimbal at the estimate's mean on the ground, ``hz`` times per second of the
    autopilot's clock, moving the command at most ``rate_dps``; inside the limits the gimbal
    manager announced (GIMBAL_MANAGER_INFORMATION), else the configured ones."""

    def __init__(
        self,
        link,
        camera: CameraModel,
        rate_dps: float,
        hz: float,
        detection_range_m: tuple[float, float] | None = None,
    ) -> None:
        spec = camera.gimbal
        self.detection_range_m = detection_range_m
        assert spec is not None
        self.link = link
        self.configured = GimbalLimits(
            spec.pitch_min_rad, spec.pitch_max_rad, spec.yaw_min_rad, spec.yaw_max_rad
        )
        self.pointing = RateLimitedPointing(self.configured, math.radians(rate_dps))
        self.period_s = 1.0 / hz
        self._next = -math.inf

    def step(self, t_ap: float, engaged: bool, particles) -> bool:
        """Send the pointing due at autopilot time ``t_ap`` at the ``aim_point`` of
        ``particles()`` (the filter's ParticleSet, taken only when a command is due); True when
        one was sent."""
        if not engaged or t_ap < self._next:
            return False
        sample = self.link.poses.sample(t_ap)
        if sample is None:
            return False
        ps, pose = particles(), sample.pose
        reach = reach_m(pose.altitude_m, self.detection_range_m)
        mean_ne = aim_point(ps.positions, ps.weights(), pose.position_ned[:2], reach)
        if not np.all(np.isfinite(mean_ne)):
            return False
        self._next = t_ap + self.period_s
        announced = self.link.gimbal.limits
        if announced is not None and announced != self.pointing.limits:
            self.pointing.limits = announced
        target = np.array([mean_ne[0], mean_ne[1], 0.0])  # the ground plane, D = 0
        pitch, yaw = look_at(sample.pose.position_ned, sample.pose.yaw, target)
        return self.link.point_gimbal(*self.pointing.step(t_ap, pitch, yaw))
