"""Particle filter, motion and sensor models, entropy estimators (pure numpy/scipy, no I/O)."""

from companion.tracking.entropy import DEFAULT_ESTIMATOR, ESTIMATORS, get_estimator
from companion.tracking.filter import FilterStep, ParticleFilter
from companion.tracking.motion import MotionModel, RandomWalk, RoadMotion
from companion.tracking.particles import ParticleSet
from companion.tracking.resampling import EssPolicy, resample
from companion.tracking.sensors import FootprintSensor, LinearGaussian, SensorModel

__all__ = [
    "DEFAULT_ESTIMATOR",
    "ESTIMATORS",
    "EssPolicy",
    "FilterStep",
    "FootprintSensor",
    "LinearGaussian",
    "MotionModel",
    "ParticleFilter",
    "ParticleSet",
    "RandomWalk",
    "RoadMotion",
    "SensorModel",
    "get_estimator",
    "resample",
]
