"""The planner of `companion run` in its own process, so frames never wait for a plan.

``PlanController`` is the control law of ``[planner]`` (RHC or proportional); ``PlannerWorker``
runs it in a spawned child process and answers one request at a time. The child builds the
controller itself (the companion never imports the planning stack and its numba kernels, a
second or more of start-up) and plans once on a made-up cloud before serving, so that the
kernels' compilation is not paid by the first real plan.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import signal
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.pipeline.config import CompanionConfig
from companion.planning.platform import CoordinatedTurn, PlatformState
from companion.planning.proportional import ProportionalController
from companion.tracking.camera_sensor import CameraSensor

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlanRequest:
    time_s: float
    state: PlatformState
    positions: np.ndarray
    log_weights: np.ndarray


@dataclass(frozen=True)
class PlanResult:
    time_s: float
    sequence: np.ndarray
    speed_mps: float
    plan_ms: float
    summary: dict[str, Any]
    path_ne: list


class PlanDeadline:
    """The ``stop()`` an anytime plan asks between units of work: True once the next unit, if it
    took as long as the last one, would end after ``end_s`` (on ``clock``), so the plan stops
    short of its deadline rather than one unit past it."""

    def __init__(self, end_s: float, clock=time.perf_counter) -> None:
        self.end_s = end_s
        self.clock = clock
        self._last = clock()

    def __call__(self) -> bool:
        now = self.clock()
        unit, self._last = now - self._last, now
        return now + unit >= self.end_s


def planner_pointing(cfg: CompanionConfig) -> str:
    """``RhcConfig.pointing`` for ``companion run``: the gimbal policy that will point the camera
    ("look-at", "planned"), "fixed" without a ``[camera.gimbal]`` or with ``gimbal_policy`` none."""
    policy = cfg.link["gimbal_policy"]
    if cfg.camera.gimbal is None or policy == "none":
        return "fixed"
    return policy


class PlanController:
    """The control law of ``[planner]`` (RHC or proportional) with its own generator: what the
    planner process runs for each request."""

    def __init__(self, cfg: CompanionConfig, motion, sensor: CameraSensor, rng) -> None:
        p = cfg.planner
        self.platform = CoordinatedTurn(p["u_max_rad_s"])
        self.rng = rng
        self.planner = None
        if p["controller"] == "rhc":
            from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig

            rhc = RhcConfig(
                n_u=p["n_u"],
                n_c=p["n_c"],
                horizon_steps=p["horizon_steps"],
                dt_s=p["dt_s"],
                n_samples=p["n_samples"],
                mode=p["mode"],
                tie_break=p["tie_break"],
                frames_per_step=cfg.frames_per_step,
                estimator=p["estimator"],
                predictive_runs=p["predictive_runs"],
                pointing=planner_pointing(cfg),
                gimbal_rate_dps=cfg.link["gimbal_rate_dps"],
            )
            self.planner = RecedingHorizonPlanner(self.platform, motion, sensor, rhc)
        self.prop = ProportionalController(p["gain_per_s"], p["u_max_rad_s"])
        self.deadline_s = cfg.plan_deadline_s

    def __call__(self, req: PlanRequest) -> PlanResult:
        t0 = time.perf_counter()
        if self.planner is not None:
            stop = PlanDeadline(t0 + self.deadline_s)  # an anytime plan: the best found by then
            plan = self.planner.plan(req.state, req.positions, req.log_weights, self.rng, stop)
            path = np.stack(
                [plan.rollout.north[plan.best], plan.rollout.east[plan.best]], axis=1
            ).tolist()
            seq, summary = np.asarray(plan.sequence, float), plan.summary()
            summary["evaluated"]["deadline_ms"] = 1e3 * self.deadline_s
        else:
            u = self.prop.control_from_particles(req.state, req.positions, req.log_weights)
            seq, summary, path = np.array([u]), {"sequence": [u]}, []
        ms = (time.perf_counter() - t0) * 1e3
        return PlanResult(req.time_s, seq, req.state.speed_mps, ms, summary, path)

    def warm_up(self, state: PlatformState, n: int) -> float:
        """Plan, without a deadline, on made-up clouds of ``n`` particles ahead of ``state``, a
        search's spread one and a tracked target's tight one (their mixtures take different
        kernels), with a generator of its own (this controller's stays as it was), so that the
        planner's numba kernels are compiled before the real plans (on a slow machine the first
        plan after the first detection took 3.1 s compiling); the seconds it took."""
        if self.planner is None:
            return 0.0
        t0 = time.perf_counter()
        if self.planner.config.estimator == "quadrature":  # kernels a later plan may first need
            from companion.planning.column_entropy import warm_up

            cfg = self.planner.config
            warm_up(self.planner.motion, cfg.dt_s / max(cfg.frames_per_step, 1))
        rng = np.random.default_rng(0)
        ahead = np.array([state.north_m, state.east_m]) + 100.0 * np.array(
            [np.cos(state.yaw), np.sin(state.yaw)]
        )
        for spread_m in (30.0, 3.0):
            positions = rng.normal(ahead, spread_m, (n, 2))
            self.planner.plan(state, positions, np.zeros(n), rng)
        return time.perf_counter() - t0


def lower_priority(pid: int, nice: int) -> None:
    """Run process ``pid`` (0: this one) ``nice`` steps below this companion's own priority;
    never raises it (a process may not), and an OS without priorities is left as it is."""
    try:
        target = os.getpriority(os.PRIO_PROCESS, os.getppid() if pid == 0 else 0) + nice
        if os.getpriority(os.PRIO_PROCESS, pid) < target:
            os.setpriority(os.PRIO_PROCESS, pid, min(target, 19))
    except (AttributeError, OSError):
        pass


def _serve_plans(parts: tuple, requests: Any, results: Any, parent: int, nice: int = 0) -> None:
    """The planner process: build the controller from ``parts`` (its constructor's arguments),
    warm it up, then answer requests until told to stop (None) or the parent is gone. Signals
    meant for the companion (Ctrl-C to the terminal's group, SIGUSR1) are ignored here. ``nice``
    lowers this process's CPU priority, so a busy machine serves frames first."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGUSR1, signal.SIG_IGN)
    if nice > 0:
        lower_priority(0, nice)  # the parent did so at start; this covers a late parent
    controller = PlanController(*parts)
    cfg = parts[0]
    try:
        controller.warm_up(PlatformState(0.0, 0.0, 0.0), cfg.tracker["plan_particles"])
    except Exception as exc:  # the real plans will fail the same way, counted
        log.warning("planner warm-up failed: %s: %s", type(exc).__name__, exc)
    while os.getppid() == parent:
        try:
            req = requests.get(timeout=0.5)
        except queue.Empty:
            continue
        if req is None:
            return
        try:
            results.put(controller(req))
        except Exception as exc:  # a planner fault must not stop tracking
            results.put(f"{type(exc).__name__}: {exc}")


class PlannerWorker:
    """Runs the controller in its own process, so that frames never wait for a plan (a thread
    would share the interpreter lock with the frame path: a plan doubled the frame latency).
    A request made while the previous one is still being planned is skipped."""

    def __init__(self, cfg: CompanionConfig, motion, sensor: CameraSensor, rng) -> None:
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with live threads
        self._in = ctx.Queue(maxsize=1)
        self._out = ctx.Queue()
        self._pending = 0  # requests submitted and not yet answered
        self.failures = 0
        self.restarts = 0
        self._ctx = ctx
        self.nice = int(cfg.planner["worker_nice"])
        self._parts = (cfg, motion, sensor, rng)  # the child builds its PlanController
        self._proc = self._start()

    def _start(self) -> Any:
        proc = self._ctx.Process(
            target=_serve_plans,
            args=(self._parts, self._in, self._out, os.getpid(), self.nice),
            name="infotrack-planner",
            daemon=True,
        )
        proc.start()
        if self.nice > 0:
            # at once, from here: the child spends its first seconds importing (numpy, scipy,
            # numba), which at the companion's own priority starved the frames of a slow machine
            lower_priority(proc.pid, self.nice)
        return proc

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def submit(self, req: PlanRequest) -> bool:
        """Queue a request; False (skipped) while the previous one is still being planned. A
        planner process that died (killed, out of memory) is counted and started again."""
        if not self._proc.is_alive():
            log.warning(
                "planner process %s ended (exit %s): restarting", self.pid, self._proc.exitcode
            )
            self.restarts += 1
            self._pending = 0
            self._proc = self._start()
        if self._pending >= 1:
            return False
        try:
            self._in.put_nowait(req)
        except queue.Full:
            return False
        self._pending += 1
        return True

    def poll(self) -> list[PlanResult]:
        """The plans finished since the last call (failures are counted and logged)."""
        out: list[PlanResult] = []
        while True:
            try:
                item = self._out.get_nowait()
            except queue.Empty:
                return out
            self._pending = max(0, self._pending - 1)
            if isinstance(item, str):
                self.failures += 1
                log.warning("planner failed: %s", item)
            else:
                out.append(item)

    def close(self) -> None:
        """Stop the planner process (bounded wait, then terminate)."""
        try:
            self._in.put(None, timeout=1.0)
        except (queue.Full, OSError, ValueError):
            pass
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        for q in (self._in, self._out):
            q.cancel_join_thread()
            q.close()
