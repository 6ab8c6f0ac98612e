"""`companion campaign`: grid file validation, the results file, local vs Dask, kill and resume."""

import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main
from companion.experiments.campaign.grid import campaign_from_dict, load_campaign
from companion.experiments.campaign.report import aggregate, markdown_table, mean_interval
from companion.experiments.campaign.runner import (
    Progress,
    ResultWriter,
    read_results,
    run_campaign,
)
from companion.experiments.stats import METRICS
from infotrack.bundled import CAMPAIGNS_DIR

ROOT = Path(__file__).resolve().parents[2]

# 40 tiny runs: 3 horizons x 10 seeds of the RHC + 10 of proportional control, 4 s of sim each
TINY = """
name = "tiny"
seeds = {seeds}
first_seed = {first_seed}

[grid]
scenarios = ["sim4"]
controllers = ["rhc", "proportional"]
horizon_steps = {horizons}
particles = [20]

[scenarios.sim4]
duration_s = {duration}
cost_horizon_steps = 2

[controllers.rhc]
kind = "rhc"
n_u = 3
n_c = 1
n_samples = 2

[controllers.proportional]
kind = "proportional"
"""


def tiny(tmp_path: Path, seeds=10, first_seed=1, horizons=(1, 2, 3), duration=4.0) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(
        TINY.format(seeds=seeds, first_seed=first_seed, horizons=list(horizons), duration=duration)
    )
    return p


def lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()]


def by_id(recs: list[dict]) -> dict[str, dict]:
    return {r["id"]: r for r in recs}


def result_part(rec: dict) -> dict:
    """Everything a run produced except its wall and CPU time."""
    return {k: v for k, v in rec.items() if k not in ("wall_s", "cpu_s")}


# ---------------------------------------------------------------------------------------------
# the campaign file


def test_grid_expansion_and_ids(tmp_path):
    c = load_campaign(tiny(tmp_path))
    assert len(c.runs) == 40
    cells = {r.cell for r in c.runs}
    # proportional has no planning horizon: one cell, not one per horizon
    assert ("sim4", "proportional", None, 20) in cells and len(cells) == 4
    assert len({r.id for r in c.runs}) == 40
    rhc = [r for r in c.runs if r.controller == "rhc"]
    assert {r.experiment.controllers[0].rhc.horizon_steps for r in rhc} == {1, 2, 3}
    # dt of the planner defaults to the scenario's control period (sim4: 1 s)
    assert {r.experiment.controllers[0].rhc.dt_s for r in rhc} == {1.0}
    assert {r.experiment.cost_horizon_steps for r in c.runs} == {2}


def test_ids_change_only_for_the_runs_whose_definition_changed(tmp_path):
    import tomllib

    raw = tomllib.loads(tiny(tmp_path).read_text())
    a = campaign_from_dict(raw, tmp_path / "a.toml")
    raw["controllers"]["rhc"]["n_samples"] = 3
    raw["seeds"] = 12
    b = campaign_from_dict(raw, tmp_path / "b.toml")
    ids_a = {r.id: r for r in a.runs}
    same = [r for r in b.runs if r.id in ids_a]
    assert same and all(r.controller == "proportional" and r.seed <= 10 for r in same)
    assert len(same) == 10


def test_bundled_campaigns_validate():
    for path in sorted(CAMPAIGNS_DIR.glob("*.toml")):
        c = load_campaign(path)
        assert c.runs
    h = load_campaign("horizon")  # a bundled name
    horizons = {r.horizon_steps for r in h.runs if r.controller == "rhc"}
    assert len(horizons) >= 4 and {r.particles for r in h.runs} == {500}


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (("seeds = 10", "seeds = 0"), "key 'seeds': must be >= 1"),
        (("horizon_steps = [1, 2, 3]", "horizon_steps = [1, 0]"), "grid.horizon_steps[1]"),
        (("horizon_steps = [1, 2, 3]", "horizon_steps = [2, 2]"), "grid.horizon_steps"),
        (("n_u = 3", "n_u = 3\nbogus = 1"), "unknown key 'controllers.rhc.bogus'"),
        (('kind = "proportional"', 'kind = "proportional"\nn_u = 3'), "controllers.proportional"),
        (('kind = "rhc"', 'kind = "pid"'), "controllers.rhc.kind"),
        (('scenarios = ["sim4"]', 'scenarios = ["elsewhere"]'), "grid.scenarios"),
        (("particles = [20]", "particles = [5]"), "grid.particles[0]"),
        (('controllers = ["rhc", "proportional"]', 'controllers = ["rhc"]'), "controllers."),
        (("[scenarios.sim4]", '[scenarios.sim4]\nscenario = "no-such"'), "scenarios.sim4.scenario"),
    ],
)
def test_config_errors_are_one_line_naming_file_and_key(tmp_path, capsys, edit, needle):
    p = tiny(tmp_path)
    text = p.read_text()
    assert edit[0] in text
    p.write_text(text.replace(edit[0], edit[1], 1))
    rc = main(["campaign", str(p), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and str(p) in err and needle in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler: needs --executor dask"),
        (["--executor", "dask", "--scheduler", "127.0.0.1"], "expected tcp://HOST:PORT"),
        (["--workers", "0"], "--workers: must be >= 1"),
    ],
)
def test_flag_errors(tmp_path, capsys, flags, needle):
    rc = main(["campaign", str(tiny(tmp_path)), "--out", str(tmp_path / "o"), *flags])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and needle in err, err


def test_missing_campaign_file(tmp_path, capsys):
    assert main(["campaign", str(tmp_path / "none.toml")]) == 2
    assert "none.toml: file not found" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# the results file


def test_truncated_last_line_is_cut_and_appends_stay_whole(tmp_path):
    path = tmp_path / "results.jsonl"
    w = ResultWriter(path)
    w.append({"id": "a", "x": 1.5})
    w.append({"id": "b", "x": [1, 2]})
    w.close()
    with path.open("ab") as fh:
        fh.write(b'{"id":"c","x":')  # killed in the middle of a line
    done = read_results(path)
    assert set(done) == {"a", "b"} and done["b"]["x"] == [1, 2]
    assert path.read_bytes().endswith(b"\n")
    w = ResultWriter(path)
    w.append({"id": "c", "x": 3})
    w.close()
    assert [r["id"] for r in lines(path)] == ["a", "b", "c"]


def test_a_corrupt_complete_line_is_a_user_error(tmp_path, capsys):
    path = tmp_path / "results.jsonl"
    path.write_text('{"id": "a"}\nnot json\n')
    from infotrack.config import UserError

    with pytest.raises(UserError, match=r"results.jsonl:2: not a campaign result line"):
        read_results(path)


# ---------------------------------------------------------------------------------------------
# aggregate


def test_mean_interval_and_aggregate_table():
    v = [3.0, 4.0, 5.0, 6.0]
    mean, lo, hi = mean_interval(v)
    half = 3.182446305284263 * np.std(v, ddof=1) / 2.0  # t(0.975, 3) s / sqrt(4)
    assert (mean, lo, hi) == pytest.approx((4.5, 4.5 - half, 4.5 + half))
    assert math.isnan(mean_interval([1.0])[1])

    def rec(ctrl, h, seed, cost, first):
        m = dict.fromkeys(
            ("mean_entropy", "rms_position_error_m", "fraction_time_target_in_footprint"), 1.0
        )
        m.update(time_avg_cost=cost, time_to_first_detection_s=first)
        return {
            "scenario": "s",
            "controller": ctrl,
            "horizon_steps": h,
            "particles": 50,
            "seed": seed,
            "metrics": m,
        }

    recs = [
        rec("rhc", 2, s, c, None if s == 1 else 4.0) for s, c in zip((1, 2, 3, 4), v, strict=True)
    ]
    recs += [rec("p", None, 1, 7.0, 2.0)]
    rows = aggregate(recs)
    assert len(rows) == 2
    r = rows[0]
    assert r["runs"] == 4 and r["time_avg_cost_mean"] == pytest.approx(4.5)
    assert r["time_avg_cost_ci95_lo"] == pytest.approx(lo)
    assert r["time_to_first_detection_s_n"] == 3  # seeds without a detection are left out
    md = markdown_table(rows)
    assert f"4.5 [{lo:.3g}, {hi:.3g}]" in md and "(n=3)" in md
    assert "| s | p | - | 50 | 1 | 7 |" in md


def test_progress_bar_only_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        bar = Progress(10, 6, stream)
        bar.update(True)
        bar.update(False)
        bar.close()
    assert "2/4 runs (6 already done, 1 failed" in tty.getvalue()
    assert pipe.getvalue() == ""


# ---------------------------------------------------------------------------------------------
# executors: local pool against a Dask LocalCluster on 127.0.0.1


@pytest.mark.slow
def test_local_and_dask_give_identical_runs(tmp_path, capsys):
    from distributed import LocalCluster

    campaign = load_campaign(tiny(tmp_path, duration=7.0))
    assert len(campaign.runs) == 40
    local = run_campaign(campaign, tmp_path / "local", kind="local", workers=2)
    assert local.ran == 40 and not local.failed
    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        host="127.0.0.1",
        dashboard_address=None,
        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
    ) as cluster:
        addr = cluster.scheduler_address
        assert addr.startswith("tcp://127.0.0.1:")
        dask_flags = ["--executor", "dask", "--scheduler", addr]
        rc = main(["campaign", str(campaign.path), *dask_flags, "--out", str(tmp_path / "dask")])
    assert rc == 0
    a = by_id(lines(tmp_path / "local" / "results.jsonl"))
    b = by_id(lines(tmp_path / "dask" / "results.jsonl"))
    assert set(a) == set(b) == {r.id for r in campaign.runs}
    for rid in a:
        assert result_part(a[rid]) == result_part(b[rid])
    # the runs differ from each other (the comparison is not trivially equal)
    assert len({json.dumps(r["metrics"], sort_keys=True) for r in a.values()}) >= 10
    assert any(r["metrics"]["time_to_first_detection_s"] is not None for r in a.values())
    out = capsys.readouterr().out
    assert "40/40 runs finished (40 now, 0 already done, 0 failed)" in out
    for name in ("aggregate.csv", "aggregate.md", "cost_vs_horizon.png", "summary.json"):
        assert (tmp_path / "dask" / name).stat().st_size > 0
    summary = json.loads((tmp_path / "dask" / "summary.json").read_text())
    assert summary["finished"] == 40 and len(summary["aggregate"]) == 4
    csv_rows = (tmp_path / "dask" / "aggregate.csv").read_text().splitlines()
    assert len(csv_rows) == 5 and csv_rows[0].startswith("scenario,controller,horizon_steps")


def test_dask_local_cluster_executor(tmp_path):
    """--executor dask without --scheduler: a LocalCluster of its own, the same results."""
    campaign = load_campaign(tiny(tmp_path, seeds=2, horizons=(2,)))
    local = run_campaign(campaign, tmp_path / "l", kind="local", workers=1)
    dask = run_campaign(campaign, tmp_path / "d", kind="dask", workers=1)
    assert [result_part(r) for r in local.records] == [result_part(r) for r in dask.records]
    assert len(dask.records) == 4


# ---------------------------------------------------------------------------------------------
# killed halfway and rerun


@pytest.mark.slow
def test_killed_campaign_resumes_without_loss_or_repeat(tmp_path):
    path = tiny(tmp_path, seeds=8, horizons=(2, 3), duration=5.0)  # 24 runs
    out = tmp_path / "out"
    results = out / "results.jsonl"
    cmd = [sys.executable, "-m", "companion", "campaign", str(path), "--workers", "1"]
    cmd += ["--out", str(out)]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the pool's workers die with it
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if results.exists() and results.read_bytes().count(b"\n") >= 4:
                break
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, "the campaign finished before it was killed"
    before = results.read_bytes()
    complete = before[: before.rfind(b"\n") + 1]
    n_before = complete.count(b"\n")
    assert 4 <= n_before < 24

    rc = main(["campaign", str(path), "--workers", "2", "--out", str(out)])
    assert rc == 0
    after = results.read_bytes()
    assert after.startswith(complete)  # nothing finished was lost or rewritten
    recs = lines(results)
    ids = [r["id"] for r in recs]
    assert len(ids) == len(set(ids)) == 24  # nothing repeated, nothing missing
    assert set(ids) == {r.id for r in load_campaign(path).runs}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["skipped"] == n_before and summary["ran_now"] == 24 - n_before

    # a third run has nothing left to do and changes nothing
    assert main(["campaign", str(path), "--out", str(out)]) == 0
    assert results.read_bytes() == after


def test_paired_difference_against_the_reference_controller():
    def rec(ctrl, h, seed, cost):
        return {
            "scenario": "s",
            "controller": ctrl,
            "horizon_steps": h,
            "particles": 50,
            "seed": seed,
            "metrics": dict.fromkeys(METRICS, 1.0) | {"time_avg_cost": cost},
        }

    ref = {1: 10.0, 2: 20.0, 3: 30.0, 4: 40.0}
    rhc = {1: 9.0, 2: 18.5, 3: 28.0, 5: 99.0}  # seed 4 missing, seed 5 has no reference run
    recs = [rec("p", None, k, v) for k, v in ref.items()]
    recs += [rec("rhc", 3, k, v) for k, v in rhc.items()]
    rows = {r["controller"]: r for r in aggregate(recs, "time_avg_cost", "p")}
    d = [-1.0, -1.5, -2.0]  # seeds 1-3 only
    half = 4.302652729911275 * np.std(d, ddof=1) / math.sqrt(3)  # t(0.975, 2)
    r = rows["rhc"]
    assert r["diff_n"] == 3 and r["diff_mean"] == pytest.approx(-1.5)
    assert (r["diff_ci95_lo"], r["diff_ci95_hi"]) == pytest.approx((-1.5 - half, -1.5 + half))
    assert rows["p"]["diff_n"] == 0 and math.isnan(rows["p"]["diff_mean"])
    md = markdown_table(list(rows.values()), "time_avg_cost", "p")
    assert "time_avg_cost - p (paired)" in md and f"-1.5 [{-1.5 - half:.3g}," in md
    assert "diff_n" not in aggregate(recs)[0]  # no reference, no paired columns


@pytest.mark.parametrize("kind", ["local", "dask"])
def test_workers_run_blas_single_threaded(monkeypatch, kind):
    from companion.experiments.campaign.executors import BLAS_ENV, open_executor

    for name in BLAS_ENV:
        monkeypatch.setenv(name, "4")
    with open_executor(kind, 1) as ex:
        seen = [ex.submit(os.getenv, name).result(timeout=60) for name in BLAS_ENV]
    assert seen == ["1"] * len(BLAS_ENV)
    assert os.environ["OPENBLAS_NUM_THREADS"] == "4"  # the caller's own setting is left alone


def test_a_second_campaign_on_the_same_directory_is_refused(tmp_path):
    from infotrack.config import UserError

    path = tmp_path / "results.jsonl"
    first = ResultWriter(path)
    try:
        with pytest.raises(UserError, match="another campaign is writing it"):
            ResultWriter(path)
    finally:
        first.close()
    ResultWriter(path).close()  # free again once the first has finished
