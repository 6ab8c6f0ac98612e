"""The rollout cost-to-go planner (``planning.rollout``): base-policy tails and the choice they
change."""

import math

import numpy as np
import pytest

from camera.geometry import CameraModel
from companion.planning.platform import CoordinatedTurn, PlatformState
from companion.planning.proportional import ProportionalController
from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig
from companion.planning.rollout import RolloutPlanner, base_policy_tails
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.motion import RandomWalk

CAM = CameraModel(640, 480, hfov_rad=math.radians(24.0))
SENSOR = CameraSensor(CAM)
MOTION = RandomWalk(var_per_s=1.0)
STATE = PlatformState(0.0, 0.0, 0.0, 20.0, 150.0)


def test_tails_are_the_proportional_controller_flown_from_each_end_state():
    platform = CoordinatedTurn(0.2)
    controls = np.array([[0.2, 0.2], [0.0, 0.0], [-0.1, 0.1]])
    rollout = platform.rollout(STATE, controls, 1.0)
    track = np.array([[100.0, 80.0], [110.0, 80.0], [120.0, 80.0], [130.0, 70.0]])
    tails = base_policy_tails(rollout, 20.0, track, 1.0, 0.2)
    assert tails.shape == (3, 3)
    prop = ProportionalController(0.5, 0.2)
    for i in range(3):
        s = PlatformState(
            rollout.north[i, -1], rollout.east[i, -1], rollout.yaw[i, -1], 20.0, 150.0
        )
        for j in range(3):
            u = prop.control(s, track[j])
            assert tails[i, j] == pytest.approx(u, abs=1e-12)
            s = platform.step(s, u, 1.0)
    assert np.all(tails[1] > 0.0)  # the target is to the right of the straight candidate


def test_no_rollout_steps_is_the_plain_planner():
    rng = np.random.default_rng(5)
    pts = rng.normal([40.0, 10.0], 8.0, (200, 2))
    cfg = RhcConfig(n_u=3, n_c=1, horizon_steps=2, n_samples=8, estimator="boers")
    a = RecedingHorizonPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, cfg)
    b = RolloutPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, cfg, rollout_steps=0)
    pa = a.plan(STATE, pts, np.zeros(200), np.random.default_rng(1))
    pb = b.plan(STATE, pts, np.zeros(200), np.random.default_rng(1))
    assert pa.best == pb.best and np.array_equal(pa.costs, pb.costs)


def test_the_rollout_turns_toward_a_target_beyond_the_horizon():
    """A target 200 m ahead and 60 m to the right is out of every 2 s candidate's view: their
    costs tie exactly and the plain argmin takes the first candidate (full left). Followed by
    the base policy, the candidates that turn right see it sooner and cost less."""
    rng = np.random.default_rng(2)
    pts = rng.normal([200.0, 60.0], 4.0, (200, 2))
    cfg = RhcConfig(n_u=3, n_c=1, horizon_steps=2, n_samples=8, estimator="boers")
    plain = RecedingHorizonPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, cfg)
    p0 = plain.plan(STATE, pts, np.zeros(200), np.random.default_rng(3))
    assert np.ptp(p0.cost_mean) == pytest.approx(0.0, abs=1e-9)
    assert p0.sequence[0] == pytest.approx(-0.2)
    planner = RolloutPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, cfg, rollout_steps=10)
    plan = planner.plan(STATE, pts, np.zeros(200), np.random.default_rng(3))
    full = np.array(plan.evaluated["rollout_cost_mean"])
    assert plan.sequence[0] > 0.0
    assert plan.best == int(np.argmin(full))
    assert full[plan.best] < full[0]
    # the reported costs are the horizon's own T steps (tied, as the plain planner's; another
    # propagation of the same cloud)
    assert plan.costs.shape == (9, 8) and plan.step_entropy_mean.shape == (9, 2)
    assert np.ptp(plan.cost_mean) == pytest.approx(0.0, abs=1e-9)
    assert plan.cost_mean[0] == pytest.approx(p0.cost_mean[0], abs=0.2)
    assert full[0] > plan.cost_mean[0] + 40.0  # ten more steps of entropy


def test_negative_rollout_steps_are_refused():
    with pytest.raises(ValueError, match="rollout_steps"):
        RolloutPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, RhcConfig(), rollout_steps=-1)
