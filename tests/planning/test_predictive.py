"""The chosen sequence's predictive runs: independent propagations give the honest spread."""

import math

import numpy as np
import pytest

from camera.geometry import CameraModel
from companion.planning.platform import CoordinatedTurn, PlatformState
from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.motion import RandomWalk

CAM = CameraModel(640, 480, hfov_rad=math.radians(24.0))
STATE = PlatformState(0.0, 0.0, 0.0, 20.0, 150.0)


def _planner(**kw):
    cfg = RhcConfig(n_u=3, n_c=3, horizon_steps=3, estimator="boers", **kw)
    return RecedingHorizonPlanner(CoordinatedTurn(0.2), RandomWalk(5.0), CameraSensor(CAM), cfg)


def test_predictive_runs_spread_where_the_search_samples_collapse():
    """A spread cloud far from every footprint: no sample can see anything, so the search's
    samples of the chosen sequence are all one value; independent propagations are not, and the
    choice and the search statistics are those of the plan without them."""
    pts = np.random.default_rng(0).uniform([400.0, 400.0], [700.0, 700.0], (300, 2))
    plain = _planner().plan(STATE, pts, np.zeros(300), np.random.default_rng(1))
    assert np.ptp(plain.best_costs) == 0.0 and plain.predictive is None
    runs = _planner(predictive_runs=5).plan(STATE, pts, np.zeros(300), np.random.default_rng(1))
    assert runs.best == plain.best
    np.testing.assert_array_equal(runs.cost_mean, plain.cost_mean)
    assert runs.best_costs.shape == (5 * 20,)
    assert np.ptp(runs.best_costs) > 0.0
    assert len(runs.summary()["best_costs"]) == 100
    # the runs estimate the same expected cost
    assert abs(runs.best_costs.mean() - plain.cost_mean[plain.best]) < 0.5


def test_predictive_runs_are_validated():
    with pytest.raises(ValueError, match="predictive_runs"):
        RhcConfig(predictive_runs=-1)
