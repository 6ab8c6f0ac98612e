"""The planner process of `companion run`: same plans as in process, skips while busy, counts a
failure and keeps serving, stops by its own PID."""

import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from companion.live.planner_worker import PlanController, PlannerWorker, PlanRequest
from companion.pipeline.builders import build_motion, build_sensor
from companion.pipeline.config import load_companion_config
from companion.planning.platform import PlatformState

ROOT = Path(__file__).resolve().parents[1]
CFG = load_companion_config(ROOT / "configs" / "scenarios" / "demo.toml")
STATE = PlatformState(-50.0, 100.0, 0.3, 16.0, 150.0)


def _request(t: float, state: PlatformState = STATE) -> PlanRequest:
    rng = np.random.default_rng(5)
    pos = rng.normal([0.0, 150.0], 20.0, (300, 2))
    return PlanRequest(t, state, pos, np.zeros(300))


def _wait(worker: PlannerWorker, n: int, timeout_s: float = 120.0) -> list:
    got: list = []
    deadline = time.monotonic() + timeout_s
    while len(got) + worker.failures < n:
        assert time.monotonic() < deadline, "the planner process never answered"
        got.extend(worker.poll())
        time.sleep(0.01)
    return got


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie still answers kill(0); it has exited when /proc says so
    stat = Path(f"/proc/{pid}/stat")
    return not stat.exists() or stat.read_text().split()[2] == "Z"


def test_planner_process_plans_as_in_process_and_stops_by_pid():
    # no deadline within reach: a plan cut short by a busy machine would differ (anytime)
    cfg = dataclasses.replace(CFG, planner={**CFG.planner, "deadline_ms": 600000.0})
    motion, sensor = build_motion(cfg), build_sensor(cfg)
    reference = PlanController(cfg, motion, sensor, np.random.default_rng(9))
    expected = [reference(_request(1.0)), reference(_request(2.0))]
    worker = PlannerWorker(cfg, motion, sensor, np.random.default_rng(9))
    pid = worker.pid
    try:
        assert worker.submit(_request(1.0))
        assert not worker.submit(_request(1.5))  # still planning the first: skipped
        first = _wait(worker, 1)
        assert worker.submit(_request(2.0))
        second = _wait(worker, 1)
    finally:
        worker.close()
    for got, want in zip(first + second, expected, strict=True):
        assert got.time_s == want.time_s
        np.testing.assert_array_equal(got.sequence, want.sequence)
        assert got.summary["cost_mean"] == want.summary["cost_mean"]
    assert worker.failures == 0
    deadline = time.monotonic() + 5.0
    while not _gone(pid):
        assert time.monotonic() < deadline, "planner process still running after close()"
        time.sleep(0.05)


def test_a_failed_plan_is_counted_and_the_next_one_served():
    worker = PlannerWorker(CFG, build_motion(CFG), build_sensor(CFG), np.random.default_rng(1))
    try:
        bad = PlanRequest(1.0, STATE, np.zeros((3, 2)), np.zeros(5))  # mismatched weights
        assert worker.submit(bad)
        assert _wait(worker, 1) == [] and worker.failures == 1
        assert worker.submit(_request(2.0))
        (res,) = _wait(worker, 2)
        assert res.time_s == 2.0 and math.isfinite(res.plan_ms)
    finally:
        worker.close()


@pytest.fixture(autouse=True)
def _no_leftover_children():
    import multiprocessing

    yield
    assert not [p for p in multiprocessing.active_children() if p.name == "infotrack-planner"]


def test_a_killed_planner_process_is_restarted_and_plans_again():
    import signal

    worker = PlannerWorker(CFG, build_motion(CFG), build_sensor(CFG), np.random.default_rng(2))
    try:
        first = worker.pid
        os.kill(first, signal.SIGKILL)
        deadline = time.monotonic() + 10.0
        while not _gone(first):
            assert time.monotonic() < deadline, "the killed planner did not end"
            time.sleep(0.05)
        assert worker.submit(_request(3.0))  # notices the death, restarts, queues
        assert worker.restarts == 1 and worker.pid != first
        (res,) = _wait(worker, 1)
        assert res.time_s == 3.0
    finally:
        worker.close()


def _nice_of(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_the_planner_process_runs_at_the_configured_lower_priority():
    cfg = dataclasses.replace(CFG, planner={**CFG.planner, "worker_nice": 7})
    worker = PlannerWorker(cfg, build_motion(cfg), build_sensor(cfg), np.random.default_rng(1))
    try:
        # lowered from the start, while the child is still importing its modules
        assert _nice_of(worker.pid) == _nice_of(os.getpid()) + 7
        assert worker.submit(_request(1.0))
        assert len(_wait(worker, 1)) == 1  # it plans, and stays where it was put
        assert _nice_of(worker.pid) == _nice_of(os.getpid()) + 7
    finally:
        worker.close()


def test_the_warm_up_plan_leaves_the_controllers_plans_as_they_were():
    cfg = dataclasses.replace(CFG, planner={**CFG.planner, "deadline_ms": 600_000})
    motion, sensor = build_motion(cfg), build_sensor(cfg)
    cold = PlanController(cfg, motion, sensor, np.random.default_rng(4))
    warm = PlanController(cfg, motion, sensor, np.random.default_rng(4))
    assert warm.warm_up(STATE, 200) > 0.0
    a, b = cold(_request(1.0)), warm(_request(1.0))
    assert np.array_equal(a.sequence, b.sequence)
    assert np.array_equal(a.summary["cost_mean"], b.summary["cost_mean"], equal_nan=True)


def test_the_companion_does_not_import_the_planning_stack():
    import subprocess
    import sys

    code = (
        "import sys, companion.live.run_cli; "
        "print(sorted(m for m in sys.modules if m == 'numba' or m == 'companion.planning.rhc'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_warm_up_compiles_the_accurate_estimators_kernels_too():
    """The mixture at the particles (its float32 kernels) is asked for only by the quadrature
    estimator's fallback, perhaps many plans in: the warm-up compiles it, not that plan. In a
    fresh process, where nothing was compiled before."""
    import subprocess
    import sys

    pytest.importorskip("numba")
    code = (
        "import dataclasses, numpy as np\n"
        "from tests.test_planner_worker import CFG, STATE\n"
        "from companion.live.planner_worker import PlanController\n"
        "from companion.pipeline.builders import build_motion, build_sensor\n"
        "from companion.planning import kernels32\n"
        "p = {**CFG.planner, 'estimator': 'quadrature', 'deadline_ms': 600000}\n"
        "cfg = dataclasses.replace(CFG, planner=p)\n"
        "rng = np.random.default_rng(4)\n"
        "PlanController(cfg, build_motion(cfg), build_sensor(cfg), rng).warm_up(STATE, 200)\n"
        "names = ('kernel_exponents32_given_min', 'matmul_skip_zeros')\n"
        "print([len(getattr(kernels32, n).signatures) for n in names])\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=240, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[1, 1]", out.stdout
