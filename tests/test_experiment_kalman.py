"""`companion experiment kalman` (Simulation 1): JSON shape, outputs, Table 1, flag errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from companion.cli import main
from companion.experiments.kalman import (
    KalmanConfig,
    kf_entropies,
    kf_steady_entropy,
    run_kalman,
)

KEYS = {
    "estimator",
    "dim",
    "trials",
    "steps",
    "kf_steady_entropy",
    "rms",
    "bias",
    "ms_per_estimate",
}


def test_kalman_filter_reference() -> None:
    cfg = KalmanConfig()
    h = kf_entropies(cfg)
    assert kf_steady_entropy(cfg) == pytest.approx(1.30, abs=0.005)  # as the paper says
    assert h[-1] == pytest.approx(kf_steady_entropy(cfg), abs=1e-12)
    assert h[0] > h[-1]  # the transient starts from the wide prior
    two = KalmanConfig(dim=2)
    assert kf_steady_entropy(two) == pytest.approx(2 * kf_steady_entropy(cfg))


def test_cli_writes_json_plot_and_run_directory(tmp_path: Path, capsys) -> None:
    j, png, out = tmp_path / "t1.json", tmp_path / "p" / "t1.png", tmp_path / "run"
    argv = ["experiment", "kalman", "--particles", "60", "120", "--trials", "2", "--steps", "15"]
    rc = main([*argv, "--json", str(j), "--plot", str(png), "--out", str(out)])
    assert rc == 0
    res = json.loads(j.read_text())
    assert set(res) == KEYS
    assert res["estimator"] == "quadrature" and res["dim"] == 1
    assert res["trials"] == 2 and res["steps"] == 15
    for key in ("rms", "bias", "ms_per_estimate"):
        assert set(res[key]) == {"60", "120"} and all(math.isfinite(v) for v in res[key].values())
    assert json.loads(capsys.readouterr().out) == res
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 1 and summary["config"]["particles"] == [60, 120]
    assert {"infotrack", "numpy", "scipy", "python"} <= set(summary["versions"])
    lines = (out / "steps.jsonl").read_text().splitlines()
    assert len(lines) == 2 * 2 * 15
    assert (out / "kalman.png").exists() and json.loads((out / "kalman.json").read_text()) == res


def test_default_estimator_beats_table1_at_250() -> None:
    """Reduced form of the acceptance run (5 trials instead of 20): below the paper's 0.0557."""
    res = run_kalman(KalmanConfig(particles=(250,), trials=5))["result"]
    assert res["rms"]["250"] < 0.0557
    assert abs(res["bias"]["250"]) < res["rms"]["250"]


@pytest.mark.parametrize("estimator", ["piecewise-linear", "boers", "kde"])
def test_every_estimator_runs_in_2d(estimator: str) -> None:
    res = run_kalman(KalmanConfig(particles=(100,), trials=1, steps=8, estimator=estimator, dim=2))
    r = res["result"]
    assert r["dim"] == 2 and math.isfinite(r["rms"]["100"])
    assert r["kf_steady_entropy"] == pytest.approx(2.604, abs=0.01)


def test_same_seed_same_result_other_seed_differs() -> None:
    cfg = KalmanConfig(particles=(80,), trials=2, steps=10)
    a = run_kalman(cfg)["result"]["rms"]
    b = run_kalman(cfg)["result"]["rms"]
    c = run_kalman(KalmanConfig(particles=(80,), trials=2, steps=10, seed=2))["result"]["rms"]
    assert a == b and a != c


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--dim", "3"], "--dim"),
        (["--estimator", "nope"], "--estimator"),
        (["--particles", "1"], "--particles"),
        (["--trials", "0"], "--trials"),
        (["--motion-var", "-1"], "--motion-var"),
        (["--steps", "x"], "--steps"),
        (["--json", "/proc/no/such/dir/t.json", "--steps", "1", "--particles", "10"], "--json"),
    ],
)
def test_bad_flags_are_one_line_exit_2(flags: list[str], needle: str, capsys) -> None:
    try:
        rc = main(["experiment", "kalman", "--trials", "1", *flags])
    except SystemExit as exc:  # argparse type errors exit from the parser itself
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err
