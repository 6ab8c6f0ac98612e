"""Correlated detection outcomes (``[tracker] detection_correlation``): after a frame that saw
nothing P_detect is h (1 - c), after one that saw the target h + c (1 - h), in the likelihood
and the sampler alike; the frame tracker tells the sensor what the frame before saw."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camera.classify import ColourClassifier
from camera.geometry import CameraModel, Pose
from companion.pipeline.tracker_loop import CHAIN_GAP_S, FrameTracker
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.filter import ParticleFilter
from companion.tracking.motion import RandomWalk
from companion.tracking.resampling import EssPolicy

CAM = CameraModel(640, 480, hfov_rad=math.radians(60.0))
DOWN = Pose(np.array([0.0, 0.0, -150.0]), 0.0, 0.0, 0.0)
INSIDE, OUTSIDE = np.array([[0.0, 10.0]]), np.array([[0.0, 900.0]])


@pytest.mark.parametrize("previous, p_detect", [(None, 0.9), (False, 0.9 * 0.4), (True, 0.96)])
def test_the_previous_outcome_sets_p_detect_in_likelihood_and_sampler(previous, p_detect):
    """h = 0.9, c = 0.6: 0.9 unconditioned, 0.36 after a miss, 0.9 + 0.6 * 0.1 after a hit."""
    sensor = CameraSensor(CAM, p_miss=0.1, detection_correlation=0.6).at(DOWN, previous)
    assert math.exp(sensor.log_likelihood(None, INSIDE)[0]) == pytest.approx(1.0 - p_detect)
    assert sensor.log_likelihood(None, OUTSIDE)[0] == 0.0  # outside: no evidence either way
    rng = np.random.default_rng(2)
    n = 4000
    hits = sum(sensor.sample(INSIDE, np.ones(1), rng) is not None for _ in range(n))
    assert abs(hits - n * p_detect) < 4.0 * math.sqrt(n * p_detect * (1.0 - p_detect)) + 1.0


def test_independent_frames_ignore_the_previous_outcome():
    """c = 0 (eq. 18): the previous frame changes nothing; c outside [0, 1) is refused."""
    sensor = CameraSensor(CAM, p_miss=0.1)
    for previous in (None, False, True):
        assert sensor.at(DOWN, previous).miss_probability(INSIDE) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="detection_correlation"):
        CameraSensor(CAM, detection_correlation=1.0)


def _tracker(correlation: float) -> FrameTracker:
    """Half the particles under the camera, half far outside it; no motion to speak of."""
    positions = np.vstack([np.repeat(INSIDE, 200, axis=0), np.repeat(OUTSIDE, 200, axis=0)])
    pf = ParticleFilter.from_prior(
        RandomWalk(var_per_s=1e-12), positions, np.random.default_rng(1), EssPolicy(0.0)
    )
    sensor = CameraSensor(CAM, p_miss=0.1, detection_correlation=correlation)
    return FrameTracker(pf, sensor, ColourClassifier(), CAM)


def _inside_to_outside(tracker: FrameTracker) -> float:
    w = np.exp(tracker.pf.particles.log_weights)
    return float(w[:200].sum() / w[200:].sum())


def test_a_run_of_misses_counts_as_correlated_looks():
    """Three blank frames 0.1 s apart: the first miss weighs P_miss = 0.1, each later one
    1 - 0.9 (1 - c). A gap over ``CHAIN_GAP_S`` starts the chain again (an independent look)."""
    blank = np.full((CAM.height, CAM.width, 3), 90, np.uint8)  # grey: nothing to detect
    c = 0.6
    tracker, plain = _tracker(c), _tracker(0.0)
    after_miss = 1.0 - 0.9 * (1.0 - c)
    for k, t in enumerate((0.1, 0.2, 0.3)):
        assert tracker.process(t, blank, DOWN).used is None
        plain.process(t, blank, DOWN)
        assert _inside_to_outside(tracker) == pytest.approx(0.1 * after_miss**k)
        assert _inside_to_outside(plain) == pytest.approx(0.1 ** (k + 1))
    tracker.process(0.3 + CHAIN_GAP_S + 0.1, blank, DOWN)
    assert _inside_to_outside(tracker) == pytest.approx(0.1 * after_miss**2 * 0.1)
