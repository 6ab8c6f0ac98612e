"""The experiments' `--camera fixed|level|gimbal`: the gimballed camera's frames carry the
look-at mount's attitude inside the gimbal's limits, the detection range limits the truth as the
filter's model, the fixed camera is the paper's unchanged, and `companion experiment compare`
pairs two results seed by seed."""

import json
import math

import numpy as np
import pytest

from camera.geometry import CameraModel, Pose
from camera.gimbal import GimbalSpec
from companion.cli import main
from companion.experiments import sim_runner
from companion.experiments.camera_modes import (
    GIMBAL_TABLE,
    CameraSetup,
    LookAtMount,
    detection_range_for,
)
from companion.experiments.passes import STRAIGHT, PassStudy, run_passes
from companion.experiments.sim import paper_specs
from companion.experiments.sim_runner import in_detection_range, run_one
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.filter import ParticleFilter
from flightsim.gimbal import SimGimbal

GIMBAL = CameraSetup("gimbal")
LIMITS_DEG = (GIMBAL_TABLE["pitch_min_deg"], GIMBAL_TABLE["pitch_max_deg"])
YAW_DEG = (GIMBAL_TABLE["yaw_min_deg"], GIMBAL_TABLE["yaw_max_deg"])


def _pass_spec():
    return paper_specs(n_samples=3)["sim3"]


def _pass_60m(camera=sim_runner.FIXED):
    """Seed 3's straight pass 60 m beside the target's start, 30 s, 120 particles."""
    return run_one(
        _pass_spec(),
        STRAIGHT,
        3,
        n_particles=120,
        duration_s=30.0,
        scenario_overrides={"initial": {"east_m": 60.0, "heading_deg": 0.0}},
        camera=camera,
    )


@pytest.fixture(scope="module")
def gimbal_pass(request):
    """A straight pass 60 m beside the target's start with the gimballed camera, recording the
    camera pose of every filter update (the real filter, its sensors' poses kept)."""
    poses = []
    real_update = ParticleFilter.update

    def recording_update(self, sensor, z, *args, **kwargs):
        poses.append(sensor.pose)
        return real_update(self, sensor, z, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(ParticleFilter, "update", recording_update)
    try:
        log, metrics = _pass_60m(GIMBAL)
    finally:
        mp.undo()
    return log, metrics, poses


def test_gimbal_frames_carry_the_mounts_attitude(gimbal_pass):
    log, _, poses = gimbal_pass
    assert len(poses) == len(log.time_s) == len(log.gimbal) == 60  # one frame per 0.5 s step
    for pose, (pitch, yaw) in zip(poses, log.gimbal, strict=True):
        assert pose.gimbal is not None
        assert pose.gimbal.pitch == pitch and pose.gimbal.yaw_vehicle(pose.yaw) == yaw
    # the gimbal moves: it starts straight down and looks ahead at the target 250 m north
    pitch = np.degrees([g[0] for g in log.gimbal])
    assert pitch[0] > -90.0 + 1.0 and pitch.max() - pitch.min() > 30.0


def test_look_at_keeps_the_gimbal_inside_its_limits_and_on_the_target(gimbal_pass):
    log, metrics, _ = gimbal_pass
    g = np.degrees(np.asarray(log.gimbal))
    assert np.all((g[:, 0] >= LIMITS_DEG[0] - 1e-9) & (g[:, 0] <= LIMITS_DEG[1] + 1e-9))
    assert np.all((g[:, 1] >= YAW_DEG[0] - 1e-9) & (g[:, 1] <= YAW_DEG[1] + 1e-9))
    # the target passes 60 m to the left: the yaw swings from ahead-left to behind-left
    assert g[2, 1] < 0.0 and g[-1, 1] < -90.0
    # pointed at the estimate, the camera keeps the target in view most of the pass (the fixed
    # 24 deg camera 60 m beside it never sees it: its half-footprint is ~32 m)
    assert metrics["fraction_time_target_in_footprint"] > 0.8
    fixed, m_fixed = _pass_60m()
    assert m_fixed["fraction_time_target_in_footprint"] == 0.0 and fixed.gimbal == []


def test_mount_holds_the_end_stop_when_the_aim_is_in_the_aft_sector():
    """A real SimGimbal behind the look-at mount: an aim point straight behind (in the 20 deg
    the end stops cannot reach) holds the gimbal at the stop on the side it came from."""
    spec = GimbalSpec.from_config(GIMBAL_TABLE)
    mount = LookAtMount(SimGimbal(spec), rate_dps=60.0)
    mount.reset(0.0)

    class State:
        position_ned = np.array([0.0, 0.0, -150.0])
        yaw = q = r = roll = pitch = 0.0
        time_s = 0.0

    state = State()
    mount.aim_ne = np.array([-100.0, -40.0])  # behind-left: yaw -158 deg, reachable
    for k in range(200):
        state.time_s = 0.02 * (k + 1)
        mount.advance(0.02, state)
    assert math.degrees(mount.angles[1]) == pytest.approx(-158.2, abs=0.5)
    mount.aim_ne = np.array([-100.0, 3.0])  # behind, just right of the tail: unreachable
    for k in range(200, 400):
        state.time_s = 0.02 * (k + 1)
        mount.advance(0.02, state)
    pitch, yaw = mount.angles
    assert math.degrees(yaw) == pytest.approx(-170.0, abs=1e-6)  # held left, not swung round
    assert math.degrees(pitch) == pytest.approx(-56.3, abs=0.5)  # atan(150 / 100)


def test_detection_range_scales_the_classifiers_with_the_focal_length():
    assert detection_range_for(CameraModel(640, 480, hfov_rad=math.radians(60.0))) == (
        pytest.approx(170.0),
        pytest.approx(260.0),
    )
    r_full, r_zero = detection_range_for(CameraModel(640, 480, hfov_rad=math.radians(24.0)))
    scale = math.tan(math.radians(30.0)) / math.tan(math.radians(12.0))
    assert (r_full, r_zero) == (pytest.approx(170.0 * scale), pytest.approx(260.0 * scale))
    assert 450.0 < r_full < r_zero < 720.0


def test_truth_detections_thinned_by_the_trackers_range_ramp():
    cam = CameraModel(640, 480, hfov_rad=math.radians(24.0))
    sensor = CameraSensor(cam, 0.1, detection_range_m=(400.0, 600.0), measurement="azimuth")
    pose = Pose(np.array([0.0, 0.0, -150.0]))
    near, mid, far = np.array([300.0, 0.0]), np.array([math.sqrt(500.0**2 - 150.0**2), 0.0]), None
    far = np.array([700.0, 0.0])
    us = np.linspace(0.0, 0.999, 1000)
    assert all(in_detection_range(sensor, pose, near, u) for u in us)
    assert not any(in_detection_range(sensor, pose, far, u) for u in us)
    kept = np.mean([in_detection_range(sensor, pose, mid, u) for u in us])
    assert kept == pytest.approx(0.5, abs=0.002)  # halfway down the ramp: P_detect halved


@pytest.mark.slow
def test_gimbal_run_plans_with_the_look_at_model_and_the_gimbals_attitude(monkeypatch):
    configs, states, sensors = [], [], []
    real_planner = sim_runner.RecedingHorizonPlanner

    class Recording(real_planner):
        def __init__(self, platform, motion, sensor, config=None):
            configs.append(config)
            sensors.append(sensor)
            super().__init__(platform, motion, sensor, config)

        def plan(self, state, positions, log_weights, rng, stop=None):
            states.append(state)
            return super().plan(state, positions, log_weights, rng, stop)

    monkeypatch.setattr(sim_runner, "RecedingHorizonPlanner", Recording)
    spec = _pass_spec()
    log, _ = run_one(spec, spec.controllers[1], 1, n_particles=60, duration_s=2.0, camera=GIMBAL)
    assert configs[0].pointing == "look-at" and configs[0].gimbal_rate_dps == 60.0
    assert sensors[0].detection_range_m is not None and sensors[0].camera.gimbal is not None
    assert states[0].gimbal == pytest.approx((math.radians(-90.0), 0.0))  # the initial attitude
    # each plan starts from the attitude of the frame before it
    np.testing.assert_allclose([s.gimbal for s in states[1:]], log.gimbal[:-1], atol=1e-12)
    configs.clear()
    run_one(spec, spec.controllers[1], 1, n_particles=60, duration_s=1.0)
    assert configs[0].pointing == "fixed" and sensors[-1].detection_range_m is None


def test_level_mount_keeps_the_footprint_under_the_aircraft():
    """In a 0.2 rad/s turn (bank 22 deg) the fixed camera's footprint centre swings ~60 m to
    the outside; on the levelling mount it stays below the aircraft."""
    study = PassStudy(offsets_m=(0.0, 1.0), duration_s=2.0, n_particles=40, camera="level")
    result, _ = run_passes(study, [1, 2])
    assert result["camera"] == {"mode": "level", "stabilise": "level"}
    raw = sim_runner.scenario_for("paper-sim3", "paper", None, None, CameraSetup("level")).raw
    cam = CameraModel.from_config(raw["camera"])
    pose = Pose(np.array([0.0, 0.0, -150.0]), roll=math.atan(20.0 * 0.2 / 9.8))
    centre = cam.footprint(pose).polygon.mean(axis=0)
    assert np.hypot(*centre) < 1.0
    fixed = CameraModel.from_config(
        sim_runner.scenario_for("paper-sim3", "paper", None).raw["camera"]
    )
    assert np.hypot(*fixed.footprint(pose).polygon.mean(axis=0)) > 50.0


def test_camera_fixed_is_the_default_json_byte_for_byte(tmp_path):
    argv = ["experiment", "sim3-passes", "--seeds", "2", "--particles", "40"]
    argv += ["--offsets-m", "0,30", "--duration-s", "3"]
    a, b, c = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    assert main([*argv, "--json", str(a)]) == 0
    assert main([*argv, "--camera", "fixed", "--json", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes() and "camera" not in json.loads(a.read_text())
    assert main([*argv, "--camera", "gimbal", "--json", str(c)]) == 0
    rec = json.loads(c.read_text())["camera"]
    assert rec["mode"] == "gimbal" and rec["gimbal"] == GIMBAL_TABLE
    assert rec["detection_range_m"][1] == rec["footprint_max_range_m"]


def test_compare_pairs_two_results_seed_by_seed(tmp_path, capsys):
    argv = ["experiment", "sim3-passes", "--seeds", "3", "--particles", "40"]
    argv += ["--offsets-m", "0,40", "--duration-s", "6"]
    fixed, gimbal, out = tmp_path / "f.json", tmp_path / "g.json", tmp_path / "cmp.json"
    assert main([*argv, "--json", str(fixed)]) == 0
    assert main([*argv, "--camera", "gimbal", "--json", str(gimbal)]) == 0
    capsys.readouterr()
    assert main(["experiment", "compare", str(gimbal), str(fixed), "--controller", "40"]) == 0
    cmp = json.loads(capsys.readouterr().out)
    g = json.loads(gimbal.read_text())["passes"]["40"]["per_seed"]
    f = json.loads(fixed.read_text())["passes"]["40"]["per_seed"]
    diffs = [a["mean_entropy"] - b["mean_entropy"] for a, b in zip(g, f, strict=True)]
    assert cmp["seeds"] == [1, 2, 3] and cmp["metric"] == "mean_entropy"
    assert cmp["mean_diff"] == pytest.approx(np.mean(diffs))
    assert cmp["ci95"][0] < cmp["mean_diff"] < cmp["ci95"][1]
    assert (cmp["camera_a"], cmp["camera_b"]) == ("gimbal", "fixed")
    assert main(["experiment", "compare", str(gimbal), str(fixed), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["controller"] == "0"  # A's first


def test_full_fidelity_renders_every_frame_on_the_gimbal(monkeypatch):
    """--fidelity full with the gimbal: each rendered frame (10 per 1 s step) carries the
    mount's attitude at its own exposure, which moves between the frames of a step."""
    frames = []
    real_call = sim_runner.FullFidelityDetector.__call__

    def recording(self, frame):
        frames.append(frame)
        return real_call(self, frame)

    monkeypatch.setattr(sim_runner.FullFidelityDetector, "__call__", recording)
    spec = paper_specs(n_samples=2)["sim4"]
    log, _ = run_one(
        spec, spec.controllers[1], 1, n_particles=50, fidelity="full", duration_s=2.0, camera=GIMBAL
    )
    assert len(frames) == 20 and all(f.pose.gimbal is not None for f in frames)
    pitch = [f.pose.gimbal.pitch for f in frames[:10]]
    assert len(set(pitch)) == 10  # slewing from straight down toward the aim point
    assert log.gimbal[0][0] == frames[9].pose.gimbal.pitch  # the step's last frame
