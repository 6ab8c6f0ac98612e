"""`companion run` with a gimballed camera (``[camera.gimbal]``): each frame is placed on the
gimbal attitude the autopilot reported for its exposure time (GIMBAL_DEVICE_ATTITUDE_STATUS, in
the link's pose history), and while engaged the gimbal is pointed at the estimate
(``[companion] gimbal_policy = "look-at"``), or at the estimate moved by the latest plan's aim
offset for the current step (``"planned"``: ``RhcConfig.pointing``), rate limited. Advisory mode
commands no gimbal.

Where it aims is ``companion.planning.aim``: the densest part of the particle mass within the
camera's reach."""

from __future__ import annotations

import logging
import math

import numpy as np

from camera.geometry import CameraModel
from camera.pointing import GimbalLimits, RateLimitedPointing, look_at
from companion.planning.aim import aim_point, reach_m

log = logging.getLogger(__name__)
ATTITUDE_STATUS_HZ = 20.0  # asked of the autopilot: frames interpolate between reports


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
        self.configured = GimbalLimits.of(spec)
        self.pointing = RateLimitedPointing(self.configured, math.radians(rate_dps))
        self.period_s = 1.0 / hz
        self._next = -math.inf

    def step(
        self, t_ap: float, engaged: bool, particles, offset_ne: np.ndarray | None = None
    ) -> bool:
        """Send the pointing due at autopilot time ``t_ap`` at the ``aim_point`` of
        ``particles()`` (the filter's ParticleSet, taken only when a command is due), moved by
        ``offset_ne`` (north, east m: a planned pointing's); True when one was sent."""
        if not engaged or t_ap < self._next:
            return False
        sample = self.link.poses.sample(t_ap)
        if sample is None:
            return False
        ps, pose = particles(), sample.pose
        reach = reach_m(pose.altitude_m, self.detection_range_m)
        mean_ne = aim_point(ps.positions, ps.weights(), pose.position_ned[:2], reach)
        if offset_ne is not None:
            mean_ne = mean_ne + np.asarray(offset_ne, float)
        if not np.all(np.isfinite(mean_ne)):
            return False
        self._next = t_ap + self.period_s
        announced = self.link.gimbal.limits
        if announced is not None and announced != self.pointing.limits:
            self.pointing.limits = announced
        target = np.array([mean_ne[0], mean_ne[1], 0.0])  # the ground plane, D = 0
        pitch, yaw = look_at(sample.pose.position_ned, sample.pose.yaw, target)
        return self.link.point_gimbal(*self.pointing.step(t_ap, pitch, yaw))
