"""`companion experiment sim3-passes`: straight reference passes in Simulation 3's model (its
flag errors are tested with the other experiments' in test_experiments_sim.py)."""

import json

import numpy as np
import pytest

from companion.cli import main
from companion.experiments.passes import PassStudy, run_passes


@pytest.fixture(scope="module")
def near_and_far():
    """Over the target and 100 m beside it (beyond the 24 deg footprint's ~32 m reach)."""
    study = PassStudy(offsets_m=(0.0, 100.0), duration_s=18.0, n_particles=150)
    return run_passes(study, [1, 2, 3])


def test_passes_fly_wings_level_on_their_offset_line(near_and_far):
    _, logs = near_and_far
    for key, runs in logs.items():
        for log in runs:
            assert np.all(np.asarray(log.u) == 0.0)
            p = np.asarray(log.uav_ne)
            np.testing.assert_allclose(p[:, 1], float(key), atol=0.5)
            assert np.all(np.diff(p[:, 0]) > 0)  # heading north, past the target's start
            assert p[0, 0] < -50.0 < 50.0 < p[-1, 0]


def test_pass_beyond_the_footprint_sees_nothing_and_ends_less_certain(near_and_far):
    result, _ = near_and_far
    over, beside = result["passes"]["0"], result["passes"]["100"]
    assert all(r["detections"] > 0 for r in over["per_seed"])
    assert all(r["detections"] == 0 for r in beside["per_seed"])
    # only the footprint's "saw nothing" updates: the random walk spreads the cloud unchecked
    diff = result["paired_vs_reference"]["100"]
    assert diff["ci95"][0] > 0.0
    assert result["best_offset_m"] == 0.0
    assert [r["seed"] for r in beside["per_seed"]] == [1, 2, 3]


def test_paired_runs_share_the_target_and_prior(near_and_far):
    """The offsets are paired: the same seed gives the same target walk whatever the pass."""
    _, logs = near_and_far
    for a, b in zip(logs["0"], logs["100"], strict=True):
        np.testing.assert_array_equal(np.asarray(a.target_ne), np.asarray(b.target_ne))


def test_cli_writes_json_plot_and_summary(tmp_path, capsys):
    js, png, out = tmp_path / "p.json", tmp_path / "p.png", tmp_path / "run"
    argv = ["experiment", "sim3-passes", "--seeds", "2", "--particles", "40"]
    argv += ["--offsets-m", "0,50", "--duration-s", "4", "--hfov-deg", "60"]
    argv += ["--prior-m", "30,5", "--json", str(js), "--plot", str(png), "--out", str(out)]
    assert main(argv) == 0
    res = json.loads(js.read_text())
    assert set(res["passes"]) == {"0", "50"} and set(res["paired_vs_reference"]) == {"50"}
    assert len(res["passes"]["50"]["per_seed"]) == 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["hfov_deg"] == 60.0
    assert summary["config"]["prior_half_extent_m"] == [30.0, 5.0]
    assert summary["seeds"] == [1, 2] and "versions" in summary
    assert png.stat().st_size > 0 and (out / "sim3-passes.png").stat().st_size > 0
    printed = json.loads(capsys.readouterr().out)
    assert "per_seed" not in printed["passes"]["0"]
