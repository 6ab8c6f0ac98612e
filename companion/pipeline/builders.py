"""The tracker built from a companion config: motion, camera sensor, prior filter, speed law.

The live application and replay build the same tracker from ``CompanionConfig``.
"""

from __future__ import annotations

import math

import numpy as np

from companion.pipeline.config import CompanionConfig
from companion.planning.speed import SpeedPolicy
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.entropy import DEFAULT_ESTIMATOR
from companion.tracking.filter import ParticleFilter
from companion.tracking.motion import RandomWalk, RoadMotion
from companion.tracking.prior import uniform_prior
from infotrack.config import UserError


def build_motion(cfg: CompanionConfig):
    """The tracker's target motion model from ``[tracker]`` (road model on the shared network)."""
    t = cfg.tracker
    kind = t["motion"]
    if kind == "auto":
        kind = "road" if len(cfg.roads) else "random_walk"
    if kind == "road":
        return RoadMotion(cfg.roads, t["v_nom_mps"], t["random_var_m2_per_s"])
    return RandomWalk(var_per_s=t["random_var_m2_per_s"])


def build_sensor(cfg: CompanionConfig) -> CameraSensor:
    t = cfg.tracker
    return CameraSensor(
        cfg.camera,
        t["p_miss"],
        math.radians(t["bearing_sigma_deg"]),
        t["false_alarm_prob"],
        math.radians(t["attitude_sigma_deg"]),
        cfg.detection_range_m,
        detection_tail=cfg.detection_tail,
        detection_correlation=t["detection_correlation"],
    )


def build_filter(cfg: CompanionConfig, motion, rng: np.random.Generator) -> ParticleFilter:
    """Uniform prior over the ``[prior]`` rectangle (with ``on_roads``, its road corridor)."""
    roads = cfg.roads if cfg.prior_on_roads else None
    n = cfg.tracker["particles"]
    try:
        prior = uniform_prior(cfg.prior_centre_ne, 0.5 * cfg.prior_size_ne, n, rng, roads)
    except ValueError as exc:  # a box whose road corridor is too thin for the particle count
        raise UserError(f"{cfg.path or 'config'}: key 'prior.on_roads': {exc}") from None
    return ParticleFilter.from_prior(motion, prior, rng)


def build_speed_policy(cfg: CompanionConfig) -> SpeedPolicy | None:
    """The ``[speed]`` airspeed law, or None when ``control`` is off."""
    sp = cfg.speed
    if not sp["control"]:
        return None
    return SpeedPolicy(
        sp["cruise_mps"], sp["min_mps"], sp["max_mps"], sp["gain_per_s"], sp["track_sigma_m"]
    )


def estimator_name(cfg: CompanionConfig) -> str:
    name = cfg.tracker["estimator"]
    return DEFAULT_ESTIMATOR if name == "default" else name
