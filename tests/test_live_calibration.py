"""The live run's calibration (``pipeline.calibration_plot``): plan records and frame entropies as
``companion run`` keeps them, realised as costs.png realises them, the summary block and the
figure."""

import math

import numpy as np
import pytest

from companion.pipeline.calibration_plot import (
    live_calibration,
    live_series,
    plot_calibration,
    plot_live_calibration,
)
from companion.pipeline.plots import realised_cost

PLANNER = {"controller": "rhc", "dt_s": 1.0, "horizon_steps": 2}


def track_rows():
    """Frames every 0.5 s from t = 100 to 110 with entropy 20 - (t - 100); one frame lost."""
    t = np.arange(100.0, 110.01, 0.5)
    rows = [
        {"t": float(x), "h": None if x == 103.0 else 20.0 - (x - 100.0), "det": False} for x in t
    ]
    return rows


def plan_row(t0, samples, best=1):
    """A plan record as run.py writes it (the summary of ``Plan.summary`` minus its sequence)."""
    mean = [99.0, float(np.mean(samples)), 98.0]
    return {
        "kind": "plan",
        "time_s": t0,
        "plan_ms": 1.0,
        "best": best,
        "cost_mean": mean,
        "cost_bound": [0.1, 0.25, 0.1],
        "p_detect": [0.0, 0.0, 0.0],
        "n_samples": len(samples),
        "best_costs": list(samples),
    }


def test_live_series_realises_as_costs_png():
    track = track_rows()
    plans = [
        plan_row(100.0, [36.0, 37.0, 38.0]),  # realised 19 + 18 = 37
        plan_row(101.2, [30.0, 31.0, 40.0]),  # frames at 102.0 (18) and 103.0 (lost: NaN)
        plan_row(104.0, [20.0, 21.0, 22.0]),  # 15 + 14 = 29: above every sample
        plan_row(109.5, [10.0, 11.0, 12.0]),  # the run ended inside the horizon
        {"kind": "plan", "time_s": 105.0, "sequence": [0.1]},  # no prediction: left out
    ]
    s = live_series(track, plans, 1.0, 2)
    assert s.time_s.tolist() == [100.0, 101.2, 104.0, 109.5]
    assert s.predicted.tolist() == [37.0, pytest.approx(101.0 / 3), 21.0, 11.0]
    assert s.bound.tolist() == [0.25] * 4
    t = np.array([r["t"] for r in track])
    h = np.array([math.nan if r["h"] is None else r["h"] for r in track])
    want = [realised_cost(t, h, t0, 1.0, 2) for t0 in s.time_s]
    assert np.array_equal(s.realised, want, equal_nan=True)
    assert s.realised[0] == 37.0 and s.realised[2] == 29.0
    assert np.isnan(s.realised[1]) and np.isnan(s.realised[3])
    cal = live_calibration(track, plans, PLANNER)
    assert cal["n_plans"] == 2 and cal["n_samples"] == 3
    assert cal["bias_nat"] == pytest.approx(((37 - 37) + (21 - 29)) / 2)
    assert cal["coverage_90"] == pytest.approx(0.5) and cal["rank_histogram"] == [0, 1, 0, 1]


def test_proportional_run_has_no_calibration(tmp_path):
    plans = [{"kind": "plan", "time_s": 100.0 + k, "sequence": [0.0]} for k in range(5)]
    assert live_series(track_rows(), plans, 1.0, 2) is None
    assert live_calibration(track_rows(), plans, PLANNER) is None
    plot_live_calibration(tmp_path, track_rows(), plans, PLANNER)
    assert not (tmp_path / "calibration.png").exists()
    assert live_calibration([], [], PLANNER) is None


def test_a_real_plan_summary_feeds_the_block(tmp_path):
    """``Plan.summary()`` of the planner carries the chosen candidate's samples."""
    from camera.geometry import CameraModel
    from companion.planning.platform import CoordinatedTurn, PlatformState
    from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig
    from companion.tracking.camera_sensor import CameraSensor
    from companion.tracking.motion import RandomWalk

    cam = CameraModel(320, 240, hfov_rad=math.radians(40.0))
    planner = RecedingHorizonPlanner(
        CoordinatedTurn(0.2),
        RandomWalk(var_per_s=2.0),
        CameraSensor(cam, 0.1, math.radians(2.5)),
        RhcConfig(n_u=3, n_c=1, horizon_steps=2, n_samples=6),
    )
    rng = np.random.default_rng(5)
    x = rng.normal([60.0, 0.0], 20.0, (200, 2))
    lw = np.full(200, -math.log(200))
    plans = []
    for k in range(3):
        plan = planner.plan(PlatformState(0.0, 0.0, 0.0, 20.0, 150.0), x, lw, rng)
        summary = {key: v for key, v in plan.summary().items() if key != "sequence"}
        plans.append({"kind": "plan", "time_s": 104.0 + k, **summary})
        assert np.mean(summary["best_costs"]) == pytest.approx(summary["cost_mean"][plan.best])
    cal = live_calibration(track_rows(), plans, PLANNER)
    assert cal["n_plans"] == 3 and cal["n_samples"] == 6 and len(cal["rank_histogram"]) == 7
    plot_live_calibration(tmp_path, track_rows(), plans, PLANNER)
    assert (tmp_path / "calibration.png").stat().st_size > 1000


def test_plot_calibration_draws_nothing_without_rows(tmp_path):
    plot_calibration(tmp_path / "none.png", [])
    assert not (tmp_path / "none.png").exists()


def test_plans_a_deadline_cut_short_of_the_horizon_are_left_out():
    short = {**plan_row(101.2, [5.0, 6.0, 7.0]), "evaluated": {"horizon_steps_skipped": 1}}
    full = {**plan_row(104.0, [20.0, 21.0, 22.0]), "evaluated": {"horizon_steps_skipped": 0}}
    s = live_series(track_rows(), [plan_row(100.0, [36.0, 37.0, 38.0]), short, full], 1.0, 2)
    assert s.time_s.tolist() == [100.0, 104.0]  # costs over one step are not the horizon's
