"""The planner models the gimballed camera (issue 22): ``RhcConfig.pointing``."""

import math

import numpy as np
import pytest

from camera.geometry import CameraModel, GimbalAttitude, Pose, gimbal_mount_bases
from camera.gimbal import GimbalSpec
from camera.pointing import GimbalLimits, RateLimitedPointing, look_at
from companion.planning.aim import aim_point, reach_m
from companion.planning.candidates import pose_at
from companion.planning.gimbal_model import (
    GimbalPlanModel,
    look_at_many,
    pointing_offsets,
    predicted_cloud,
    rate_limited,
)
from companion.planning.looks import LookBatch
from companion.planning.platform import CoordinatedTurn, PlatformState
from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig
from companion.planning.scoring import cost_statistics
from companion.planning.terminal import in_gimbal_view, time_to_view
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.motion import RandomWalk
from tests.planning.agreement import fast_against_faithful

SPEC = GimbalSpec()  # pitch -90..30 deg, yaw all round
CAM = CameraModel(640, 480, hfov_rad=math.radians(60.0), gimbal=SPEC)
FIXED_CAM = CameraModel(640, 480, hfov_rad=math.radians(60.0))
SENSOR = CameraSensor(CAM, detection_range_m=(170.0, 260.0))
MOTION = RandomWalk(var_per_s=2.0)
PLATFORM = CoordinatedTurn(0.34)
STATE = PlatformState(0.0, 0.0, 0.0, 16.0, 150.0)
NARROW = GimbalLimits(math.radians(-90.0), math.radians(-40.0), math.radians(-30.0), 0.5)


@pytest.mark.parametrize("limits", [GimbalLimits(), NARROW])
@pytest.mark.parametrize("start", [None, (-0.3, 2.5)])
def test_vectorised_rate_limit_is_the_live_follower(limits, start):
    """``rate_limited`` gives, for every row, the commands ``RateLimitedPointing`` gives for the
    same wanted angles at the same times (started at ``start`` at t = 0, or at the first)."""
    rng = np.random.default_rng(4)
    times = np.cumsum(rng.uniform(0.02, 0.4, 30))
    pitch = rng.uniform(-1.8, 0.6, (6, 30))
    yaw = rng.uniform(-4.0, 4.0, (6, 30))
    got_p, got_y = rate_limited(limits, math.radians(30.0), start, times, pitch, yaw)
    for c in range(6):
        follower = RateLimitedPointing(limits, math.radians(30.0))
        if start is not None:
            follower.step(0.0, *start)
        ref = np.array(
            [follower.step(t, p, y) for t, p, y in zip(times, pitch[c], yaw[c], strict=True)]
        )
        np.testing.assert_allclose(got_p[c], ref[:, 0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got_y[c], ref[:, 1], rtol=0, atol=1e-12)
        assert np.all([limits.contains(p, y) for p, y in zip(got_p[c], got_y[c], strict=True)])


def test_vectorised_look_at_and_mount_bases_are_the_scalar_ones():
    rng = np.random.default_rng(1)
    n, e, yaw = rng.uniform(-300, 300, 8), rng.uniform(-300, 300, 8), rng.uniform(-3, 3, 8)
    aim = rng.uniform(-300, 300, (8, 2))
    pitch, yaw_v = look_at_many(n, e, yaw, 150.0, aim)
    bases = gimbal_mount_bases(pitch, yaw_v + yaw)
    for i in range(8):
        ref = look_at(np.array([n[i], e[i], -150.0]), yaw[i], np.append(aim[i], 0.0))
        np.testing.assert_allclose((pitch[i], yaw_v[i]), ref, rtol=0, atol=1e-12)
        pose = Pose(np.array([n[i], e[i], -150.0]), 0.1, 0.05, yaw[i], GimbalAttitude(*ref))
        np.testing.assert_allclose(bases[i], CAM.mount_base(pose), rtol=0, atol=1e-12)
        # the optical axis is on the aim point
        _, visible = CAM.project(pose, aim[i : i + 1])
        ground, ok = CAM.back_project(pose, np.array([[319.5, 239.5]]))
        assert visible[0] and ok[0]
        np.testing.assert_allclose(ground[0], aim[i], atol=1e-6)


def test_batched_aim_points_are_the_single_ones():
    rng = np.random.default_rng(2)
    x = rng.normal([100.0, 50.0], 80.0, (300, 2))
    w = rng.random(300)
    uav = rng.uniform(-200, 200, (7, 2))
    got = aim_point(x, w, uav, 120.0)
    for i in range(7):
        np.testing.assert_allclose(got[i], aim_point(x, w, uav[i], 120.0), rtol=1e-12, atol=1e-9)


def _pointed(planned: bool, gimbal=None, kl: int = 5, x=None):
    rng = np.random.default_rng(3)
    x = rng.normal([60.0, 150.0], [20.0, 40.0], (400, 2)) if x is None else x
    w = np.full(len(x), 1.0 / len(x))
    controls = np.array([[0.3, 0.3, 0.3], [0.0, 0.0, 0.0], [-0.3, -0.2, 0.1]])
    looks = PLATFORM.rollout(STATE, np.repeat(controls, kl, axis=1), 1.0 / kl)
    state = PlatformState(0.0, 0.0, 0.0, 16.0, 150.0, gimbal)
    model = GimbalPlanModel(SENSOR_LIMITS, math.radians(30.0), (170.0, 260.0), planned)
    return model.point(state, x, w, looks, kl, 1.0, MOTION, SENSOR), x, w, controls


SENSOR_LIMITS = GimbalLimits(SPEC.pitch_min_rad, SPEC.pitch_max_rad, SPEC.yaw_min_rad, math.pi)


def test_look_at_looks_follow_the_live_policy():
    """Each look's gimbal attitude is what the live look-at policy commands there: look_at the
    aim point of the cloud, clamped, rate limited from the plan-time attitude."""
    start = (math.radians(-90.0), 0.0)
    (looks, offsets), x, w, _ = _pointed(False, start)
    assert np.all(offsets == 0.0)
    kl = 5
    cloud = predicted_cloud(MOTION, x, 1.0, 3)
    for ci in range(3):
        follower = RateLimitedPointing(SENSOR_LIMITS, math.radians(30.0))
        follower.step(0.0, *start)
        for m in range(15):
            k, j = divmod(m, kl)
            a = (j + 1) / kl
            here = (
                np.array([0.0, 0.0])
                if k == 0
                else np.array([looks.north[ci, k * kl - 1], looks.east[ci, k * kl - 1]])
            )
            end = np.array([looks.north[ci, (k + 1) * kl - 1], looks.east[ci, (k + 1) * kl - 1]])
            reach = reach_m(150.0, (170.0, 260.0))
            aim = (1 - a) * aim_point(cloud[k], w, here, reach) + a * aim_point(
                cloud[k + 1], w, end, reach
            )
            pose = pose_at(looks, ci, m)
            want = look_at(pose.position_ned, pose.yaw, np.append(aim, 0.0))
            ref = follower.step((m + 1) / kl, *want)
            np.testing.assert_allclose(
                (pose.gimbal.pitch, pose.gimbal.yaw), ref, rtol=0, atol=1e-12
            )
    # 30 deg/s from straight down: the first look has moved at most 6 deg
    assert looks.gimbal_pitch[0, 0] <= math.radians(-90.0 + 6.0) + 1e-12


def test_the_gimbal_looks_miss_by_the_slant_range_from_the_aircraft():
    """``LookBatch`` of gimbal looks (``test_looks`` checks it against the reference): the
    detection ramp's range is the aircraft's slant range, not the footprint's."""
    (looks, _), x, _, _ = _pointed(False)
    kl = 5
    x_looks = np.stack([x] * kl)
    batch = LookBatch(SENSOR, looks, np.arange(3), 1, kl, x_looks)
    assert batch.inside.any() and not batch.inside.all()
    pose = pose_at(looks, 2, 5 + 2)
    slant = np.linalg.norm(np.column_stack([x, np.zeros(len(x))]) - pose.position_ned, axis=1)
    ramp = np.clip((260.0 - slant) / (260.0 - 170.0), 0.0, 1.0)
    np.testing.assert_allclose(batch.p_miss[2, 2], 1.0 - (1.0 - SENSOR.p_miss) * ramp, atol=1e-12)


def _side_target_plans(pointing: str):
    cloud = np.random.default_rng(5).normal([0.0, 170.0], 6.0, (300, 2))  # abeam, to the right
    cfg = RhcConfig(n_u=3, n_c=3, horizon_steps=3, frames_per_step=2, pointing=pointing)
    planner = RecedingHorizonPlanner(PLATFORM, MOTION, SENSOR, cfg)
    return planner.plan(STATE, cloud, np.zeros(300), np.random.default_rng(1))


def test_a_target_to_the_side_is_seen_by_the_gimbal_and_not_by_the_fixed_camera():
    """170 m abeam at 150 m altitude: the fixed nadir camera cannot see it flying straight on (a
    left bank swings its footprint right), the look-at gimbal sees it from every candidate, and
    the plan turns toward it, where the slant range is short enough to detect it."""
    fixed, pointed = _side_target_plans("fixed"), _side_target_plans("look-at")
    straight = 1  # the rates are -u, 0, +u held over the horizon's one block
    assert fixed.p_detect[straight] == 0.0
    assert np.all(pointed.p_detect > 0.2)
    assert pointed.u > 0.0 and fixed.u <= 0.0  # right toward it; fixed: not right
    assert pointed.pointing is None and pointed.gimbal is not None  # look-at: no offsets
    assert fixed.gimbal is None and "gimbal_deg" not in fixed.summary()
    assert len(pointed.summary()["gimbal_deg"]) == 3


def test_fixed_pointing_ignores_the_gimbal():
    """pointing "fixed" on a gimbal camera plans exactly as the same camera without one."""
    cloud = np.random.default_rng(6).normal([40.0, 20.0], 10.0, (200, 2))
    plans = []
    for cam in (CAM, FIXED_CAM):
        sensor = CameraSensor(cam, detection_range_m=(170.0, 260.0))
        cfg = RhcConfig(n_u=3, n_c=2, horizon_steps=4, frames_per_step=2)
        planner = RecedingHorizonPlanner(PLATFORM, MOTION, sensor, cfg)
        plans.append(planner.plan(STATE, cloud, np.zeros(200), np.random.default_rng(2)))
    np.testing.assert_array_equal(plans[0].costs, plans[1].costs)
    assert plans[0].best == plans[1].best


def test_pointing_is_validated():
    with pytest.raises(ValueError, match="pointing"):
        RhcConfig(pointing="sideways")
    with pytest.raises(ValueError, match="gimbal_rate_dps"):
        RhcConfig(gimbal_rate_dps=0.0)
    with pytest.raises(ValueError, match="needs a camera with a gimbal"):
        RecedingHorizonPlanner(
            PLATFORM, MOTION, CameraSensor(FIXED_CAM), RhcConfig(pointing="planned")
        )


@pytest.mark.parametrize("start", [None, (math.radians(20.0), 2.8)])
def test_planned_pointing_stays_inside_the_gimbal_limits(start):
    """Every look's planned attitude is reachable, from a start inside or outside the limits;
    the offsets are among the options, and a spread cloud makes some step choose one."""
    rng = np.random.default_rng(8)
    x = rng.normal([80.0, 60.0], [90.0, 25.0], (400, 2))
    w = np.full(400, 1.0 / 400)
    kl = 4
    controls = np.array([[0.3] * 4, [0.0] * 4, [-0.3] * 4, [0.3, 0.3, -0.3, -0.3]])
    looks = PLATFORM.rollout(STATE, np.repeat(controls, kl, axis=1), 1.0 / kl)
    state = PlatformState(0.0, 0.0, 0.0, 16.0, 150.0, start)
    model = GimbalPlanModel(NARROW, math.radians(30.0), (170.0, 260.0), True)
    pointed, offsets = model.point(state, x, w, looks, kl, 1.0, MOTION, SENSOR)
    ok = [
        NARROW.contains(p, y)
        for p, y in zip(pointed.gimbal_pitch.ravel(), pointed.gimbal_yaw.ravel(), strict=True)
    ]
    assert all(ok)
    options = pointing_offsets(x, w)
    dist = np.min(np.linalg.norm(offsets[:, :, None, :] - options[None, None], axis=-1), axis=-1)
    assert np.all(dist < 1e-9)
    assert np.any(np.linalg.norm(offsets, axis=-1) > 1.0)


def test_planned_plans_record_their_pointing():
    rng = np.random.default_rng(9)
    cloud = rng.normal([100.0, 60.0], [80.0, 30.0], (300, 2))
    cfg = RhcConfig(n_u=3, n_c=2, horizon_steps=4, frames_per_step=2, pointing="planned")
    plan = RecedingHorizonPlanner(PLATFORM, MOTION, SENSOR, cfg).plan(
        STATE, cloud, np.zeros(300), rng
    )
    summary = plan.summary()
    assert np.asarray(summary["pointing_offset_ne"]).shape == (4, 2)
    assert np.asarray(summary["gimbal_deg"]).shape == (4, 2)
    pitch = np.asarray(summary["gimbal_deg"])[:, 0]
    assert np.all((pitch >= -90.0 - 1e-9) & (pitch <= 30.0 + 1e-9))


def test_the_intercept_base_policy_sees_with_the_gimbal_within_reach():
    limits = GimbalLimits()
    n, e, yaw = np.zeros(3), np.zeros(3), np.zeros(3)
    near, far = np.array([0.0, 150.0]), np.array([0.0, 400.0])
    assert in_gimbal_view((limits, 200.0), n, e, yaw, 150.0, near).all()
    assert not in_gimbal_view((limits, 200.0), n, e, yaw, 150.0, far).any()
    ahead_only = GimbalLimits(yaw_min=-0.3, yaw_max=0.3)
    assert not in_gimbal_view((ahead_only, 200.0), n, e, yaw, 150.0, near).any()


@pytest.mark.slow
def test_fast_agrees_with_faithful_on_the_look_at_gimbal():
    """Algorithm 1 to the letter (``poses_of``: one posed sensor per look) and the fast search
    (``LookBatch``) see the same gimbal: the same expected costs within the two 3-sigma bounds."""
    state = PlatformState(0.0, 0.0, 0.0, 16.0, 150.0, (-math.pi / 2, 0.0))
    pts = np.random.default_rng(2).normal([120.0, 120.0], 10.0, (150, 2))
    controls = np.array([[0.34] * 3, [0.0] * 3, [-0.34] * 3])
    cfg = {"n_u": 3, "n_c": 3, "horizon_steps": 3, "frames_per_step": 2, "pointing": "look-at"}
    a = fast_against_faithful(PLATFORM, MOTION, SENSOR, cfg, state, pts, controls, 40, 12)
    assert np.all(np.abs(a.m_fast - a.m_ref) <= a.b_fast + a.b_ref)
    assert a.faithful.detected.mean() > 0.5  # the gimbal sees the target 170 m off


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ["quadrature", "boers"])
def test_the_predictive_runs_plan_with_the_gimbal(estimator):
    """The predictive re-evaluations of the chosen sequence see through the gimbal: straight on
    past a target 120 m abeam, the fixed nadir camera learns nothing and the gimbal much."""
    cloud = np.random.default_rng(5).normal([40.0, 120.0], 6.0, (200, 2))
    costs = {}
    for pointing in ("fixed", "look-at"):
        cfg = RhcConfig(
            n_u=1,
            n_c=3,
            horizon_steps=3,
            frames_per_step=2,
            pointing=pointing,
            estimator=estimator,
            predictive_runs=2,
        )
        plan = RecedingHorizonPlanner(PLATFORM, MOTION, SENSOR, cfg).plan(
            STATE, cloud, np.zeros(200), np.random.default_rng(4)
        )
        assert plan.predictive is not None and np.all(np.isfinite(plan.predictive))
        costs[pointing] = plan.predictive
    # separated by their 3-sigma bounds (section III-A)
    (m_fixed, m_gimbal), (b_fixed, b_gimbal) = cost_statistics(np.stack(list(costs.values())))
    assert m_gimbal + b_gimbal < m_fixed - b_fixed


def test_the_intercept_base_policy_sees_a_target_abeam_at_once_with_the_gimbal():
    track = np.tile([0.0, 150.0], (11, 1))  # a target standing 150 m abeam
    args = (np.zeros(1), np.zeros(1), np.zeros(1), 16.0, 150.0, track, 1.0, 0.34)
    fixed = time_to_view(CAM, *args)
    pointed = time_to_view(CAM, *args, gimbal=(GimbalLimits(), 200.0))
    assert pointed[0] == pytest.approx(0.25)  # the first test, a quarter step on
    assert fixed[0] > 2.0
