"""Where a look-at gimbal aims: the weighted mean of the particles within the camera's reach.

During a search the mean of a spread cloud is often empty ground (the middle of a ring of
roads), while the mass within reach is where a look can find the target; once the target is
tracked it is the estimate's mean. The reach is where the slant range is the middle of the
tracker's detection range (``[tracker] detection_full_range_m`` .. ``detection_zero_range_m``),
or ``REACH_ALT`` altitudes without one. Pure: the live companion, the planner's model of the
gimbal and the experiments aim with it.
"""

from __future__ import annotations

import math

import numpy as np

REACH_ALT = 2.0  # without a detection range: particles within this many altitudes count
MIN_MASS = 0.01  # ... when they hold at least this share of the weight, else the whole cloud


def reach_m(altitude_m: float, detection_range_m: tuple[float, float] | None) -> float:
    """How far from the point below the aircraft look-at considers the particles (m)."""
    alt = max(altitude_m, 1.0)
    if detection_range_m is None:
        return REACH_ALT * alt
    slant = 0.5 * (detection_range_m[0] + detection_range_m[1])
    return math.sqrt(max(slant * slant - alt * alt, 0.0))


def aim_point(
    positions: np.ndarray, weights: np.ndarray, uav_ne: np.ndarray, reach_m: float
) -> np.ndarray:
    """Where look-at points (north, east): the weighted mean of the particles within ``reach_m``
    of ``uav_ne``, or of all of them when those hold under ``MIN_MASS`` of the weight.
    ``uav_ne`` (2,) gives (2,); many positions (..., 2) give an aim point for each (..., 2)."""
    uav = np.asarray(uav_ne, float)
    near = np.sum((positions - uav[..., None, :]) ** 2, axis=-1) <= reach_m * reach_m
    w = weights * near
    spread = w.sum(axis=-1) < MIN_MASS * weights.sum()
    w = np.where(np.asarray(spread)[..., None], weights, w)
    return (w @ positions) / w.sum(axis=-1)[..., None]
