"""`companion campaign smoke` with one worker process killed (SIGKILL, by PID) mid-run: the
campaign finishes, the lost runs are run again, and every result line equals the undisturbed
campaign's (everything but wall and CPU time). And the retry's bound: a run that kills its worker
every time is given up after three deaths in a row with nothing finished in between."""

import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import Executor, Future
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import pytest

from companion.experiments.campaign.grid import load_campaign
from companion.experiments.campaign.runner import run_campaign
from infotrack.bundled import CAMPAIGNS_DIR

ROOT = Path(__file__).resolve().parents[2]
SMOKE = CAMPAIGNS_DIR / "smoke.toml"


def result_part(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k not in ("wall_s", "cpu_s")}


def results_by_id(path: Path) -> dict[str, dict]:
    recs = [json.loads(x) for x in path.read_text().splitlines()]
    assert len(recs) == len({r["id"] for r in recs}), "a run was written twice"
    return {r["id"]: result_part(r) for r in recs}


def worker_pids(parent: int) -> list[int]:
    """The spawned worker processes (multiprocessing's ``spawn_main``) whose parent is
    ``parent``: a local pool's workers, or a Dask LocalCluster's (its nannies live in the
    campaign process)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent and b"spawn_main" in cmdline:
            pids.append(int(entry.name))
    return pids


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory) -> dict[str, dict]:
    out = tmp_path_factory.mktemp("calm")
    outcome = run_campaign(load_campaign(SMOKE), out, kind="local", workers=2)
    assert outcome.ran == 40 and not outcome.failed and outcome.pool_restarts == 0
    return results_by_id(out / "results.jsonl")


@pytest.mark.slow
@pytest.mark.parametrize("executor", ["local", "dask"])
def test_a_worker_killed_mid_run_changes_no_result(tmp_path, undisturbed, executor):
    out = tmp_path / "killed"
    results = out / "results.jsonl"
    cmd = [sys.executable, "-m", "companion", "campaign", "smoke", "--workers", "2"]
    cmd += ["--executor", executor, "--out", str(out)]
    log = (tmp_path / "campaign.log").open("w")
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT
    )
    victim, lines_at_kill = None, None
    try:
        deadline = time.monotonic() + 180
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            n = results.read_bytes().count(b"\n") if results.exists() else 0
            workers = worker_pids(proc.pid)
            if n >= 3 and workers:
                victim, lines_at_kill = workers[0], n
                os.kill(victim, signal.SIGKILL)
            time.sleep(0.02)
        rc = proc.wait(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        log.close()
    text = (tmp_path / "campaign.log").read_text()
    assert victim is not None, f"no worker to kill before the campaign ended:\n{text}"
    assert lines_at_kill < 40, "the campaign had finished every run before the kill"
    assert not alive(victim)
    assert rc == 0, text
    assert "40/40 runs finished" in text and "0 failed" in text
    killed = results_by_id(results)
    assert set(killed) == set(undisturbed) == {r.id for r in load_campaign(SMOKE).runs}
    assert killed == undisturbed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] == 40 and summary["failed"] == []
    if executor == "local":  # the pool broke and its lost runs went to a new one
        assert summary["pool_restarts"] == 1
        assert "its unfinished runs were run again on a new pool" in text


class DyingPool(Executor):
    """A pool whose worker dies whenever it takes ``poison`` (a run that kills its process every
    time): that run and every one handed over after it fail with BrokenProcessPool, as a
    ProcessPoolExecutor's futures do; the runs before it finish with a small record."""

    def __init__(self, poison: str) -> None:
        self.poison, self.broken = poison, False

    def submit(self, fn, run):
        fut: Future = Future()
        self.broken |= run.id == self.poison
        if self.broken:
            fut.set_exception(BrokenProcessPool("A child process terminated abruptly"))
        else:
            fut.set_result({"id": run.id, "metrics": {}})
        return fut


def test_a_run_that_kills_every_worker_is_given_up_after_three_deaths(tmp_path, monkeypatch):
    import contextlib

    from companion.experiments.campaign import runner

    campaign = load_campaign(SMOKE)
    order = sorted(campaign.runs, key=lambda r: -r.work())
    poison = order[10].id
    pools: list[DyingPool] = []

    @contextlib.contextmanager
    def open_dying(kind, workers, scheduler=None):
        pools.append(DyingPool(poison))
        yield pools[-1]

    monkeypatch.setattr(runner, "open_executor", open_dying)
    outcome = run_campaign(campaign, tmp_path, kind="local", workers=2)
    # pool 1: 10 runs finish, the poison breaks it; pools 2-4 finish nothing: given up after 3
    assert len(pools) == 4 and outcome.pool_restarts == 3
    assert len(outcome.records) == 10
    assert {i for i, _ in outcome.failed} == {r.id for r in order[10:]}
    assert all("worker process died 3 times in a row" in e for _, e in outcome.failed)
    assert outcome.ran == 10
