"""The lockstep Simulation: determinism, frame timing, the eq. (18) sensor model, rendering."""

import math

import numpy as np
import pytest

from flightsim.autopilot import GUIDED
from flightsim.scenario import load_scenario
from flightsim.sim import Simulation
from flightsim.world import TargetTruth


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper-sim2")


def fly(sim, seed, steps=15):
    sim.reset(seed)
    sim.autopilot.set_mode(GUIDED)
    out = []
    for k in range(steps):
        r = sim.step(math.radians(20.0 * math.sin(k / 3.0)))
        out.append(r)
    return out


@pytest.mark.parametrize("vehicle", ["jsbsim", "kinematic"])
def test_same_seed_identical_trajectories(scenario, vehicle):
    a = fly(Simulation(scenario, vehicle, "model"), 11)
    b = fly(Simulation(scenario, vehicle, "model"), 11)
    for ra, rb in zip(a, b, strict=True):
        assert ra.time_s == rb.time_s
        assert np.array_equal(ra.state.position_ned, rb.state.position_ned)
        assert ra.state.roll == rb.state.roll
        assert np.array_equal(ra.truth.position_ne, rb.truth.position_ne)
        for fa, fb in zip(ra.frames, rb.frames, strict=True):
            assert fa.time_s == fb.time_s
            assert len(fa.detections) == len(fb.detections)
            for da, db in zip(fa.detections, fb.detections, strict=True):
                assert np.array_equal(da, db)
    c = fly(Simulation(scenario, vehicle, "model"), 12)
    assert not np.array_equal(a[-1].truth.position_ne, c[-1].truth.position_ne)


def test_step_is_one_control_period_with_frames_at_camera_rate(scenario):
    sim = Simulation(scenario, "kinematic", "model")
    r0 = sim.reset()
    assert r0.time_s == 0.0 and r0.frames == [] and not r0.terminated
    r = sim.step(None)
    assert r.time_s == pytest.approx(1.0)
    assert [f.seq for f in r.frames] == list(range(10))
    assert np.diff([f.time_s for f in r.frames]) == pytest.approx([0.1] * 9, abs=1e-3)
    # each frame carries the pose at its own time
    assert r.frames[-1].time_s == pytest.approx(r.state.time_s)
    assert np.array_equal(r.frames[-1].pose.position_ned, r.state.position_ned)
    assert all(f.image is None and f.detections is not None for f in r.frames)
    t = sim.time_s
    frames = sim.tick()
    assert sim.time_s == pytest.approx(t + 0.02)
    assert len(frames) == 0
    assert sim.target_truth().time_s == pytest.approx(sim.time_s)
    assert sim.wind_ned().shape == (3,)


def test_step_action_is_a_guided_target(scenario):
    sim = Simulation(scenario, "kinematic", "none")
    r = sim.step(0.3)
    assert r.info["targets_ignored"] == 1  # LOITER: ignored like SET_ATTITUDE_TARGET
    sim.autopilot.set_mode(GUIDED)
    for _ in range(3):
        r = sim.step({"roll_rad": math.radians(-20.0)})
    assert r.info["targets_accepted"] == 3
    assert math.degrees(r.state.roll) == pytest.approx(-20.0, abs=0.5)
    r = sim.step((math.radians(10.0), None, None))
    assert r.frames == []  # camera "none"


def test_terminates_at_duration(scenario):
    sim = Simulation(scenario, "kinematic", "none")
    steps = 0
    r = sim.reset()
    while not r.terminated:
        r = sim.step(None)
        steps += 1
    assert steps == 120 and r.time_s == pytest.approx(scenario.duration_s)


def test_sensor_model_matches_eq18(scenario):
    sim = Simulation(scenario, "kinematic", "model")
    pose = sim.vehicle_state().pose()
    below = pose.position_ned[:2] + np.array([5.0, -3.0])
    truth = TargetTruth(0.0, below, 0.0, np.zeros(2), True)
    assert sim.camera.in_footprint(pose, below[None])[0]
    n, hits = 4000, []
    for _ in range(n):
        hits.extend(sim.sample_detections(pose, truth))
    rate = len(hits) / n
    assert rate == pytest.approx(0.9, abs=4 * math.sqrt(0.09 / n))  # 1 - P_miss
    expected, _ = sim.camera.predicted_bearing(pose, below[None])
    err = np.array(hits) - expected[0]
    assert np.abs(err.mean(axis=0)).max() < 4 * math.radians(2.5) / math.sqrt(len(hits))
    assert err.std(axis=0) == pytest.approx([math.radians(2.5)] * 2, rel=0.06)
    far = TargetTruth(0.0, pose.position_ned[:2] + np.array([500.0, 0.0]), 0.0, np.zeros(2), True)
    assert all(sim.sample_detections(pose, far) == [] for _ in range(200))


def test_model_camera_detects_a_target_under_the_track(scenario):
    # a static target on the straight-line track: frames while overhead see it
    raw = dict(scenario.raw)
    raw["initial"] = dict(raw["initial"], north_m=0.0, east_m=0.0, heading_deg=0.0, mode="FBWA")
    raw["world"] = {"target": {"start_ne_m": [100.0, 0.0], "motion": "static"}}
    from flightsim.scenario import scenario_from_dict

    sc = scenario_from_dict(raw)
    sim = Simulation(sc, "kinematic", "model")
    seen = []
    for _ in range(10):
        for f in sim.step(None).frames:
            inside = sim.camera.in_footprint(f.pose, np.array([[100.0, 0.0]]))[0]
            seen.append((inside, len(f.detections)))
    assert any(i for i, _ in seen) and any(d for _, d in seen)
    assert all(d == 0 for i, d in seen if not i)


def test_rendered_camera_gives_images(scenario):
    pytest.importorskip("camera.render")
    sim = Simulation(scenario, "kinematic", "rendered")
    r = sim.step(None)
    assert len(r.frames) == 10
    img = r.frames[0].image
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert r.frames[0].detections is None
    assert img.std() > 1.0  # textured ground, not a blank frame


def test_turbulence_is_reproducible_from_the_seed(scenario):
    from flightsim.scenario import scenario_from_dict

    raw = dict(scenario.raw)
    raw["wind"] = {"east_mps": 3.0, "turbulence": "light"}
    sc = scenario_from_dict(raw)
    runs = []
    for seed in (5, 5, 6):
        sim = Simulation(sc, "jsbsim", "none")
        sim.reset(seed)
        for _ in range(10):
            r = sim.step(None)
        runs.append(r.state.position_ned.copy())
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    assert abs(r.state.altitude_m - 150.0) < 10.0


def test_rendered_frames_reproducible(scenario):
    pytest.importorskip("camera.render")
    a = Simulation(scenario, "kinematic", "rendered").step(None).frames
    b = Simulation(scenario, "kinematic", "rendered").step(None).frames
    assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b, strict=True))


def test_rendered_frames_equal_the_reference_renderer(scenario):
    """The lockstep frames of a banked JSBSim flight from the renderer's fast path are those of
    its reference path (camera/render.py), pixel for pixel, noise included."""
    pytest.importorskip("camera.render")
    fast = Simulation(scenario, "jsbsim", "rendered")
    ref = Simulation(scenario, "jsbsim", "rendered")
    ref.renderer.reference = ref.renderer.scene.reference = True
    a = [f for r in fly(fast, 4, steps=3) for f in r.frames]
    b = [f for r in fly(ref, 4, steps=3) for f in r.frames]
    assert len(a) == len(b) == 30
    assert any(abs(f.pose.roll) > 0.2 for f in a)  # banked frames among them
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.image, y.image)
