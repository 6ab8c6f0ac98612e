"""`companion run` plans with the gimbal it points (issue 22): the planner's pointing follows
``[companion] gimbal_policy``, its start is the reported gimbal attitude, and the request crosses
the process boundary with it."""

import dataclasses
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

from companion.link.pose_history import PoseHistory
from companion.live.planner_worker import PlanController, PlanRequest, planner_pointing
from companion.live.run import platform_state
from companion.pipeline.builders import build_motion, build_sensor
from companion.pipeline.config import load_companion_config
from companion.planning.platform import PlatformState

ROOT = Path(__file__).resolve().parents[1]
GIMBAL_CFG = load_companion_config(ROOT / "configs" / "scenarios" / "demo-gimbal.toml")
PLAIN_CFG = load_companion_config(ROOT / "configs" / "scenarios" / "demo.toml")


def _with(cfg, **link):
    quick = {**cfg.planner, "predictive_runs": 0, "n_samples": 6, "horizon_steps": 3}
    return dataclasses.replace(cfg, link={**cfg.link, **link}, planner=quick)


def test_the_planner_models_the_pointing_the_companion_commands():
    assert planner_pointing(GIMBAL_CFG) == "look-at"  # the default policy
    assert planner_pointing(_with(GIMBAL_CFG, gimbal_policy="planned")) == "planned"
    assert planner_pointing(_with(GIMBAL_CFG, gimbal_policy="none")) == "fixed"
    assert planner_pointing(PLAIN_CFG) == "fixed"  # no [camera.gimbal]


@pytest.mark.parametrize("policy", ["look-at", "planned"])
def test_a_plan_request_with_the_gimbal_attitude_crosses_the_process_boundary(policy):
    cfg = _with(GIMBAL_CFG, gimbal_policy=policy, gimbal_rate_dps=45.0)
    controller = PlanController(cfg, build_motion(cfg), build_sensor(cfg), np.random.default_rng(1))
    rhc = controller.planner.config
    assert rhc.pointing == policy and rhc.gimbal_rate_dps == 45.0
    state = PlatformState(-50.0, 100.0, 0.3, 16.0, 150.0, (math.radians(-90.0), 0.0))
    pos = np.random.default_rng(5).normal([40.0, 250.0], [60.0, 20.0], (300, 2))
    req = pickle.loads(pickle.dumps(PlanRequest(1.0, state, pos, np.zeros(300))))
    assert req.state.gimbal == state.gimbal
    res = controller(req)
    gimbal = np.asarray(res.summary["gimbal_deg"])
    assert gimbal.shape == (3, 2)
    # 45 deg/s from straight down: after the first step's 1 s at most 45 deg up
    assert -90.0 <= gimbal[0, 0] <= -90.0 + 45.0 + 1e-9
    assert ("pointing_offset_ne" in res.summary) == (policy == "planned")


def test_the_planner_starts_from_the_reported_gimbal_with_its_yaw_from_the_course():
    poses = PoseHistory()
    heading = 0.5
    for t in np.arange(0.0, 2.01, 0.1):  # flying north-east, crabbing: course 0.4 rad
        poses.add_attitude(t, 0.0, 0.0, heading)
        poses.add_position(
            t, np.array([0.0, 0.0, -150.0]), 16.0 * np.array([np.cos(0.4), np.sin(0.4), 0.0])
        )
        poses.add_gimbal(t, 0.0, -1.0, 0.3)  # 0.3 rad right of the nose
    state = platform_state(poses, 1.0, gimbal=True)
    assert state.yaw == pytest.approx(0.4)
    assert state.gimbal == pytest.approx((-1.0, 0.3 + heading - 0.4))  # the same earth yaw
    assert platform_state(poses, 1.0, gimbal=False).gimbal is None
    assert platform_state(poses, 9.0, gimbal=True) is None  # no pose covers it
