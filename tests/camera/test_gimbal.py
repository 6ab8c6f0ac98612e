"""The camera on a gimbal: a Pose's gimbal attitude sets the view; without one nothing changes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camera.geometry import CameraModel, Pose, euler_zyx
from camera.gimbal import GimbalAttitude, GimbalSpec
from infotrack.config import ConfigError

ALT = 100.0


def centre_ground(cam: CameraModel, pose: Pose) -> np.ndarray:
    """Where the optical axis meets the ground (north, east)."""
    centre = np.array([[(cam.width - 1) / 2.0, (cam.height - 1) / 2.0]])
    ground, ok = cam.back_project(pose, centre)
    assert bool(ok[0])
    return ground[0]


def test_nadir_gimbal_is_the_levelled_nadir_camera() -> None:
    levelled = CameraModel(stabilise="level")
    cam = CameraModel(gimbal=GimbalSpec())
    for roll, pitch, yaw in [(0.0, 0.0, 0.0), (0.4, 0.1, 1.0), (-0.6, -0.05, -2.5)]:
        pose = Pose([10.0, -5.0, -ALT], roll, pitch, yaw)
        on_gimbal = pose.with_gimbal(GimbalAttitude(-math.pi / 2, 0.0))
        r_level, c_level = levelled.world_to_camera(pose)
        r_gimbal, c_gimbal = cam.world_to_camera(on_gimbal)
        np.testing.assert_allclose(r_gimbal, r_level, atol=1e-12)
        np.testing.assert_array_equal(c_gimbal, c_level)


def test_without_a_gimbal_attitude_the_mount_is_unchanged() -> None:
    pose = Pose([0.0, 0.0, -ALT], 0.3, 0.05, 0.7)
    fixed = CameraModel(mount_rpy_rad=(0.1, 0.2, 0.3), gimbal=GimbalSpec())
    r, _ = fixed.world_to_camera(pose)
    np.testing.assert_array_equal(r, fixed.R_cam_body @ pose.body_to_ned().T)
    rolled = CameraModel(stabilise="roll")
    r, _ = rolled.world_to_camera(pose)
    np.testing.assert_array_equal(r, rolled.R_cam_body @ euler_zyx(0.0, 0.05, 0.7).T)
    assert pose.gimbal is None


def test_gimbal_yaw_in_the_vehicle_frame_turns_with_the_heading() -> None:
    cam = CameraModel(gimbal=GimbalSpec())
    look = GimbalAttitude(math.radians(-45.0), math.radians(90.0))  # 45 deg down, right wing
    north = Pose([0.0, 0.0, -ALT], 0.0, 0.0, 0.0, look)
    east = Pose([0.0, 0.0, -ALT], 0.0, 0.0, math.pi / 2, look)
    np.testing.assert_allclose(centre_ground(cam, north), [0.0, ALT], atol=1e-9)
    np.testing.assert_allclose(centre_ground(cam, east), [-ALT, 0.0], atol=1e-9)


def test_gimbal_yaw_in_the_earth_frame_ignores_the_heading_and_the_bank() -> None:
    cam = CameraModel(gimbal=GimbalSpec())
    locked = GimbalAttitude(math.radians(-45.0), math.radians(90.0), yaw_in_earth_frame=True)
    for roll, yaw in [(0.0, 0.0), (0.5, 1.2), (-0.4, -2.0)]:
        pose = Pose([0.0, 0.0, -ALT], roll, 0.05, yaw, locked)
        np.testing.assert_allclose(centre_ground(cam, pose), [0.0, ALT], atol=1e-9)
        assert locked.yaw_vehicle(yaw) == pytest.approx(
            math.remainder(math.pi / 2 - yaw, 2 * math.pi)
        )


def test_footprint_and_projection_use_the_gimbal() -> None:
    cam = CameraModel(gimbal=GimbalSpec(), hfov_rad=math.radians(40.0))
    ahead = Pose([0.0, 0.0, -ALT], 0.0, 0.0, 0.0, GimbalAttitude(math.radians(-60.0), 0.0))
    down = ahead.with_gimbal(GimbalAttitude(-math.pi / 2, 0.0))
    fp_ahead, fp_down = cam.footprint(ahead), cam.footprint(down)
    assert fp_ahead.polygon[:, 0].mean() > ALT * 0.4  # moved toward the nose
    assert abs(fp_down.polygon[:, 0].mean()) < 1e-6
    target = np.array([[ALT / math.tan(math.radians(60.0)), 0.0]])
    assert bool(cam.in_footprint(ahead, target)[0]) and not bool(cam.in_footprint(down, target)[0])
    px, visible = cam.project(ahead, target)
    assert bool(visible[0])
    np.testing.assert_allclose(px[0], [(cam.width - 1) / 2.0, (cam.height - 1) / 2.0], atol=1e-6)


def test_a_pitch_up_gimbal_sees_no_ground() -> None:
    cam = CameraModel(gimbal=GimbalSpec())
    up = Pose([0.0, 0.0, -ALT], 0.0, 0.0, 0.0, GimbalAttitude(math.radians(20.0), 0.0))
    assert cam.footprint(up).empty


def test_gimbal_config_keys() -> None:
    table = {"pitch_min_deg": -80, "yaw_max_deg": 90, "initial_pitch_deg": -70}
    cam = CameraModel.from_config({"gimbal": {**table, "initial_yaw_mode": "lock"}})
    assert cam.gimbal is not None
    assert cam.gimbal.pitch_min_rad == pytest.approx(math.radians(-80.0))
    assert cam.gimbal.yaw_max_rad == pytest.approx(math.radians(90.0))
    assert cam.gimbal.initial == GimbalAttitude(math.radians(-70.0), 0.0, True)
    assert CameraModel.from_config({"gimbal": {}}).gimbal == GimbalSpec()
    assert CameraModel.from_config({}).gimbal is None


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"gimbal": {"pitch_min_deg": 10.0, "pitch_max_deg": 0.0}}, "camera.gimbal.pitch_min_deg"),
        ({"gimbal": {"initial_pitch_deg": 45.0}}, "camera.gimbal.initial_pitch_deg"),
        (
            {"gimbal": {"yaw_max_deg": 30.0, "initial_yaw_deg": 60.0}},
            "camera.gimbal.initial_yaw_deg",
        ),
        ({"gimbal": {"tilt_deg": 1.0}}, "camera.gimbal.tilt_deg"),
        ({"gimbal": {"pitch_rate_max_dps": 0.0}}, "camera.gimbal.pitch_rate_max_dps"),
        ({"gimbal": {"initial_yaw_mode": "spin"}}, "camera.gimbal.initial_yaw_mode"),
        ({"gimbal": {}, "mount_pitch_deg": 8.0}, "camera.mount_pitch_deg"),
        ({"gimbal": 3}, "camera.gimbal"),
    ],
)
def test_gimbal_config_errors_name_the_key(table: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        CameraModel.from_config(table, "camera")
    assert f"'{key}'" in str(err.value)
    assert "\n" not in str(err.value)


def test_gimbal_attitude_rejects_non_finite_angles() -> None:
    with pytest.raises(ValueError):
        GimbalAttitude(math.nan, 0.0)


def test_every_gimbal_key_is_documented() -> None:
    from pathlib import Path

    from camera.gimbal import GIMBAL_FIELDS

    readme = (Path(__file__).resolve().parents[2] / "configs" / "README.md").read_text()
    start = readme.index("## `[camera.gimbal]`")
    section = readme[start : readme.index("\n## ", start + 1)]
    for f in GIMBAL_FIELDS:
        assert f"| `{f.name}` |" in section, f.name
