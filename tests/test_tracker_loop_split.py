"""FrameTracker's split (``update_frame`` then ``finish``, as `companion run` takes its latency
between them) against ``process``, the reference: the same results, frame by frame, on frames
rendered and classified by the lockstep simulator, with detections and without."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from companion.pipeline.builders import build_filter, build_motion, build_sensor, estimator_name
from companion.pipeline.config import load_companion_config
from companion.pipeline.tracker_loop import FrameTracker, frame_record
from flightsim.scenario import load_scenario
from flightsim.sim import Simulation
from tests.sitl.conftest import ROOT

TARGET_NE = (-180.0, -20.0)  # parked under the initial loiter's camera track


def _scenario(tmp_path: Path) -> Path:
    text = (ROOT / "configs" / "scenarios" / "demo.toml").read_text()
    for old, new in (
        ('start_ne_m = [0.0, 100.0]\nmotion = "road"',
         f'start_ne_m = [{TARGET_NE[0]}, {TARGET_NE[1]}]\nmotion = "static"'),
        ("centre_ne_m = [0.0, 150.0]", "centre_ne_m = [-150.0, -50.0]"),
        ("on_roads = true", "on_roads = false"),  # parked off the road
    ):  # fmt: skip
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "split.toml"
    path.write_text(text)
    return path


def _tracker(path: Path, seed: int) -> FrameTracker:
    cfg = load_companion_config(path)
    motion = build_motion(cfg)
    return FrameTracker(
        build_filter(cfg, motion, np.random.default_rng(seed)),
        build_sensor(cfg),
        cfg.classifier,
        cfg.camera,
        estimator_name(cfg),
    )


def test_update_then_finish_is_process(tmp_path) -> None:
    path = _scenario(tmp_path)
    sim = Simulation(load_scenario(path), vehicle="kinematic", camera="rendered")
    sim.reset(seed=3)
    reference, split = _tracker(path, 11), _tracker(path, 11)
    frames = detected = 0
    while sim.time_s < 30.0:
        for fr in sim.tick():
            a = reference.process(fr.time_s, fr.image, fr.pose)
            step = split.update_frame(fr.time_s, fr.image, fr.pose)
            b = split.finish(step)
            assert a is not None and b is not None
            assert a.used == b.used and len(a.detections) == len(b.detections)
            assert np.array_equal(a.mean_ne, b.mean_ne) and np.array_equal(a.cov_ne, b.cov_ne)
            assert a.entropy == b.entropy or (math.isnan(a.entropy) and math.isnan(b.entropy))
            assert np.array_equal(step.mean_ne, b.mean_ne)
            assert b.entropy_ms >= 0.0
            rec = frame_record(b, fr.seq, fr.pose)
            assert rec["entropy_ms"] == b.entropy_ms and rec["update_ms"] == b.update_ms
            frames += 1
            detected += b.used is not None
    # an out-of-order frame: None from both, before any entropy is asked for
    assert split.update_frame(0.0, fr.image, fr.pose) is None
    assert reference.process(0.0, fr.image, fr.pose) is None
    assert frames >= 250 and detected >= 5, (frames, detected)
    assert reference.counters == split.counters
