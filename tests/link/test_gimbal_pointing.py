"""`companion run`'s gimbal: a frame is placed on the gimbal attitude reported for its exposure
(or not at all), and the look-at pointing goes out over real UDP only while engaged, at its rate,
aimed at the estimate's mean and inside the gimbal's limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camera.geometry import CameraModel, Pose
from companion.link.pose_history import PoseHistory
from companion.live.gimbal_pointing import ATTITUDE_STATUS_HZ, LookAtPointing
from companion.pipeline.gimbal_pose import camera_pose
from companion.planning.aim import aim_point
from companion.tracking.particles import ParticleSet
from tests.link.conftest import until

GIMBAL = {"pitch_min_deg": -90.0, "pitch_max_deg": 0.0, "yaw_min_deg": -90.0, "yaw_max_deg": 90.0}


def _camera(gimbal=GIMBAL) -> CameraModel:
    return CameraModel.from_config({"hfov_deg": 60.0, **({"gimbal": gimbal} if gimbal else {})})


def test_a_frame_takes_the_gimbal_attitude_of_its_exposure_or_is_not_placed():
    poses, pose = PoseHistory(), Pose(np.array([0.0, 0.0, -150.0]), 0.1, 0.0, 0.5)
    assert camera_pose(poses, _camera(None), pose, 1.0) is pose  # no gimbal: the fixed mount
    cam = _camera()
    assert camera_pose(poses, cam, pose, 1.0) is None  # a gimbal and no report yet
    poses.add_gimbal(0.9, 0.0, -1.0, 0.2)
    poses.add_gimbal(1.1, 0.0, -0.8, 0.4)
    placed = camera_pose(poses, cam, pose, 1.0)
    assert placed.gimbal.pitch == pytest.approx(-0.9) and placed.gimbal.yaw == pytest.approx(0.3)
    assert not placed.gimbal.yaw_in_earth_frame
    # and the footprint follows the gimbal, not the airframe: looking 0.3 rad right of the nose
    centre = cam.back_project(placed, np.array([[cam.K[0, 2], cam.K[1, 2]]]))[0][0]
    bearing = math.atan2(centre[1], centre[0])
    assert bearing == pytest.approx(0.5 + 0.3, abs=1e-6)


def _nose_frame(link):
    """The latest pose's time, the aircraft's NED position and the unit vectors ahead
    and to the left of its nose on the ground."""
    t = until(link.poses.latest_time)
    sample = link.poses.sample(t)
    uav, heading = sample.pose.position_ned, sample.pose.yaw
    ahead = np.array([math.cos(heading), math.sin(heading)])
    left = np.array([math.sin(heading), -math.cos(heading)])
    return t, uav, ahead, left


def test_look_at_is_sent_only_while_engaged_at_its_rate_and_inside_the_limits(link_and_peer):
    link, peer = link_and_peer
    t, uav, ahead, left = _nose_frame(link)
    # the estimate 150 m ahead and 150 m left of the nose, on the ground
    mean = uav[:2] + 150.0 * ahead + 150.0 * left
    cloud = lambda centre: lambda: ParticleSet.equally_weighted(centre + np.zeros((50, 2)))  # noqa: E731
    link.request_gimbal(ATTITUDE_STATUS_HZ)
    pointing = LookAtPointing(link, _camera(), rate_dps=500.0, hz=5.0)
    assert not pointing.step(t, False, cloud(mean))  # advisory: nothing
    assert pointing.step(t, True, cloud(mean))
    assert not pointing.step(t + 0.1, True, cloud(mean))  # not due yet (5 Hz)
    m = until(lambda: peer.last.get("GIMBAL_MANAGER_SET_PITCHYAW"))
    horizontal = 150.0 * math.sqrt(2.0)
    assert m.pitch == pytest.approx(-math.atan2(-uav[2], horizontal), abs=0.02)
    assert m.yaw == pytest.approx(-math.pi / 4, abs=0.02)  # 45 deg left
    assert peer.received.count("GIMBAL_MANAGER_SET_PITCHYAW") == 1
    assert "COMMAND_LONG" in peer.received  # information and the attitude stream asked
    # a target behind: yaw clamped to the gimbal's 90 deg stop
    behind = uav[:2] - 200.0 * ahead + 10.0 * left
    assert pointing.step(t + 0.3, True, cloud(behind))
    until(lambda: peer.received.count("GIMBAL_MANAGER_SET_PITCHYAW") >= 2)
    assert peer.last["GIMBAL_MANAGER_SET_PITCHYAW"].yaw == pytest.approx(-math.pi / 2)


def test_look_at_aims_at_the_mass_within_reach_and_else_at_the_whole_cloud():
    uav = np.array([0.0, 0.0])
    near = np.array([[100.0, 0.0], [120.0, 20.0]])
    far = np.array([[900.0, 900.0], [1100.0, 700.0]])
    pts = np.vstack([near, far])
    w = np.array([0.3, 0.1, 0.3, 0.3])
    # within 300 m only the two near ones count, by their weights
    assert aim_point(pts, w, uav, 300.0) == pytest.approx((0.3 * near[0] + 0.1 * near[1]) / 0.4)
    # nothing within reach: the whole cloud's mean
    assert aim_point(pts, w, uav, 50.0) == pytest.approx(w @ pts / w.sum())
    # a tracked target (all mass near): the estimate's mean
    assert aim_point(near, w[:2], uav, 300.0) == pytest.approx(w[:2] @ near / 0.4)


def test_look_at_searches_the_densest_mass_not_the_empty_middle():
    """A spread cloud whose middle is empty (two roads' clusters, a ring that saw-nothing looks
    hollowed out): look-at aims into the mass, where a look can find the target."""
    rng = np.random.default_rng(0)
    uav = np.array([0.0, 0.0])
    heavy, light = rng.normal([100.0, 0.0], 5.0, (300, 2)), rng.normal([-100.0, 0.0], 5.0, (200, 2))
    x = np.vstack([heavy, light])
    aim = aim_point(x, np.ones(len(x)), uav, 300.0)
    assert np.linalg.norm(aim - heavy.mean(axis=0)) < 2.0  # the heavier cluster, not (20, 0)
    angle = rng.uniform(0.0, 2.0 * math.pi, 2000)
    ring = 150.0 * np.column_stack([np.cos(angle), np.sin(angle)])
    assert 120.0 < np.linalg.norm(aim_point(ring, np.ones(2000), uav, 400.0)) < 160.0  # on it
    # a tracked target, a cloud smaller than a cell: exactly the estimate's mean
    tracked = rng.normal([30.0, 40.0], 2.0, (1000, 2))
    assert aim_point(tracked, np.ones(1000), uav, 150.0) == pytest.approx(tracked.mean(axis=0))


def test_planned_pointing_aims_at_the_estimate_moved_by_the_plans_offset(link_and_peer):
    """gimbal_policy planned: the command looks at the aim point plus the plan's offset."""
    link, peer = link_and_peer
    t, uav, ahead, left = _nose_frame(link)
    mean = uav[:2] + 150.0 * ahead
    pointing = LookAtPointing(link, _camera(), rate_dps=500.0, hz=5.0)
    ps = ParticleSet.equally_weighted(mean + np.zeros((50, 2)))
    assert not pointing.step(t, False, lambda: ps, 150.0 * left)  # advisory: nothing
    assert pointing.step(t, True, lambda: ps, 150.0 * left)  # the plan: look 150 m left of it
    m = until(lambda: peer.last.get("GIMBAL_MANAGER_SET_PITCHYAW"))
    assert m.yaw == pytest.approx(-math.pi / 4, abs=0.02)  # 45 deg left, not straight ahead
    assert m.pitch == pytest.approx(-math.atan2(-uav[2], 150.0 * math.sqrt(2.0)), abs=0.02)
