"""Cost-to-go beyond the planning horizon: how soon a base policy brings the target into view.

The entropy cost of eq. (4) only sees ``T`` steps. When no candidate can bring the footprint over
the target within them (the target is far, or behind the aircraft after an overflight) every
candidate costs the same and the choice is the finite horizon's blind spot. A rollout heuristic
(Bertsekas' rollout algorithm) fills it: from each candidate's end state a simple base policy
(pursuit of the predicted target mean, aimed so that the camera's level-flight footprint centre
and not the aircraft goes over it) is flown on eq. (17) until the predicted target mean lies in
the camera footprint. The number of steps it takes ranks candidates that the horizon's entropy
cannot tell apart. It never overrides a significant entropy difference.

Pure numpy: every candidate is rolled out at once, its footprint tested with
``CameraModel.in_footprint_level`` on arrays of poses. With a pointed gimbal (``RhcConfig.pointing``
"look-at" / "planned") the camera looks at the target wherever the gimbal can reach it: the base
policy pursues the target itself, and the target is in view once it is within the aim's reach
(``planning.aim.reach_m``) and its look-at angles inside the gimbal's limits.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from camera.geometry import CameraModel, Pose
from camera.pointing import GimbalLimits
from companion.planning.gimbal_model import clamp_many, look_at_many
from companion.planning.platform import G_MPS2, arc_step, wrap_angle
from companion.tracking.particles import normalize_log_weights

TRACK_PARTICLES = 200  # particles drawn by weight to predict the target mean beyond the horizon


def predicted_track(
    motion: Any,
    positions: np.ndarray,
    log_weights: np.ndarray,
    dt: float,
    horizon_steps: int,
    extra_steps: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """The target mean predicted (no observations) at the horizon's end and ``extra_steps``
    steps after it, (extra_steps + 1, 2), from ``TRACK_PARTICLES`` particles drawn by weight."""
    w = np.exp(normalize_log_weights(np.asarray(log_weights, float)))
    x = np.asarray(positions, float).reshape(-1, 2)[rng.choice(len(w), TRACK_PARTICLES, p=w)]
    for _ in range(horizon_steps):
        x = motion.sample(x, dt, rng)
    track = np.empty((max(int(extra_steps), 0) + 1, 2))
    track[0] = x.mean(axis=0)
    for k in range(1, len(track)):
        x = motion.sample(x, dt, rng)
        track[k] = x.mean(axis=0)
    return track


def footprint_centre_offset(camera: CameraModel, altitude_m: float) -> np.ndarray:
    """Ground offset (forward, right), metres, of the optical axis' ground point in level flight."""
    pose = Pose(np.array([0.0, 0.0, -float(altitude_m)]), 0.0, 0.0, 0.0)
    centre = np.array([[(camera.width - 1) / 2.0, (camera.height - 1) / 2.0]])
    ground, ok = camera.back_project(pose, centre)
    if not bool(np.asarray(ok).reshape(-1)[0]):
        return np.zeros(2)
    g = np.asarray(ground, float).reshape(-1)[:2]
    r = np.hypot(*g)
    limit = camera.footprint_max_range_m
    return g if r <= limit else g * (limit / r)


def time_to_view(
    camera: CameraModel,
    north: np.ndarray,
    east: np.ndarray,
    yaw: np.ndarray,
    speed_mps: float,
    altitude_m: float,
    target_track: np.ndarray,
    dt: float,
    u_max: float,
    gain_per_s: float = 0.5,
    substeps: int = 4,
    straight_s: tuple[float, ...] = (0.0, 4.0, 8.0),
    gimbal: tuple[GimbalLimits, float] | None = None,
) -> np.ndarray:
    """(C,) seconds the base policy needs from each state (C,) until the predicted target mean,
    ``target_track[k]`` (M + 1, 2) at ``k dt`` from now (linear in between), is in the footprint;
    ``inf`` when it never is within ``M dt``. The footprint is tested ``substeps`` times a step so
    that a head-on pass over the target is not stepped over. The base policy is the best of
    pure pursuits that start after flying straight for each of ``straight_s`` seconds: a target
    inside the turning circle cannot be reached by pursuit alone, which circles it. ``gimbal``
    (limits, reach in m): a look-at gimbal's camera instead (the module docstring)."""
    c = len(np.atleast_1d(north))
    delay = np.repeat(np.asarray(straight_s, float)[None, :], c, axis=0).reshape(-1)
    n = np.repeat(np.array(north, float).reshape(-1), len(straight_s))
    e = np.repeat(np.array(east, float).reshape(-1), len(straight_s))
    y = np.repeat(np.array(yaw, float).reshape(-1), len(straight_s))
    track = np.asarray(target_track, float).reshape(-1, 2)
    h = dt / substeps
    out = np.full(len(n), np.inf)
    off = footprint_centre_offset(camera, altitude_m) if gimbal is None else np.zeros(2)
    live = np.ones(len(n), bool)
    for j in range(1, (len(track) - 1) * substeps + 1):
        k, f = divmod(j, substeps)
        a = f / substeps
        tgt = track[k] if a == 0.0 else (1.0 - a) * track[k] + a * track[k + 1]
        cy, sy = np.cos(y), np.sin(y)
        aim_n = tgt[0] - (off[0] * cy - off[1] * sy)
        aim_e = tgt[1] - (off[0] * sy + off[1] * cy)
        err = wrap_angle(np.arctan2(aim_e - e, aim_n - n) - y)
        u = np.where(j * h > delay, np.clip(gain_per_s * err, -u_max, u_max), 0.0)
        n, e, y = arc_step(n, e, y, u, speed_mps, h)
        roll = np.arctan(speed_mps * u / G_MPS2)
        if gimbal is None:
            seen = live & camera.in_footprint_level(
                n, e, y, roll, altitude_m, np.broadcast_to(tgt, (len(n), 2))
            )
        else:
            seen = live & in_gimbal_view(gimbal, n, e, y, altitude_m, tgt)
        out[seen] = j * h
        live &= ~seen
        if not live.any():
            break
    return out.reshape(c, len(straight_s)).min(axis=1)


def in_gimbal_view(
    gimbal: tuple[GimbalLimits, float],
    north: np.ndarray,
    east: np.ndarray,
    yaw: np.ndarray,
    altitude_m: float,
    target: np.ndarray,
) -> np.ndarray:
    """(C,) bool: a look-at gimbal (limits, reach m) on the aircraft at ``north``, ``east``,
    heading ``yaw`` (C,) has the ground point ``target`` (2,) in view: within reach, and its
    look-at angles reachable (so the optical axis is on it)."""
    limits, reach = gimbal
    near = (target[0] - north) ** 2 + (target[1] - east) ** 2 <= reach * reach
    pitch, yaw_v = look_at_many(
        north, east, yaw, altitude_m, np.broadcast_to(target, (len(north), 2))
    )
    cp, cy = clamp_many(limits, pitch, yaw_v)
    return near & (np.abs(cp - pitch) <= 1e-9) & (np.abs(wrap_angle(cy - yaw_v)) <= 1e-9)
