"""The planner's model of a pointed camera gimbal (``RhcConfig.pointing``): the attitude each look's
camera has along a candidate's rollout when the live pointing policy steers it.

``look-at`` (``companion.live.gimbal_pointing``): at each look the gimbal is commanded to
``camera.pointing.look_at`` the aim point, clamped to the gimbal's limits and moved at most
``rate`` per second from where it was (``camera.pointing.RateLimitedPointing``; here vectorised
over the candidates and tested equal to it), starting from ``PlatformState.gimbal`` at plan time
(None: at the first look's look-at angles).

The aim point of a look is ``planning.aim.aim_point`` (the densest part of the particle mass within
reach of the look's own position) of the particles predicted to the look's time without
observations, with the plan-start weights: the live policy aims at the filter's current (predicted)
cloud, so a moving target's aim moves with it over the horizon. The cloud is predicted without
noise (each particle moves to the weighted mean of its motion components), so that the attitudes
are a function of the plan's inputs alone: the faithful and the fast search, the predictive runs
and the lockstep experiments' re-evaluations see the same camera, and no random number is drawn. It
is computed at the step ends and interpolated linearly for the looks in between. Not modelled: the
filter's updates within the horizon (the aim of a sampled sequence after a detection or a miss
would be per sample, one camera pose per sample instead of per candidate).

``planned``: per candidate, an aim offset for each horizon step from ``pointing_offsets`` (the
aim point itself and one standard deviation either way along the cloud's two principal axes),
chosen greedily step by step (the rate-limited gimbal continuing from the previous step's
choice) by the predicted probability of detecting the target in the step's middle and last looks
(``detection_probability``, on ``DETECT_PARTICLES`` particles: a cheap proxy, where scoring every
option by the step's expected entropy would cost the search once per option); the candidates are
then scored by the planner with those attitudes.
The greedy choice depends only on a candidate's past, so candidates sharing a control prefix
share their pointing (the fast search's pose groups stay valid). Pure array code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from camera.pointing import GimbalLimits
from companion.planning.aim import aim_point, reach_m
from companion.planning.looks import LookBatch
from companion.planning.platform import PlatformState, Rollout, wrap_angle

DETECT_PARTICLES = 128  # particles (by weight) the planned pointing's detection score uses


def scored_looks(kl: int) -> np.ndarray:
    """The looks of a step (of ``kl``) the planned pointing's score tests: its middle and last."""
    return np.unique([(kl - 1) // 2, kl - 1])


def look_at_many(
    north: np.ndarray, east: np.ndarray, yaw: np.ndarray, altitude_m: float, aim: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``camera.pointing.look_at`` from many poses (arrays of one shape) to ground points ``aim``
    (same shape + (2,)): pitch from the horizon and yaw from the heading ``yaw``."""
    dn = aim[..., 0] - north
    de = aim[..., 1] - east
    horizontal = np.hypot(dn, de)
    pitch = -np.arctan2(np.full_like(horizontal, float(altitude_m)), horizontal)
    yaw_v = np.where(horizontal > 1e-9, np.arctan2(de, dn) - yaw, 0.0)
    return pitch, wrap_angle(yaw_v)


def clamp_many(
    limits: GimbalLimits, pitch: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``GimbalLimits.clamp`` of arrays: the nearest reachable angles."""
    yaw = wrap_angle(yaw)
    if not limits.full_yaw:
        yaw = np.minimum(np.maximum(yaw, limits.yaw_min), limits.yaw_max)
    return np.minimum(np.maximum(pitch, limits.pitch_min), limits.pitch_max), yaw


def rate_limited(
    limits: GimbalLimits,
    rate_rad_s: float,
    start: tuple[float, float] | tuple[np.ndarray, np.ndarray] | None,
    times: np.ndarray,
    pitch: np.ndarray,
    yaw: np.ndarray,
    t_start: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The commands (C, M) of ``RateLimitedPointing`` for the wanted angles ``pitch``, ``yaw``
    (C, M) at ``times`` (M,), for C gimbals at once: started at ``start`` (angles, or arrays (C,))
    at ``t_start``, or, None, at the first wanted angles (the follower's first step)."""
    wp, wy = clamp_many(limits, pitch, yaw)
    out_p, out_y = np.empty_like(wp), np.empty_like(wy)
    if start is None:
        cur_p, cur_y, t_prev, m0 = wp[:, 0], wy[:, 0], float(times[0]), 1
        out_p[:, 0], out_y[:, 0] = cur_p, cur_y
    else:
        cur_p, cur_y = clamp_many(limits, np.asarray(start[0], float), np.asarray(start[1], float))
        cur_p, cur_y = (
            np.broadcast_to(cur_p, wp[:, 0].shape),
            np.broadcast_to(cur_y, wp[:, 0].shape),
        )
        t_prev, m0 = float(t_start), 0
    for m in range(m0, wp.shape[1]):
        room = rate_rad_s * max(0.0, float(times[m]) - t_prev)
        dp = np.minimum(np.maximum(wp[:, m] - cur_p, -room), room)
        dy = wy[:, m] - cur_y
        if limits.full_yaw:
            dy = wrap_angle(dy)
        dy = np.minimum(np.maximum(dy, -room), room)
        cur_p, cur_y = clamp_many(limits, cur_p + dp, cur_y + dy)
        out_p[:, m], out_y[:, m] = cur_p, cur_y
        t_prev = float(times[m])
    return out_p, out_y


def predicted_cloud(motion: Any, positions: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """The particles (steps + 1, N, 2) at 0, dt, ..., steps dt predicted without noise: each moves
    to the weighted mean of its motion components (a model without ``components`` stays)."""
    x = np.asarray(positions, float).reshape(-1, 2)
    out = [x]
    for _ in range(steps):
        if not hasattr(motion, "components"):
            out.append(x)
            continue
        means, log_w, parent = motion.components(x, dt)
        w = np.exp(log_w)
        total = np.bincount(parent, w, len(x))
        x = np.stack(
            [np.bincount(parent, w * means[:, i], len(x)) / total for i in range(2)], axis=1
        )
        out.append(x)
    return np.stack(out)


def pointing_offsets(positions: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The planned pointing's aim offsets (5, 2) north/east: none, and one standard deviation
    either way along the weighted cloud's two principal axes (first: none, so ties keep look-at)."""
    w = weights / weights.sum()
    d = positions - w @ positions
    cov = (d * w[:, None]).T @ d
    val, vec = np.linalg.eigh(cov)
    axes = vec * np.sqrt(np.maximum(val, 0.0))[None, :]  # columns: the axes scaled by sigma
    a1, a2 = axes[:, 1], axes[:, 0]
    return np.stack([np.zeros(2), a1, -a1, a2, -a2])


@dataclass(frozen=True)
class GimbalPlanModel:
    """The pointed gimbal of ``RhcConfig.pointing`` "look-at" / "planned": ``point`` gives a
    rollout of looks their gimbal attitudes (and the planned aim offsets)."""

    limits: GimbalLimits
    rate_rad_s: float
    detection_range_m: tuple[float, float] | None
    planned: bool = False

    @classmethod
    def of(cls, sensor: Any, rate_dps: float, planned: bool) -> GimbalPlanModel:
        """The model for the sensor's camera gimbal (``sensor.camera.gimbal`` must be set)."""
        spec = sensor.camera.gimbal
        if spec is None:
            raise ValueError("a gimbal model needs a camera with a gimbal")
        return cls(GimbalLimits.of(spec), math.radians(rate_dps), sensor.detection_range_m, planned)

    def view(self, altitude_m: float) -> tuple[GimbalLimits, float]:
        """(limits, reach m) of the look-at camera at ``altitude_m`` (``terminal.time_to_view``)."""
        return self.limits, reach_m(altitude_m, self.detection_range_m)

    def point(
        self,
        state: PlatformState,
        positions: np.ndarray,
        weights: np.ndarray,
        looks: Rollout,
        frames_per_step: int,
        dt: float,
        motion: Any,
        sensor: Any = None,
    ) -> tuple[Rollout, np.ndarray]:
        """``looks`` (C, T K) with the gimbal attitude of each look, and the aim offsets
        (C, T, 2) north/east of each step (zeros for look-at); ``sensor`` scores the planned
        pointing's options (``detection_probability``)."""
        kl = frames_per_step
        c, m_n = looks.north.shape
        t_n = m_n // kl
        x = np.asarray(positions, float).reshape(-1, 2)
        w = np.asarray(weights, float)
        cloud = predicted_cloud(motion, x, dt, t_n)  # (T + 1, N, 2)
        reach = reach_m(state.altitude_m, self.detection_range_m)
        # the aim at each step end, from the candidate's position there (0: the plan's start)
        here = np.array([state.north_m, state.east_m])
        aims = np.empty((c, t_n + 1, 2))
        aims[:, 0] = aim_point(cloud[0], w, here, reach)
        for k in range(1, t_n + 1):
            uav = np.stack([looks.north[:, k * kl - 1], looks.east[:, k * kl - 1]], axis=1)
            aims[:, k] = aim_point(cloud[k], w, uav, reach)
        frac = (np.arange(kl) + 1.0) / kl  # the looks' places within their step
        offsets = np.zeros((c, t_n, 2))
        options = pointing_offsets(x, w) if self.planned else np.zeros((1, 2))
        sub = _by_weight(w, DETECT_PARTICLES) if self.planned else None
        pitch, yaw = np.empty((c, m_n)), np.empty((c, m_n))
        start = state.gimbal
        for k in range(t_n):
            m = slice(k * kl, (k + 1) * kl)
            aim = (1.0 - frac)[None, :, None] * aims[:, k, None] + frac[None, :, None] * aims[
                :, k + 1, None
            ]  # (C, K, 2)
            times = (k * kl + np.arange(kl) + 1.0) * (dt / kl)
            north, east, heading = looks.north[:, m], looks.east[:, m], looks.yaw[:, m]
            if sub is not None:  # the particles at the scored looks, for the planned score
                a = frac[scored_looks(kl)]
                x_look = (1.0 - a)[:, None, None] * cloud[k][None, sub]
                x_look = x_look + a[:, None, None] * cloud[k + 1][None, sub]  # (J, P, 2)
                w_sub = w[sub] / w[sub].sum()
            best_score = None
            for o, off in enumerate(options):
                want = look_at_many(north, east, heading, looks.altitude_m, aim + off)
                cp, cy = rate_limited(self.limits, self.rate_rad_s, start, times, *want, k * dt)
                if sub is None:
                    pitch[:, m], yaw[:, m] = cp, cy
                    break
                j = scored_looks(kl)
                score = detection_probability(
                    sensor, looks, k * kl + j, cp[:, j], cy[:, j], x_look, w_sub
                )
                # the first option (no offset) unless another detects more
                better = np.ones(c, bool) if o == 0 else score > best_score + 1e-9
                pitch[better, m], yaw[better, m] = cp[better], cy[better]
                offsets[better, k] = off
                best_score = score if o == 0 else np.where(better, score, best_score)
            # the next step starts where this one's last look left the gimbal
            start = (pitch[:, (k + 1) * kl - 1], yaw[:, (k + 1) * kl - 1])
        return replace(looks, gimbal_pitch=pitch, gimbal_yaw=yaw), offsets


def _by_weight(weights: np.ndarray, n: int) -> np.ndarray:
    """``n`` particle indices by weight, deterministically (systematic with offset 1/2)."""
    cdf = np.cumsum(weights / weights.sum())
    return np.minimum(np.searchsorted(cdf, (np.arange(n) + 0.5) / n), len(weights) - 1)


def detection_probability(
    sensor: Any,
    looks: Rollout,
    m: np.ndarray,
    pitch: np.ndarray,
    yaw: np.ndarray,
    x_looks: np.ndarray,
    w: np.ndarray,
) -> np.ndarray:
    """(C,) the probability that the target (the particles ``x_looks`` (J, P, 2) at the looks
    ``m`` (J,) of ``looks``, weights ``w`` (P,)) is detected at least once by those looks with the
    gimbal at ``pitch``, ``yaw`` (C, J): ``sum_i w_i (1 - prod_j (1 - inside_ij (1 -
    p_miss_ij)))``, the footprints as ``LookBatch`` tests them (the undistorted pinhole)."""
    c = looks.north.shape[0]
    at = Rollout(
        looks.north[:, m], looks.east[:, m], looks.yaw[:, m], looks.roll[:, m], looks.altitude_m
    )
    batch = LookBatch(
        sensor, replace(at, gimbal_pitch=pitch, gimbal_yaw=yaw), np.arange(c), 0, len(m), x_looks
    )
    p_seen = np.where(batch.inside, 1.0 - batch.p_miss, 0.0)  # (C, J, P)
    return (1.0 - np.prod(1.0 - p_seen, axis=1)) @ w
