"""Video loss, corrupt frames and filter faults, on real rendered frames and a real frame stream.

- Video loss: the lockstep Simulation (rendered camera) feeds the companion's FrameTracker; for
  10 s no frame arrives. The unseen time makes no no-detection update (the first frame after the
  gap is the only update, after one prediction over the whole gap), the entropy of that
  prediction exceeds a short one's, and the estimate is back on the target after frames return.
- Corrupt frames on the sim stream: counted and skipped; the source reconnects and frames resume.
- Filter faults: a detection no particle can explain (all weights collapse) is rejected with the
  predicted weights kept, and repeated it re-seeds the filter around the detection (the
  FrameTracker docstring's recovery); nothing turns NaN.
"""

from __future__ import annotations

import math
import re
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from companion.pipeline.builders import build_filter, build_motion, build_sensor, estimator_name
from companion.pipeline.config import load_companion_config
from companion.pipeline.tracker_loop import FrameTracker
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.filter import ParticleFilter
from companion.tracking.particles import ParticleSet
from companion.video.sources import SimStreamSource
from flightsim.scenario import load_scenario
from flightsim.sim import Simulation
from infotrack.frame_wire import ENCODINGS, encode_frame, pack_header
from tests.sitl.conftest import ROOT

TARGET_NE = (-180.0, -20.0)  # parked under the initial loiter's camera track (demo scenario)


def _scenario(tmp_path: Path, prior_centre: str, prior_size: str) -> Path:
    text = (ROOT / "configs" / "scenarios" / "demo.toml").read_text()
    for old, new in (
        ('start_ne_m = [0.0, 100.0]\nmotion = "road"',
         f'start_ne_m = [{TARGET_NE[0]}, {TARGET_NE[1]}]\nmotion = "static"'),
        ("centre_ne_m = [0.0, 150.0]", f"centre_ne_m = {prior_centre}"),
        ("size_m = [300.0, 300.0]", f"size_m = {prior_size}"),
        ("on_roads = true", "on_roads = false"),  # the target is parked off the road
        ("airspeed_mps = 16.0", "airspeed_mps = 20.0"),  # start and cruise: this test's flight
    ):  # fmt: skip
        assert old in text
        text = text.replace(old, new)
    # a fixed nadir 40 deg camera whatever the bundled demo's camera is
    text = re.sub(r"(?m)^mount_\w+\s*=.*$", "", text)
    text, n = re.subn(r"\[camera\]\n(?:.*\n)*?rate_hz", "[camera]\nhfov_deg = 40.0\nrate_hz", text)
    assert n == 1
    path = tmp_path / "faults.toml"
    path.write_text(text)
    return path


def _rig(path: Path, seed: int = 5):
    sim = Simulation(load_scenario(path), vehicle="kinematic", camera="rendered")
    sim.reset(seed=seed)
    cfg = load_companion_config(path)
    motion = build_motion(cfg)
    tracker = FrameTracker(
        build_filter(cfg, motion, np.random.default_rng(seed)),
        build_sensor(cfg),
        cfg.classifier,
        cfg.camera,
        estimator_name(cfg),
    )
    return sim, tracker


def _fly(sim, tracker, seconds: float, every: int = 2, look: bool = True) -> list:
    """Tick for ``seconds`` of sim time; every ``every``-th frame goes to the tracker."""
    out = []
    end = sim.time_s + seconds
    while sim.time_s < end:
        for fr in sim.tick():
            if look and fr.seq % every == 0:
                res = tracker.process(fr.time_s, fr.image, fr.pose)
                if res is not None:
                    out.append(res)
    return out


def _finite(res) -> bool:
    return bool(np.all(np.isfinite(res.mean_ne)) and np.all(np.isfinite(res.cov_ne)))


@pytest.mark.slow
def test_video_loss_predicts_without_no_detection_updates_then_recovers(tmp_path) -> None:
    sim, tracker = _rig(_scenario(tmp_path, "[-150.0, -50.0]", "[300.0, 300.0]"))
    before = _fly(sim, tracker, 40.0)
    assert sum(r.used is not None for r in before) >= 5
    err = np.linalg.norm(before[-1].mean_ne - TARGET_NE)
    assert err < 15.0, err

    counts = dict(tracker.counters)
    ps = tracker.pf.particles
    _fly(sim, tracker, 10.0, look=False)  # the stream stops: frames are not seen
    assert dict(tracker.counters) == counts  # nothing was updated for the unseen time
    assert tracker.pf.particles is ps

    # entropy grows by prediction: the gap's prediction against a short one, same particles
    def predicted_entropy(dt: float) -> float:
        same = ParticleSet(ps.positions.copy(), ps.log_weights.copy())
        pf = ParticleFilter(tracker.pf.motion, same, np.random.default_rng(1))
        pf.predict(dt)
        return pf.entropy(tracker.estimator)

    gap = sim.time_s - tracker.time_s
    assert gap >= 10.0
    h_short, h_gap = predicted_entropy(0.2), predicted_entropy(gap)
    assert math.isfinite(h_gap) and h_gap > h_short + 0.5, (h_short, h_gap)

    after = _fly(sim, tracker, 30.0)
    first = after[0]
    frames_after = tracker.counters["frames"] - counts["frames"]
    assert frames_after == len(after)  # one update per frame looked at, none for the gap
    assert first.time_s - before[-1].time_s >= 10.0
    assert all(_finite(r) for r in before + after)
    assert sum(r.used is not None for r in after) >= 5
    err = np.linalg.norm(after[-1].mean_ne - TARGET_NE)
    assert err < 15.0, err


@pytest.mark.slow
def test_detection_far_from_every_particle_reseeds_without_nan(tmp_path) -> None:
    """The prior is 1 km from the target: every detection is unexplained until the re-seed."""
    sim, tracker = _rig(_scenario(tmp_path, "[900.0, 900.0]", "[40.0, 40.0]"))
    results = _fly(sim, tracker, 40.0)
    assert all(_finite(r) for r in results)
    assert all(math.isnan(r.entropy) or math.isfinite(r.entropy) for r in results)
    assert tracker.counters["detections"] >= tracker.reseed_after
    assert tracker.counters["reseeds"] >= 1
    err = np.linalg.norm(results[-1].mean_ne - TARGET_NE)
    assert err < 15.0, err
    w = np.exp(tracker.pf.particles.log_weights)
    assert np.all(np.isfinite(w)) and abs(w.sum() - 1.0) < 1e-9


def test_all_weights_collapse_is_rejected_and_counted(tmp_path) -> None:
    """Particles all outside the footprint, no clutter: a detection is impossible under every
    particle; the update is rejected, the predicted weights kept, the entropy finite."""
    path = _scenario(tmp_path, "[-150.0, -50.0]", "[300.0, 300.0]")
    sim, tracker = _rig(path)
    pose = sim.vehicle_state().pose()
    cfg = load_companion_config(path)
    sensor = CameraSensor(cfg.camera, 0.1, math.radians(2.5), 0.0).at(pose)
    rng = np.random.default_rng(0)
    pf = ParticleFilter.from_prior(
        tracker.pf.motion, rng.normal((2000.0, 2000.0), 5.0, (300, 2)), rng
    )
    pf.predict(0.1)
    lw = pf.particles.log_weights.copy()
    pf.update(sensor, np.array([0.01, -0.02]))
    assert pf.recoveries["all_weights_zero"] == 1
    assert np.array_equal(pf.particles.log_weights, lw)
    mean, cov = pf.estimate()
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))
    assert math.isfinite(pf.entropy(tracker.estimator))
    pf.update(sensor, np.array([math.nan, math.nan]))  # a NaN bearing: impossible as well
    assert np.all(np.isfinite(pf.estimate()[0]))


# ----------------------------------------------------------------------------- stream
class _Streamer:
    """A frame stream server on 127.0.0.1: connection 1 sends good frames, one corrupt frame
    (valid header, undecodable JPEG) and stops; connection 2 (the reconnect) sends more."""

    def __init__(self) -> None:
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(2)
        self.srv.settimeout(10.0)
        self.port = self.srv.getsockname()[1]
        self.img = np.full((48, 64, 3), (40, 120, 60), np.uint8)
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _frame(self, seq: int) -> bytes:
        return encode_frame(seq, seq * 0.1, self.img, "jpeg", 80)

    def _serve(self) -> None:
        try:
            c1, _ = self.srv.accept()
            for seq in range(3):
                c1.sendall(self._frame(seq))
            junk = b"\xff\xd8 not a jpeg at all" * 4
            c1.sendall(pack_header(3, 300_000, ENCODINGS["jpeg"], 64, 48, len(junk)) + junk)
            time.sleep(0.5)  # the stream stops for a while
            c1.close()
            c2, _ = self.srv.accept()
            for seq in range(10, 14):
                c2.sendall(self._frame(seq))
            time.sleep(1.0)
            c2.close()
        except OSError:
            pass

    def close(self) -> None:
        self.srv.close()
        self.thread.join(timeout=5.0)


def test_corrupt_frame_counted_skipped_and_stream_resumes() -> None:
    server = _Streamer()
    src = SimStreamSource("127.0.0.1", server.port, retry_s=0.1).start()
    seqs = []
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len(seqs) < 7:
            fr = src.read(timeout=0.1)
            if fr is not None:
                seqs.append(fr.seq)
                assert fr.image.shape == (48, 64, 3)
    finally:
        src.close()
        server.close()
    assert seqs == [0, 1, 2, 10, 11, 12, 13]  # the corrupt frame 3 never surfaced
    assert src.counters["corrupt"] == 1
    assert src.counters["reconnects"] >= 1
    # 4..9 were never sent (lost); the corrupt 3 is counted once, as corrupt, and the intact
    # framing kept the connection: the reconnect is the server's own close after frame 3
    assert src.counters["lost"] == 6
