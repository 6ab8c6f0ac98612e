"""Proportional heading-rate control toward the particle filter's mean (Simulation 2).

The certainty-equivalence baseline: steer the heading toward the estimated target position,
``u = clip(k * wrap(bearing_to_mean - psi), -u_max, u_max)``.
"""

from __future__ import annotations

import numpy as np

from companion.planning.platform import PlatformState, wrap_angle


class ProportionalController:
    """Turn rate proportional to the heading error toward a point (the estimate's mean)."""

    def __init__(self, gain_per_s: float = 0.5, u_max: float = 0.2) -> None:
        if not gain_per_s > 0.0 or not u_max > 0.0:
            raise ValueError("gain_per_s and u_max must be > 0")
        self.gain = float(gain_per_s)
        self.u_max = float(u_max)

    def heading_error(self, state: PlatformState, target_ne: np.ndarray) -> float:
        """Signed angle (rad, positive = target to the right) from the heading to the target."""
        d = np.asarray(target_ne, float) - (state.north_m, state.east_m)
        return float(wrap_angle(np.arctan2(d[1], d[0]) - state.yaw))

    def control(self, state: PlatformState, target_ne: np.ndarray) -> float:
        """Turn rate (rad/s) toward ``target_ne`` (north, east), saturated at ``u_max``."""
        err = self.heading_error(state, target_ne)
        return float(np.clip(self.gain * err, -self.u_max, self.u_max))

    def control_from_particles(
        self, state: PlatformState, positions: np.ndarray, log_weights: np.ndarray
    ) -> float:
        """Turn rate toward the weighted mean of a particle set ((N, 2) + (N,) log-weights)."""
        lw = np.asarray(log_weights, float)
        w = np.exp(lw - lw.max())
        mean = (w[:, None] * np.asarray(positions, float)).sum(axis=0) / w.sum()
        return self.control(state, mean)
