"""`companion experiment sim2|sim3|sim4`: metrics, paired statistics, outputs, errors."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from companion.app.sim_experiments import (
    RunLog,
    paired_difference,
    paper_specs,
    realised_costs,
    run_metrics,
    run_one,
)
from companion.cli import main


def test_realised_cost_is_sum_of_next_t_entropies():
    h = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert np.allclose(realised_costs(h, 2), [2 + 3, 3 + 4, 4 + 5][:3])
    assert len(realised_costs(h, 5)) == 0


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
    assert set(res["controllers"]) == {"rhc", "proportional"}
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
    assert png.stat().st_size > 1000 and (out / "sim4.png").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [1, 2] and "versions" in summary
    lines = (out / "steps.jsonl").read_text().splitlines()
    assert len(lines) == 2 * 2 * 8
    assert json.loads(capsys.readouterr().out)["paired"]["metric"] == "time_avg_cost"


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--seeds", "0"], "--seeds"),
        (["--particles", "3"], "--particles"),
        (["--samples", "1"], "--samples"),
        (["--duration-s", "-1"], "--duration-s"),
    ],
)
def test_cli_errors_are_one_line_exit_2(argv, needle):
    r = subprocess.run(
        [sys.executable, "-m", "companion", "experiment", "sim3", *argv],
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
