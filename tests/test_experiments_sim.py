"""`companion experiment sim2|sim3|sim4`: metrics, paired statistics, outputs, errors (also
sim3-passes')."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from companion.cli import main
from companion.experiments import sim_runner
from companion.experiments.sim import paper_specs
from companion.experiments.sim_plots import plot_calibration_figure
from companion.experiments.sim_runner import run_one
from companion.experiments.stats import (
    APPROACH_METRICS,
    RunLog,
    approach_metrics,
    calibration_series,
    first_pass_index,
    paired_difference,
    plan_realised_costs,
    pooled_calibration,
    realised_costs,
    run_metrics,
)
from companion.planning.platform import CoordinatedTurn
from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig


def test_realised_cost_is_sum_of_next_t_entropies():
    h = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert np.allclose(realised_costs(h, 2), [2 + 3, 3 + 4, 4 + 5][:3])
    assert len(realised_costs(h, 5)) == 0


def test_plan_realised_cost_is_the_plans_own_window():
    """The plan before step k predicts the entropies after steps k..k+T-1 (log entries k..k+T-1:
    entry k is the filter after step k); Figure 9's realised cost is one step later."""
    h = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    got = plan_realised_costs(h, 2)
    assert np.allclose(got[:4], [1 + 2, 2 + 3, 3 + 4, 4 + 5]) and np.isnan(got[4])
    assert np.allclose(realised_costs(h, 2), got[1:4])
    assert plan_realised_costs(h, 5)[0] == 15.0 and np.isnan(plan_realised_costs(h, 5)[1:]).all()
    assert np.isnan(plan_realised_costs(h, 6)).all()


def test_calibration_series_of_a_hand_log():
    """Plans with samples only (step 1 had none), realised over the plan's own T = 2 steps, made
    at the end of the previous step."""
    log = RunLog(
        time_s=[1.0, 2.0, 3.0, 4.0],
        entropy=[5.0, 4.0, 3.0, 2.0],
        predicted_cost=[8.0, math.nan, 6.0, 3.0],
        predicted_bound=[0.3, math.nan, 0.2, 0.1],
        predicted_samples=[[7.0, 9.0], None, [5.0, 7.0], [2.0, 4.0]],
        predicted_horizon_steps=2,
    )
    s = calibration_series(log)
    assert s.time_s.tolist() == [0.0, 2.0, 3.0]
    assert s.predicted.tolist() == [8.0, 6.0, 3.0] and s.bound.tolist() == [0.3, 0.2, 0.1]
    assert s.realised[:2].tolist() == [9.0, 5.0] and np.isnan(s.realised[2])
    cal = pooled_calibration([log, log])
    assert cal["n_plans"] == 4 and cal["bias_nat"] == pytest.approx(((8 - 9) + (6 - 5)) / 2)
    # realised 9 against samples (7, 9): one strictly below, rank 1; 5 against (5, 7): rank 0
    assert cal["rank_histogram"] == [2, 2, 0]
    # the 5-95 % bands are 7.1..8.9 and 5.1..6.9: 9 and 5 fall just outside
    assert cal["coverage_90"] == pytest.approx(0.0)
    assert calibration_series(RunLog(time_s=[1.0], entropy=[1.0])) is None
    assert pooled_calibration([RunLog(time_s=[1.0], entropy=[1.0])]) is None


def test_greedy_is_the_rhc_with_a_one_step_horizon(monkeypatch):
    """sim4's greedy baseline: the sim4 planner's settings with T = 1 (5 candidates); each of its
    plans in a run is the plan a T = 1 RHC built independently makes from the same state,
    particles and generator state, and its first control is the one flown."""
    spec = paper_specs(n_samples=4)["sim4"]
    rhc, greedy = spec.controllers[0], spec.controllers[2]
    assert (greedy.name, greedy.kind) == ("greedy", "rhc")
    assert (greedy.rhc.horizon_steps, greedy.rhc.n_c) == (1, 1) and rhc.rhc.horizon_steps == 6
    for f in ("n_u", "n_samples", "mode", "tie_break", "dt_s"):
        assert getattr(greedy.rhc, f) == getattr(rhc.rhc, f)
    calls = []

    class Spy(RecedingHorizonPlanner):
        def plan(self, state, positions, log_weights, rng):
            before = rng.bit_generator.state
            plan = super().plan(state, positions, log_weights, rng)
            calls.append((self, state, positions.copy(), log_weights.copy(), before, plan))
            return plan

    monkeypatch.setattr(sim_runner, "RecedingHorizonPlanner", Spy)
    log, _ = run_one(spec, greedy, 3, n_particles=80, duration_s=5.0)
    assert len(calls) == len(log.u) == 5
    cfg = RhcConfig(
        n_u=5, n_c=1, horizon_steps=1, dt_s=1.0, n_samples=4, mode="fast", tie_break="intercept"
    )
    for (spy, state, x, lw, before, plan), u in zip(calls, log.u, strict=True):
        assert plan.controls.shape == (5, 1)
        ref = RecedingHorizonPlanner(CoordinatedTurn(sim_runner.U_MAX), spy.motion, spy.sensor, cfg)
        rng = np.random.default_rng()
        rng.bit_generator.state = before
        want = ref.plan(state, x, lw, rng)
        assert want.best == plan.best and want.u == plan.u == u
        assert np.array_equal(want.cost_mean, plan.cost_mean)
    # the log keeps the greedy's one-step predictions, calibrated over one step
    assert log.predicted_horizon_steps == 1 and all(len(s) == 4 for s in log.predicted_samples)
    assert calibration_series(log).calibration()["n_plans"] == 5


def test_sim2_records_the_proportional_predictors_samples(tmp_path):
    spec = paper_specs(n_samples=3)["sim2"]
    log, _ = run_one(spec, spec.controllers[0], 1, n_particles=60, duration_s=8.0)
    assert log.predicted_horizon_steps == 6
    assert all(len(s) == 20 for s in log.predicted_samples)  # predictor.evaluate(..., 20)
    assert np.allclose([np.mean(s) for s in log.predicted_samples], log.predicted_cost)
    cal = pooled_calibration([log])
    assert cal["n_plans"] == 8 - 6 + 1 and len(cal["rank_histogram"]) == 21
    assert plot_calibration_figure({"proportional": [log]}, tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 1000
    # a controller without predictions draws nothing
    sim4 = paper_specs(n_samples=3)["sim4"]
    plog, _ = run_one(sim4, sim4.controllers[1], 1, n_particles=60, duration_s=3.0)
    assert plog.predicted_horizon_steps is None and set(plog.predicted_samples) == {None}
    assert not plot_calibration_figure({"proportional": [plog]}, tmp_path / "none.png")
    assert not (tmp_path / "none.png").exists()


def test_paired_difference_interval():
    a, b = [3.0, 4.0, 5.0, 6.0], [1.0, 1.0, 1.0, 1.0]
    r = paired_difference(a, b)
    assert r["mean_diff"] == pytest.approx(3.5)
    lo, hi = r["ci95"]
    half = 3.182446305284263 * np.std([2, 3, 4, 5], ddof=1) / 2.0  # t(0.975, 3)
    assert (lo, hi) == pytest.approx((3.5 - half, 3.5 + half))


def test_run_metrics_from_log():
    log = RunLog(
        time_s=[1.0, 2.0, 3.0],
        target_ne=[[0, 0], [0, 0], [0, 0]],
        estimate_ne=[[3, 4], [0, 0], [0, 0]],
        entropy=[3.0, 2.0, 1.0],
        detected=[False, True, False],
        in_footprint=[False, True, True],
    )
    m = run_metrics(log, 1, 1.0)
    assert m["time_avg_cost"] == pytest.approx(1.5)
    assert m["mean_entropy"] == pytest.approx(2.0)
    assert m["rms_position_error_m"] == pytest.approx(math.sqrt(25 / 3))
    assert m["time_to_first_detection_s"] == 2.0
    assert m["fraction_time_target_in_footprint"] == pytest.approx(2 / 3)


def test_sim3_run_is_seeded_and_consistent():
    spec = paper_specs(n_samples=3)["sim3"]
    assert spec.measurement == "azimuth"  # the bearing-only reading of eq. (18)
    assert {paper_specs()[n].measurement for n in ("sim2", "sim4")} == {"bearing2"}
    log_a, m_a = run_one(spec, spec.controllers[0], 5, n_particles=80, duration_s=3.0)
    log_b, m_b = run_one(spec, spec.controllers[0], 5, n_particles=80, duration_s=3.0)
    assert m_a == m_b and log_a.u == log_b.u  # same seed, same result
    assert len(log_a.time_s) == 6  # 3 s of 0.5 s steps
    assert np.allclose(np.diff(log_a.time_s), 0.5)
    assert all(abs(u) <= 0.2 + 1e-12 for u in log_a.u)
    # the aircraft flew at about 20 m/s
    p = np.asarray(log_a.uav_ne)
    assert np.linalg.norm(p[-1] - p[0]) == pytest.approx(20.0 * 2.5, rel=0.1)
    assert all(np.isfinite(log_a.entropy))
    assert set(APPROACH_METRICS) <= set(m_a)


def test_sim3_azimuth_observations_follow_the_sensor_model(monkeypatch):
    """The truth's observations in a sim3 run: one per detected frame, the ground-plane azimuth
    from the frame's pose to the true target within the sensor's noise; seeded."""
    calls = []
    real = sim_runner.model_azimuth

    def spy(sensor, pose, target_ne, normal):
        z = real(sensor, pose, target_ne, normal)
        c = pose.position_ned
        truth = math.atan2(target_ne[1] - c[1], target_ne[0] - c[0])
        calls.append((float(z[0]), truth, normal, sensor.sigma))
        return z

    monkeypatch.setattr(sim_runner, "model_azimuth", spy)
    spec = paper_specs(n_samples=3)["sim3"]
    log, m = run_one(spec, spec.controllers[1], 2, n_particles=80, duration_s=16.0)
    assert m["time_to_first_detection_s"] is not None
    assert len(calls) == sum(log.detected) >= 1
    for z, truth, normal, sigma in calls:
        assert -math.pi < z <= math.pi
        resid = (z - truth + math.pi) % (2 * math.pi) - math.pi
        assert resid == pytest.approx(sigma * normal, abs=1e-12)
        assert sigma == pytest.approx(math.radians(2.5))
    calls.clear()
    log_b, m_b = run_one(spec, spec.controllers[1], 2, n_particles=80, duration_s=16.0)
    assert m_b == m and log_b.u == log.u


def _log_from_path(path, target, u, dt=0.5):
    """A RunLog of positions after each step; the state before step k is the position after step
    k - 1 (the start for k = 0) with the heading of the segment that follows."""
    p = np.asarray(path, float)
    start = 2 * p[0] - p[1]
    before = np.vstack([start, p[:-1]])
    seg = p - before
    yaw = np.arctan2(seg[:, 1], seg[:, 0])
    n = len(p)
    return RunLog(
        time_s=[dt * (k + 1) for k in range(n)],
        uav_ne=p.tolist(),
        target_ne=[list(target)] * n,
        u=list(u),
        state_before=np.column_stack([before, yaw]).tolist(),
    )


def test_approach_metrics_straight_pursuit_against_curving_away():
    dt = 0.5
    north = np.arange(-240.0, 81.0, 10.0)  # straight at the target, then 80 m past it
    straight = _log_from_path(
        np.column_stack([north, np.zeros_like(north)]), (0.0, 0.0), [0.0] * len(north)
    )
    assert first_pass_index(straight) == int(np.argmin(np.abs(north)))
    m = approach_metrics(straight, dt)
    assert m["approach_turn_away_s"] == 0.0 and m["approach_swerve_deg"] == 0.0
    assert m["approach_lateral_max_m"] == pytest.approx(0.0, abs=1e-9)
    assert m["first_pass_miss_m"] == pytest.approx(0.0) and m["first_pass_time_s"] == pytest.approx(
        dt * (first_pass_index(straight) + 1)
    )
    # out to the east and back in: steps 1-3 turn right while the target is already left of the
    # heading (away), steps 6-8 turn left toward it
    east = [0.0, 5.0, 15.0, 30.0, 45.0, 55.0, 60.0, 58.0, 50.0, 38.0, 24.0, 10.0, 2.0, 0.0, -2.0]
    n = np.linspace(-240.0, 40.0, len(east))
    u = [0.0, 0.2, 0.2, 0.2, 0.0, 0.0, -0.2, -0.2, -0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    curve = _log_from_path(np.column_stack([n, east]), (0.0, 0.0), u)
    k1 = first_pass_index(curve)
    assert abs(n[k1]) < 25.0
    mc = approach_metrics(curve, dt)
    assert mc["approach_turn_away_s"] == pytest.approx(3 * dt)
    # 3 steps away at 0.2 rad/s (17.2 deg), 3 toward (17.2 deg): a complete swerve of 17.2 deg
    assert mc["approach_swerve_deg"] == pytest.approx(math.degrees(3 * dt * 0.2))
    # away without turning back is no swerve; away then half as much back is half
    u_half = [0.0, 0.2, 0.2, 0.2, 0.0, 0.0, -0.1, -0.1, -0.1] + [0.0] * 6
    half = approach_metrics(_log_from_path(np.column_stack([n, east]), (0.0, 0.0), u_half), dt)
    assert half["approach_swerve_deg"] == pytest.approx(math.degrees(3 * dt * 0.1))
    u_away = [0.0, 0.2, 0.2, 0.2] + [0.0] * 11
    away = approach_metrics(_log_from_path(np.column_stack([n, east]), (0.0, 0.0), u_away), dt)
    assert away["approach_swerve_deg"] == 0.0 and away["approach_turn_away_s"] == 3 * dt
    assert mc["approach_lateral_max_m"] > 50.0
    assert approach_metrics(RunLog(), dt) == dict.fromkeys(APPROACH_METRICS)
    # the pass ends when the aircraft is 50 m beyond its nearest: a second, nearer pass later
    # does not count
    back = _log_from_path(
        [[-100.0, 30.0], [-50.0, 30.0], [0.0, 30.0], [50.0, 30.0], [100.0, 30.0], [0.0, 5.0]],
        (0.0, 0.0),
        [0.0] * 6,
    )
    assert first_pass_index(back) == 2


def test_cli_sim4_writes_json_plot_and_run_directory(tmp_path, capsys):
    js, png, out = tmp_path / "r.json", tmp_path / "f.png", tmp_path / "run"
    rc = main(
        [
            "experiment",
            "sim4",
            "--seeds",
            "2",
            "--particles",
            "60",
            "--samples",
            "3",
            "--predictive-runs",
            "2",
            "--duration-s",
            "8",
            "--json",
            str(js),
            "--plot",
            str(png),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    res = json.loads(js.read_text())
    assert list(res["controllers"]) == ["rhc", "proportional", "greedy"]
    for c in res["controllers"].values():
        assert len(c["per_seed"]) == 2
        for key in (
            "time_avg_cost",
            "mean_entropy",
            "rms_position_error_m",
            "time_to_first_detection_s",
            "fraction_time_target_in_footprint",
        ):
            assert key in c
    p = res["paired"]
    assert (p["metric"], p["a"], p["b"]) == ("time_avg_cost", "rhc", "proportional")
    diffs = [
        a["time_avg_cost"] - b["time_avg_cost"]
        for a, b in zip(
            res["controllers"]["rhc"]["per_seed"],
            res["controllers"]["proportional"]["per_seed"],
            strict=True,
        )
    ]
    assert p["mean_diff"] == pytest.approx(np.mean(diffs))
    assert p["ci95"][0] <= p["mean_diff"] <= p["ci95"][1]
    # rhc against each baseline: the first pair is "paired" itself
    assert list(res["paired_vs"]) == ["proportional", "greedy"]
    assert res["paired_vs"]["proportional"] == p
    g = res["paired_vs"]["greedy"]
    assert (g["metric"], g["a"], g["b"]) == ("time_avg_cost", "rhc", "greedy")
    rhc_mean = np.mean([r["time_avg_cost"] for r in res["controllers"]["rhc"]["per_seed"]])
    greedy_costs = [r["time_avg_cost"] for r in res["controllers"]["greedy"]["per_seed"]]
    assert g["mean_diff"] == pytest.approx(rhc_mean - np.mean(greedy_costs))
    assert g["ratio_a_over_b"] == pytest.approx(rhc_mean / np.mean(greedy_costs))
    # calibration: pooled over both seeds' plans whose 6-step (greedy: 1-step) window fits in
    # the 8 steps; the proportional controller predicts nothing
    assert res["controllers"]["proportional"]["calibration"] is None
    for name, horizon in (("rhc", 6), ("greedy", 1)):
        cal = res["controllers"][name]["calibration"]
        assert cal["n_plans"] == 2 * (8 - horizon + 1)
        # the predictive samples: 2 independent runs of the chosen sequence x N_s = 3
        assert cal["n_samples"] == 6 and sum(cal["rank_histogram"]) == cal["n_plans"]
        assert 0.0 <= cal["coverage_90"] <= 1.0 and math.isfinite(cal["bias_nat"])
    assert png.stat().st_size > 1000 and (out / "sim4.png").exists()
    assert (tmp_path / "f_calibration.png").stat().st_size > 1000
    assert (out / "sim4_calibration.png").stat().st_size > 1000
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [1, 2] and "versions" in summary
    assert [c["name"] for c in summary["config"]["controllers"]] == list(res["controllers"])
    lines = (out / "steps.jsonl").read_text().splitlines()
    assert len(lines) == 3 * 2 * 8
    rec = json.loads(lines[0])
    assert rec["controller"] == "rhc" and len(rec["predicted_samples"]) == 6
    # independent runs of the chosen sequence estimate the search's expected cost, not repeat it
    assert rec["predicted_samples"][:3] != rec["predicted_samples"][3:]
    assert abs(np.mean(rec["predicted_samples"]) - rec["predicted_cost"]) < 1.0
    printed = json.loads(capsys.readouterr().out)
    assert printed["paired"]["metric"] == "time_avg_cost"
    assert printed["controllers"]["rhc"]["calibration"] == res["controllers"]["rhc"]["calibration"]
    assert printed["paired_vs"] == res["paired_vs"]


def test_cli_sim3_sensor_option_and_approach_json(tmp_path):
    js, out = tmp_path / "r.json", tmp_path / "run"
    argv = ["experiment", "sim3", "--seeds", "2", "--particles", "40", "--samples", "2"]
    argv += ["--duration-s", "2", "--sensor", "bearing2", "--json", str(js), "--out", str(out)]
    assert main(argv) == 0
    res = json.loads(js.read_text())
    assert set(res["paired_approach"]) == set(APPROACH_METRICS)
    assert res["paired_vs"] == {"short": res["paired"]}
    # 4 steps of 0.5 s: long (T = 4) one realised plan per seed, short (T = 1) four
    assert res["controllers"]["long"]["calibration"]["n_plans"] == 2
    assert res["controllers"]["short"]["calibration"]["n_plans"] == 8
    for c in res["controllers"].values():
        assert all(k in c for k in APPROACH_METRICS)
        assert all(k in r for r in c["per_seed"] for k in APPROACH_METRICS)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["measurement"] == "bearing2"
    r = subprocess.run(
        [sys.executable, "-m", "companion", "experiment", "sim4", "--sensor", "azimuth"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "--sensor" in r.stderr  # sim2/sim4 keep the two-angle sensor


@pytest.mark.parametrize(
    ("experiment", "argv", "needle"),
    [
        ("sim3", ["--seeds", "0"], "--seeds"),
        ("sim3", ["--particles", "3"], "--particles"),
        ("sim3", ["--samples", "1"], "--samples"),
        ("sim3", ["--duration-s", "-1"], "--duration-s"),
        ("sim3-passes", ["--offsets-m", "0,x"], "--offsets-m"),
        ("sim3-passes", ["--offsets-m", "0,0"], "--offsets-m"),
        ("sim3-passes", ["--offsets-m", "5"], "--offsets-m"),
        ("sim3-passes", ["--prior-m", "10"], "--prior-m"),
        ("sim3-passes", ["--prior-m", "10,-1"], "--prior-m"),
        ("sim3-passes", ["--hfov-deg", "0"], "--hfov-deg"),
        ("sim3-passes", ["--seeds", "1"], "--seeds"),
        ("sim3", ["--camera", "tilted"], "--camera"),
        ("sim4", ["--camera", "gimbals"], "--camera"),
        ("sim3-passes", ["--camera", "pan"], "--camera"),
        ("sim4", ["--pointing", "planned"], "--pointing"),
        ("sim3", ["--camera", "gimbal", "--pointing", "nowhere"], "--pointing"),
        ("compare", ["/nonexistent/a.json", "/nonexistent/b.json"], "a.json"),
    ],
)
def test_cli_errors_are_one_line_exit_2(experiment, argv, needle):
    r = subprocess.run(
        [sys.executable, "-m", "companion", "experiment", experiment, *argv],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert needle in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_sim4_full_fidelity_runs_jsbsim_rendered_classifier(tmp_path):
    spec = paper_specs(n_samples=2)["sim4"]
    log, m = run_one(spec, spec.controllers[1], 1, n_particles=50, fidelity="full", duration_s=3.0)
    assert len(log.time_s) == 3
    assert all(np.isfinite(log.entropy))
    assert m["fraction_time_target_in_footprint"] is not None


def test_full_fidelity_azimuth_is_the_classified_blob_ground_azimuth():
    """fidelity="full" with the azimuth sensor: the best blob's centroid ray meets the ground and
    its azimuth from the aircraft is the observation (the rendered camera, bearing-only)."""
    from types import SimpleNamespace

    from camera.classify import Detection
    from camera.geometry import CameraModel, Pose

    cam = CameraModel(640, 480, hfov_rad=math.radians(24.0))
    pose = Pose(np.array([-20.0, 5.0, -150.0]), 0.1, 0.0, 0.3)
    target = np.array([[-8.0, 12.0]])
    px, visible = cam.project(pose, target)
    assert visible[0]
    other_px, _ = cam.project(pose, np.array([[-25.0, -5.0]]))
    dets = [
        Detection(other_px[0], 30, 0.4, np.zeros(2)),
        Detection(px[0], 50, 0.9, np.zeros(2)),  # the best score
    ]
    det = object.__new__(sim_runner.FullFidelityDetector)
    det.classifier = SimpleNamespace(detect=lambda image, camera, rng: dets)
    det.camera = cam
    det.measurement = "azimuth"
    z = det(SimpleNamespace(image=None, pose=pose))
    want = math.atan2(12.0 - 5.0, -8.0 - (-20.0))
    assert z.shape == (1,) and z[0] == pytest.approx(want, abs=1e-9)
    det.measurement = "bearing2"
    assert np.array_equal(det(SimpleNamespace(image=None, pose=pose)), np.zeros(2))
    det.classifier = SimpleNamespace(detect=lambda image, camera, rng: [])
    det.measurement = "azimuth"
    assert det(SimpleNamespace(image=None, pose=pose)) is None


def test_sim4_full_fidelity_filters_every_frame_and_plans_with_k_looks(monkeypatch):
    """--fidelity full: the filter takes every rendered frame (the camera's 10 Hz, as `companion
    run` does) and the RHC plans with K = 10 looks per 1 s step; the paper fidelity keeps one."""
    from companion.experiments import sim_runner

    calls, configs = [], []
    real_call = sim_runner.FullFidelityDetector.__call__
    real_planner = sim_runner.RecedingHorizonPlanner

    def counting(self, frame):
        calls.append(frame.time_s)
        return real_call(self, frame)

    class Recording(real_planner):
        def __init__(self, platform, motion, sensor, config=None):
            configs.append(config)
            super().__init__(platform, motion, sensor, config)

    monkeypatch.setattr(sim_runner.FullFidelityDetector, "__call__", counting)
    monkeypatch.setattr(sim_runner, "RecedingHorizonPlanner", Recording)
    spec = paper_specs(n_samples=2)["sim4"]
    log, _ = run_one(spec, spec.controllers[0], 1, n_particles=50, fidelity="full", duration_s=2.0)
    assert len(log.time_s) == 2
    assert len(calls) == 20 and np.allclose(np.diff(calls), 0.1)
    assert configs[0].frames_per_step == 10
    configs.clear()
    run_one(spec, spec.controllers[0], 1, n_particles=50, duration_s=2.0)
    assert configs[0].frames_per_step == 1
