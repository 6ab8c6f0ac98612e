"""Real frames for the web view's tests: the demo's camera and roads, a UAV circling at 120 m, a
particle cloud around the target and the FrameResult the tracker would give for it."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

from camera.classify import Detection
from camera.geometry import Pose
from companion.pipeline.config import CompanionConfig, load_companion_config
from companion.pipeline.tracker_loop import FrameResult
from companion.tracking.particles import ParticleSet
from companion.web.feed import ViewFeed

CFG: CompanionConfig = load_companion_config("demo")


def make_feed(**kw) -> ViewFeed:
    return ViewFeed(CFG.camera, CFG.roads, CFG.planner["dt_s"], CFG.planner["horizon_steps"], **kw)


def pose_at(t: float) -> Pose:
    """On a 150 m circle at 120 m, level, flying clockwise (heading = course)."""
    a = 0.1 * t
    return Pose(np.array([150.0 * math.cos(a), 150.0 * math.sin(a), -120.0]), yaw=a + math.pi / 2)


def particles_at(t: float, n: int = 1000, seed: int = 0) -> ParticleSet:
    rng = np.random.default_rng(seed)
    pos = np.array([10.0 + t, 100.0]) + rng.normal(0.0, [8.0, 4.0], size=(n, 2))
    return ParticleSet(pos, rng.normal(0.0, 0.5, size=n))


def result_for(t: float, ps: ParticleSet, entropy: float = 5.0, detected: bool = True):
    dets = []
    if detected:
        bearing = np.array([0.01, -0.02])
        dets = [Detection(np.array([320.0, 240.0]), 80, 0.9, bearing)]
    mean, cov = ps.mean(), ps.cov()
    return FrameResult(
        t, dets, 0 if detected else None, mean, cov, entropy, 3.0, mean if detected else None
    )


def image_at(k: int) -> np.ndarray:
    """A camera-sized frame whose content changes with ``k`` (a bright block moving across)."""
    cam = CFG.camera
    img = np.full((cam.height, cam.width, 3), 40, np.uint8)
    x = (37 * k) % (cam.width - 160)
    img[100:380, x : x + 160] = (30, 200, 240)
    return img


def publish(feed: ViewFeed, k: int, t0: float = 100.0, rate_hz: float = 10.0) -> float:
    """Frame ``k`` (time t0 + k / rate) into ``feed``; returns its time."""
    t = t0 + k / rate_hz
    ps = particles_at(t, seed=k % 7)
    feed.frame(t, image_at(k), pose_at(t), result_for(t, ps, 5.0 - 0.01 * k), ps, "advisory")
    return t


def plan_record(t: float, n_candidates: int = 5) -> dict:
    """A plan record as `companion run` writes it to steps.jsonl (the RHC's fields)."""
    cost = [30.0 + i for i in range(n_candidates)]
    return {
        "kind": "plan",
        "time_s": t,
        "sequence": [0.1, 0.1, 0.0, 0.0, -0.1, -0.1],
        "plan_ms": 42.0,
        "airspeed_cmd": 18.0,
        "planned_path_ne": [[150.0 + 10 * i, 20.0 * i] for i in range(7)],
        "best": 0,
        "cost_mean": cost,
        "cost_bound": [1.5] * n_candidates,
        "p_detect": [0.2 + 0.1 * i for i in range(n_candidates)],
        "n_samples": 20,
    }


@dataclass
class Producer:
    """A thread that publishes frames at ``rate_hz`` (and a plan every 10 frames) until stopped."""

    feed: ViewFeed
    rate_hz: float = 20.0
    frames: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> Producer:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(1.0 / self.rate_hz):
            t = publish(self.feed, self.frames)
            if self.frames % 10 == 0:
                self.feed.plan(plan_record(t))
                self.feed.health({"packets": self.frames}, {"received": self.frames}, {"k": 1})
            self.frames += 1

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
