"""Choosing among statistically tied candidates (``RhcConfig.tie_break``, ``planning.rhc``).

Candidates are tied with the best when the mean of their paired cost difference over the same
sampled sequences is within its 3-sigma bound (``tied_with_best``). ``"distance"`` then takes the
one ending nearest the target mean predicted to the end of the horizon (``predicted_mean``,
``nearest_end``); ``"intercept"`` the one from whose end the base policy of ``planning.terminal``
sees the predicted target soonest, then the nearest (``soonest_in_view``); ``"mass"`` the one from
whose end state the most predicted probability mass is soonest within reach (``most_mass_in_reach``:
a cost-to-go for search, where the mean of a spread or multi-modal cloud, a ring of roads, can lie
where no target is). Without a tie-break a
target beyond the horizon's reach makes every candidate cost the same and the choice is noise.
Kept apart from the search so the rules read on their own. Pure: randomness comes from the
``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from camera.geometry import CameraModel
from camera.pointing import GimbalLimits
from companion.planning.platform import Rollout
from companion.planning.scoring import cost_statistics
from companion.planning.terminal import time_to_view
from companion.tracking.particles import normalize_log_weights


def tied_with_best(costs: np.ndarray, best: int) -> np.ndarray:
    """Candidates (C,) bool whose sampled costs (C, S) cannot be told apart from ``best``'s:
    paired differences over the same sampled sequences (common random numbers), mean within the
    3-sigma bound."""
    diff = costs - costs[best]
    d_mean, d_bound = cost_statistics(diff)
    return d_mean <= d_bound


def predicted_mean(
    motion: Any,
    positions: np.ndarray,
    log_weights: np.ndarray,
    dt: float,
    steps: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """The filter mean predicted ``steps`` steps of ``dt`` ahead (no observations)."""
    x = predicted_particles(motion, positions, dt, steps, rng)
    return np.exp(normalize_log_weights(np.asarray(log_weights, float))) @ x


def predicted_particles(
    motion: Any, positions: np.ndarray, dt: float, steps: int, rng: np.random.Generator
) -> np.ndarray:
    """The particles (N, 2) predicted ``steps`` steps of ``dt`` ahead (no observations)."""
    x = np.asarray(positions, float).reshape(-1, 2)
    for _ in range(steps):
        x = motion.sample(x, dt, rng)
    return x


def _end_points(rollout: Rollout, ti: np.ndarray) -> np.ndarray:
    """The end positions (north, east) of the candidates ``ti``."""
    return np.stack([rollout.north[ti, -1], rollout.east[ti, -1]], axis=1)


def nearest_end(rollout: Rollout, tied: np.ndarray, aim: np.ndarray) -> int:
    """The ``tied`` candidate whose rollout ends nearest ``aim`` (north, east)."""
    ti = np.flatnonzero(tied)
    end = _end_points(rollout, ti)
    return int(ti[np.argmin(np.linalg.norm(end - aim, axis=1))])


def soonest_in_view(
    rollout: Rollout,
    tied: np.ndarray,
    track: np.ndarray,
    camera: CameraModel,
    speed_mps: float,
    altitude_m: float,
    dt: float,
    u_max: float,
    gimbal: tuple[GimbalLimits, float] | None = None,
) -> int:
    """The ``tied`` candidate from whose end state the base policy brings the predicted target
    ``track`` (``terminal.predicted_track``) into the footprint in the fewest steps, then the one
    ending nearest the track's first point; ``gimbal`` (limits, reach m): a look-at gimbal's
    camera (``terminal.time_to_view``)."""
    ti = np.flatnonzero(tied)
    end = _end_points(rollout, ti)
    seconds = time_to_view(
        camera,
        rollout.north[ti, -1],
        rollout.east[ti, -1],
        rollout.yaw[ti, -1],
        speed_mps,
        altitude_m,
        track,
        dt,
        u_max,
        gimbal=gimbal,
    )
    aim = track[0]
    order = np.lexsort((np.linalg.norm(end - aim, axis=1), seconds))
    return int(ti[order[0]])


def most_mass_in_reach(
    rollout: Rollout,
    tied: np.ndarray,
    positions: np.ndarray,
    log_weights: np.ndarray,
    speed_mps: float,
    turn_radius_m: float,
    horizon_s: float,
) -> int:
    """The ``tied`` candidate whose end state has the most predicted mass soon in reach:
    ``sum_i w_i exp(-t_i / horizon_s)`` over the particles (predicted to the horizon's end), with
    ``t_i`` a lower bound of the time to fly there (the turn toward the particle at
    ``turn_radius_m`` then the straight line, at ``speed_mps``): a discounted expected mass, the
    value of ending there for what lies beyond the horizon. The planner discounts over its own
    horizon: mass a horizon's flight away counts ``1/e`` of mass at hand, so near mass decides
    (with a long discount every interior point of a ring is worth about its mean distance, and
    the empty centre would win again)."""
    ti = np.flatnonzero(tied)
    x = np.asarray(positions, float).reshape(-1, 2)
    w = np.exp(normalize_log_weights(np.asarray(log_weights, float)))
    end = _end_points(rollout, ti)
    yaw = rollout.yaw[ti, -1]
    dn = x[None, :, 0] - end[:, None, 0]
    de = x[None, :, 1] - end[:, None, 1]
    dist = np.hypot(dn, de)
    turn = np.abs(np.angle(np.exp(1j * (np.arctan2(de, dn) - yaw[:, None]))))
    seconds = (dist + turn_radius_m * turn) / max(speed_mps, 1e-6)
    value = np.exp(-seconds / max(horizon_s, 1e-6)) @ w
    order = np.lexsort((-value,))
    return int(ti[order[0]])
