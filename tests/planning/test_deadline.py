"""Anytime planning: a plan against a deadline returns what it found by then and says what it left
out; without a deadline in reach it is the plan it always was."""

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pytest

from camera.geometry import CameraModel
from companion.live.planner_worker import PlanController, PlanDeadline, PlanRequest
from companion.pipeline.builders import build_motion, build_sensor
from companion.pipeline.config import companion_config, load_companion_config
from companion.planning import scoring
from companion.planning.platform import CoordinatedTurn, PlatformState
from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.motion import RandomWalk
from infotrack.config import ConfigError

SENSOR = CameraSensor(CameraModel(640, 480, hfov_rad=math.radians(24.0)))
MOTION = RandomWalk(var_per_s=5.0)
STATE = PlatformState(0.0, 0.0, 0.0, 20.0, 150.0)
ROOT = Path(__file__).resolve().parents[2]


def _cloud(n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(4)
    return rng.normal([60.0, 20.0], [15.0, 10.0], (n, 2)), np.zeros(n)


class CallsBudget:
    """A stop that says "stop" once it has been asked ``go`` times (a deterministic deadline)."""

    def __init__(self, go: int) -> None:
        self.go, self.asked = go, 0

    def __call__(self) -> bool:
        self.asked += 1
        return self.asked > self.go


def test_a_deadline_plan_under_a_slow_estimator_returns_in_time_and_reports_what_it_skipped(
    monkeypatch,
):
    cfg = RhcConfig(estimator="boers", predictive_runs=3, tie_break="mass")
    planner = RecedingHorizonPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, cfg)
    pts, lw = _cloud()
    planner.plan(STATE, pts, lw, np.random.default_rng(0))  # compiled kernels: the first call
    real = scoring.COLUMN_ESTIMATORS["boers"]

    def slow_boers(step, logf):  # an estimator on a machine far slower than this one
        time.sleep(0.05)
        return real(step, logf)

    monkeypatch.setitem(scoring.COLUMN_ESTIMATORS, "boers", slow_boers)
    deadline_s = 0.2
    t0 = time.perf_counter()
    end = t0 + deadline_s
    plan = planner.plan(
        STATE, pts, lw, np.random.default_rng(1), lambda: time.perf_counter() >= end
    )
    elapsed = time.perf_counter() - t0
    # the whole plan sleeps 6 + 3 * 6 = 24 times 50 ms (1.2 s) in the estimator alone; one horizon
    # step past the deadline is what an anytime plan may overrun by (generous margin on a busy
    # machine)
    assert elapsed < deadline_s + 0.8
    rec = plan.evaluated
    assert rec["deadline_hit"] is True
    k = rec["horizon_steps"]
    assert 1 <= k < cfg.horizon_steps
    assert rec["horizon_steps_skipped"] == cfg.horizon_steps - k
    assert rec["predictive_runs"] + rec["predictive_runs_skipped"] == cfg.predictive_runs
    assert rec["predictive_runs_skipped"] >= 1
    assert rec["candidates"] == len(plan.controls) and rec["candidates_skipped"] == 0
    assert rec["samples"] == cfg.n_samples == plan.n_samples
    assert plan.summary()["evaluated"] == rec
    # a valid plan: one of the candidates, scored over the steps evaluated (NaN after them)
    assert 0 <= plan.best < len(plan.controls)
    assert np.all(np.abs(plan.sequence) <= 0.2 + 1e-12)
    assert np.all(np.isfinite(plan.cost_mean))
    assert np.all(np.isfinite(plan.step_entropy_mean[:, :k]))
    assert np.all(np.isnan(plan.step_entropy_mean[:, k:]))
    assert np.allclose(plan.cost_mean, plan.step_entropy_mean[:, :k].sum(axis=1))
    if rec["predictive_runs"] == 0:
        assert plan.predictive is None
    else:
        assert len(plan.predictive) == rec["predictive_runs"] * cfg.n_samples


def test_a_deadline_never_reached_changes_nothing():
    cfg = RhcConfig(estimator="boers", predictive_runs=1, tie_break="mass", n_u=3, horizon_steps=4)
    planner = RecedingHorizonPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, cfg)
    pts, lw = _cloud()
    free = planner.plan(STATE, pts, lw, np.random.default_rng(2))
    timed = planner.plan(STATE, pts, lw, np.random.default_rng(2), lambda: False)
    assert free.evaluated is None and "evaluated" not in free.summary()
    assert timed.best == free.best
    np.testing.assert_array_equal(timed.costs, free.costs)
    np.testing.assert_array_equal(timed.predictive, free.predictive)
    assert timed.evaluated == {
        "candidates": 9,
        "candidates_skipped": 0,
        "horizon_steps": 4,
        "horizon_steps_skipped": 0,
        "samples": cfg.n_samples,
        "samples_skipped": 0,
        "sample_batches_dropped": 0,
        "predictive_runs": 1,
        "predictive_runs_skipped": 0,
        "deadline_hit": False,
    }


def test_the_faithful_plan_leaves_out_the_candidates_it_had_no_time_for():
    cfg = RhcConfig(mode="faithful", n_u=3, n_c=1, horizon_steps=1, n_samples=2)
    planner = RecedingHorizonPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, cfg)
    pts, lw = _cloud(60)
    plan = planner.plan(STATE, pts, lw, np.random.default_rng(3), CallsBudget(1))
    rec = plan.evaluated
    assert rec["candidates"] == 2 and rec["candidates_skipped"] == 1
    assert rec["deadline_hit"] is True
    assert np.all(np.isfinite(plan.cost_mean[:2])) and np.isnan(plan.cost_mean[2])
    assert np.all(np.isfinite(plan.p_detect[:2])) and np.isnan(plan.p_detect[2])
    assert plan.best in (0, 1)
    assert plan.best == int(np.argmin(plan.cost_mean[:2]))


def test_adaptive_batches_the_deadline_left_undrawn_are_counted():
    cfg = RhcConfig(adaptive=True, n_samples=4, max_samples=20, sample_batch=4, horizon_steps=2)
    cfg = dataclasses.replace(cfg, n_u=3, n_c=1, estimator="boers")
    planner = RecedingHorizonPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, cfg)
    pts, lw = _cloud()
    # the first evaluation asks once (before its second step); the next question stops sampling
    plan = planner.plan(STATE, pts, lw, np.random.default_rng(5), CallsBudget(1))
    rec = plan.evaluated
    if rec["samples"] == 4:  # stopped before separating: the undrawn samples are reported
        assert rec["samples_skipped"] == 16 and rec["deadline_hit"] is True
    else:  # separated before asking again: nothing was skipped (not the case this test wants)
        pytest.fail(f"the candidates separated with 4 samples: {rec}")
    assert rec["horizon_steps"] == 2 and rec["sample_batches_dropped"] == 0


def test_the_companion_deadline_stops_before_a_unit_that_would_end_late():
    now = [0.0]
    stop = PlanDeadline(1.0, clock=lambda: now[0])
    answers = []
    for t in (0.3, 0.6, 0.65, 0.9):  # units of 0.3, 0.3, 0.05 and 0.25 s
        now[0] = t
        answers.append(stop())
    # 0.6 + 0.3 and 0.65 + 0.05 end in time; 0.9 + 0.25 would end 0.15 s late
    assert answers == [False, False, False, True]
    now[0] = 1.2
    assert stop()  # past the deadline, whatever the unit


def test_the_companion_plans_against_half_its_control_period_by_default():
    cfg = companion_config({})
    assert cfg.planner["deadline_ms"] == 0.0
    assert cfg.plan_deadline_s == pytest.approx(0.5 * cfg.planner["dt_s"])
    # the demo's heavier plan gets more of its period, still less than all of it
    demo = load_companion_config(ROOT / "configs" / "scenarios" / "demo.toml")
    assert 0.5 * demo.planner["dt_s"] < demo.plan_deadline_s < demo.planner["dt_s"]
    assert companion_config({"planner": {"deadline_ms": 250.0}}).plan_deadline_s == 0.25
    with pytest.raises(ConfigError, match=r"planner\.deadline_ms"):
        companion_config({"planner": {"deadline_ms": -5.0}})


def test_the_plan_record_of_the_companion_says_what_it_evaluated_and_its_deadline():
    cfg = load_companion_config(ROOT / "configs" / "scenarios" / "demo.toml")
    cfg = dataclasses.replace(cfg, planner={**cfg.planner, "deadline_ms": 600000.0})
    controller = PlanController(cfg, build_motion(cfg), build_sensor(cfg), np.random.default_rng(9))
    rng = np.random.default_rng(5)
    pts = rng.normal([0.0, 150.0], 20.0, (200, 2))
    res = controller(
        PlanRequest(1.0, PlatformState(-50.0, 100.0, 0.3, 16.0, 150.0), pts, np.zeros(200))
    )
    rec = res.summary["evaluated"]
    assert rec["deadline_ms"] == 600000.0
    assert rec["deadline_hit"] is False and rec["horizon_steps_skipped"] == 0
    assert rec["horizon_steps"] == cfg.planner["horizon_steps"]
