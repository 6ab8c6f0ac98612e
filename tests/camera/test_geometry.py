"""Camera geometry: round trips, analytic footprints, the bank effect, degenerate inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from camera.geometry import CameraModel, Pose, euler_zyx
from infotrack.config import ConfigError

RNG_SEED = 1234


def level(h: float = 150.0, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> Pose:
    return Pose(np.array([10.0, -20.0, -h]), roll, pitch, yaw)


def test_default_intrinsics_match_hfov() -> None:
    cam = CameraModel.from_config({})
    assert (cam.width, cam.height) == (640, 480)
    assert cam.hfov_rad == pytest.approx(math.radians(24.0), abs=1e-12)
    assert cam.K[0, 2] == pytest.approx(319.5)
    assert cam.K[1, 2] == pytest.approx(239.5)


def test_euler_matches_composition() -> None:
    r, p, y = 0.3, -0.2, 1.1
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(euler_zyx(r, p, y), rz @ ry @ rx, atol=1e-15)


def test_image_top_toward_nose_right_toward_right_wing() -> None:
    cam = CameraModel()
    pose = level(yaw=0.0)  # heading north
    ahead = pose.position_ned[:2] + np.array([10.0, 0.0])
    right = pose.position_ned[:2] + np.array([0.0, 10.0])
    px, vis = cam.project(pose, np.array([ahead, right]))
    assert vis.all()
    assert px[0, 1] < cam.K[1, 2]  # ahead is above the image centre
    assert px[1, 0] > cam.K[0, 2]  # east (right wing) is right of the centre


@settings(max_examples=60, deadline=None)
@given(
    h=st.floats(20.0, 500.0),
    roll=st.floats(-0.6, 0.6),
    pitch=st.floats(-0.3, 0.3),
    yaw=st.floats(-math.pi, math.pi),
    dist=st.sampled_from([None, [-0.12, 0.03, 0.001, -0.0005, 0.0]]),
)
def test_project_back_project_round_trip(h, roll, pitch, yaw, dist) -> None:
    cam = CameraModel(dist=dist)
    pose = Pose([3.0, 4.0, -h], roll, pitch, yaw)
    rng = np.random.default_rng(RNG_SEED)
    px = rng.uniform([-0.5, -0.5], [639.5, 479.5], size=(50, 2))
    ground, valid = cam.back_project(pose, px)
    assert valid.all()
    px2, vis = cam.project(pose, ground)
    assert vis.all()
    np.testing.assert_allclose(px2, px, atol=1e-6)
    # bearings of the ground points agree with the pixels' bearings
    ang, front = cam.predicted_bearing(pose, ground)
    assert front.all()
    np.testing.assert_allclose(ang, cam.bearing_of_pixel(px), atol=1e-9)


def test_pixel_ray_unit_and_through_point() -> None:
    cam = CameraModel()
    pose = level(roll=0.2, pitch=-0.1, yaw=2.0)
    px = np.array([[10.0, 400.0], [600.0, 30.0], [319.5, 239.5]])
    d = cam.pixel_ray(pose, px)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    pts = pose.position_ned + np.array([[40.0], [90.0], [7.0]]) * d  # points in the air too
    px2, vis = cam.project(pose, pts)
    assert vis.all()
    np.testing.assert_allclose(px2, px, atol=1e-9)
    behind = pose.position_ned - 10.0 * d
    px3, vis3 = cam.project(pose, behind)
    assert not vis3.any() and np.isnan(px3).all()


@pytest.mark.parametrize("h", [50.0, 150.0, 400.0])
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_level_footprint_half_width(h: float, yaw: float) -> None:
    cam = CameraModel()
    pose = level(h=h, yaw=yaw)
    fp = cam.footprint(pose)
    assert not fp.clipped and fp.polygon.shape == (4, 2)
    rel = fp.polygon - pose.position_ned[:2]
    c, s = math.cos(yaw), math.sin(yaw)
    along = rel @ np.array([c, s])
    across = rel @ np.array([-s, c])
    np.testing.assert_allclose(np.abs(across), h * math.tan(math.radians(12.0)), rtol=1e-12)
    np.testing.assert_allclose(np.abs(along), h * math.tan(cam.vfov_rad / 2), rtol=1e-12)
    assert fp.area_m2() == pytest.approx(
        4 * h**2 * math.tan(0.5 * cam.hfov_rad) * math.tan(0.5 * cam.vfov_rad)
    )


@pytest.mark.parametrize("roll_deg", [-30.0, -22.0, 10.0, 22.0, 30.0])
def test_bank_moves_footprint_to_outside_of_turn(roll_deg: float) -> None:
    cam = CameraModel()
    h, yaw = 150.0, 0.4
    phi = math.radians(roll_deg)
    pose = level(h=h, roll=phi, yaw=yaw)
    fp = cam.footprint(pose)
    assert not fp.clipped
    c, s = math.cos(yaw), math.sin(yaw)
    right = np.array([-s, c])  # right-wing direction on the ground
    # the optical-axis point (footprint centre) moves h tan(phi) across track ...
    centre, ok = cam.back_project(pose, cam.K[:2, 2][None, :])
    assert ok.all()
    offset = (centre[0] - pose.position_ned[:2]) @ right
    assert abs(offset) == pytest.approx(h * math.tan(abs(phi)), rel=1e-12)
    # ... and the lateral footprint edges are at h tan(+-beta/2 - phi) (closed form)
    across = (fp.polygon - pose.position_ned[:2]) @ right
    beta = cam.hfov_rad
    assert across.min() == pytest.approx(h * math.tan(-beta / 2 - phi), rel=1e-12)
    assert across.max() == pytest.approx(h * math.tan(beta / 2 - phi), rel=1e-12)
    # outside of the turn: a coordinated turn with roll phi turns toward the lower wing, so the
    # centre of the turn lies on the side of sign(phi); the footprint centre is farther from it.
    radius = 25.0**2 / (9.81 * math.tan(abs(phi)))
    turn_centre = pose.position_ned[:2] + math.copysign(radius, phi) * right
    assert np.linalg.norm(centre[0] - turn_centre) > radius + 0.9 * h * math.tan(abs(phi))


def test_in_footprint_agrees_with_polygon_and_projection() -> None:
    cam = CameraModel()
    pose = level(h=120.0, roll=0.3, pitch=0.1, yaw=1.0)
    rng = np.random.default_rng(RNG_SEED)
    pts = pose.position_ned[:2] + rng.uniform(-200, 200, size=(4000, 2))
    inside = cam.in_footprint(pose, pts)
    _, vis = cam.project(pose, pts)
    np.testing.assert_array_equal(inside, vis)  # well within range: same definition
    from matplotlib.path import Path

    poly = Path(cam.footprint(pose).polygon)
    np.testing.assert_array_equal(poly.contains_points(pts), inside)
    assert 50 < inside.sum() < 3900


def test_in_footprint_fast_path_matches_reference() -> None:
    """The linear-inequality fast path agrees with the reference (project + range) on points
    near the image border too."""
    cam = CameraModel(footprint_max_range_m=60.0)
    pose = level(h=90.0, roll=-0.4, pitch=0.05, yaw=-1.0)
    rng = np.random.default_rng(RNG_SEED)
    pts = pose.position_ned[:2] + rng.uniform(-150, 150, size=(5000, 2))
    edge = cam.back_project(pose, rng.uniform(-1.0, 1.0, (500, 2)) + np.array([639.5, 479.5]))[0]
    pts = np.vstack([pts, edge])
    _, vis = cam.project(pose, pts)
    in_range = np.linalg.norm(pts - pose.position_ned[:2], axis=1) <= 60.0
    inside = cam.in_footprint(pose, pts)
    np.testing.assert_array_equal(inside, vis & in_range)
    assert inside.any() and (vis & ~in_range).any()


def test_horizon_in_view_gives_clipped_bounded_footprint() -> None:
    cam = CameraModel(footprint_max_range_m=1500.0)
    pose = level(h=150.0, roll=math.radians(80.0))
    fp = cam.footprint(pose)
    assert fp.clipped and len(fp.polygon) >= 3
    dist = np.linalg.norm(fp.polygon - pose.position_ned[:2], axis=1)
    assert dist.max() <= 1500.0 + 1e-6
    # points in the polygon interior are in the footprint, points beyond the range are not
    centre = fp.polygon.mean(axis=0)
    assert cam.in_footprint(pose, centre[None, :]).all()
    far = pose.position_ned[:2] + np.array([[0.0, -1600.0]])
    assert cam.project(pose, far)[1].all() and not cam.in_footprint(pose, far).any()


def test_camera_looking_at_sky_has_empty_footprint() -> None:
    cam = CameraModel()
    pose = level(h=150.0, roll=math.pi - 0.1)  # inverted: looks up
    fp = cam.footprint(pose)
    assert fp.empty and fp.clipped and fp.area_m2() == 0.0
    ground, valid = cam.back_project(pose, np.array([[319.5, 239.5], [0.0, 0.0]]))
    assert not valid.any() and np.isnan(ground).all()
    assert not cam.in_footprint(pose, np.array([[0.0, 0.0]])).any()


@pytest.mark.parametrize("h", [0.0, -5.0])
def test_camera_at_or_below_ground(h: float) -> None:
    cam = CameraModel()
    pose = level(h=h)
    assert cam.footprint(pose).empty
    assert not cam.back_project(pose, np.array([[319.5, 239.5]]))[1].any()
    assert not cam.in_footprint(pose, np.array([[10.0, -20.0]])).any()


@pytest.mark.parametrize(
    "kwargs", [{"roll": math.nan}, {"yaw": math.inf}, {"position_ned": [0.0, math.nan, -100.0]}]
)
def test_nan_pose_is_rejected(kwargs) -> None:
    args = {"position_ned": [0.0, 0.0, -100.0], "roll": 0.0, "pitch": 0.0, "yaw": 0.0} | kwargs
    with pytest.raises(ValueError, match="non-finite"):
        Pose(**args)


def test_bad_shapes_are_rejected() -> None:
    cam = CameraModel()
    with pytest.raises(ValueError, match="points"):
        cam.project(level(), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="position_ned"):
        Pose([1.0, 2.0])


def test_mount_pitch_tilts_toward_nose() -> None:
    cam = CameraModel.from_config({"mount_pitch_deg": 30.0})
    pose = level(h=100.0, yaw=0.0)
    centre, ok = cam.back_project(pose, cam.K[:2, 2][None, :])
    assert ok.all()
    np.testing.assert_allclose(
        centre[0] - pose.position_ned[:2], [100.0 * math.tan(math.radians(30.0)), 0.0], atol=1e-9
    )


def test_mount_roll_equals_aircraft_roll() -> None:
    a = CameraModel.from_config({"mount_roll_deg": 15.0})
    b = CameraModel()
    pa, pb = level(yaw=0.3), level(roll=math.radians(15.0), yaw=0.3)
    np.testing.assert_allclose(a.footprint(pa).polygon, b.footprint(pb).polygon, atol=1e-9)


def test_full_intrinsics_and_distortion_from_config() -> None:
    cam = CameraModel.from_config(
        {"fx_px": 800.0, "cx_px": 300.0, "cy_px": 250.0, "distortion": [-0.2, 0.05, 0, 0, 0]}
    )
    assert cam.K[1, 1] == 800.0 and cam.dist.size == 5
    pose = level(h=100.0)
    px = np.array([[5.0, 7.0], [600.0, 400.0], [300.0, 250.0]])
    ground, _ = cam.back_project(pose, px)
    np.testing.assert_allclose(cam.project(pose, ground)[0], px, atol=1e-6)
    fp = cam.footprint(pose)
    assert len(fp.polygon) > 4 and not fp.clipped  # a sampled border


@pytest.mark.parametrize(
    "table, match",
    [
        ({"hfov_deg": 0.0}, "camera.hfov_deg"),
        ({"width_px": 640.5}, "camera.width_px"),
        ({"fov": 24}, "unknown key 'camera.fov'"),
        ({"cx_px": 300.0}, "camera.cx_px"),
        ({"distortion": [0.1, 0.2]}, "camera.distortion"),
        ({"distortion": [0.1, 0.2, "x", 0.0]}, "camera.distortion"),
        ({"rate_hz": 0}, "camera.rate_hz"),
    ],
)
def test_config_errors_name_the_key(table, match) -> None:
    with pytest.raises(ConfigError, match=match):
        CameraModel.from_config(table)


@pytest.mark.parametrize("dist", [None, [-0.1, 0.02, 0.0, 0.0, 0.0]])
@pytest.mark.parametrize("h", [120.0, -3.0])
def test_bearing_in_footprint_agrees_with_separate_calls(dist, h) -> None:
    cam = CameraModel(dist=dist, footprint_max_range_m=70.0)
    pose = level(h=h, roll=0.35, pitch=-0.05, yaw=2.2)
    rng = np.random.default_rng(RNG_SEED)
    pts = pose.position_ned[:2] + rng.uniform(-150, 150, size=(3000, 2))
    angles, inside = cam.bearing_in_footprint(pose, pts)
    ref_angles, _ = cam.predicted_bearing(pose, pts)
    np.testing.assert_array_equal(inside, cam.in_footprint(pose, pts))
    np.testing.assert_allclose(angles, ref_angles, atol=1e-14)
    # the (N, 2) ground fast path agrees with the general (N, 3) path
    pts3 = np.column_stack([pts, np.zeros(len(pts))])
    np.testing.assert_allclose(cam.predicted_bearing(pose, pts3)[0], ref_angles, atol=1e-12)
    assert inside.any() == (h > 0)


def test_viewing_range_is_the_slant_range_along_the_optical_axis():
    pose = Pose(np.array([0.0, 0.0, -150.0]), 0.0, 0.0, 0.3)
    nadir = CameraModel(640, 480, hfov_rad=math.radians(40.0))
    assert nadir.viewing_range(pose) == pytest.approx(150.0)
    tilted = CameraModel(
        640, 480, hfov_rad=math.radians(40.0), mount_rpy_rad=(math.radians(-50.0), 0.0, 0.0)
    )
    assert tilted.viewing_range(pose) == pytest.approx(150.0 / math.cos(math.radians(50.0)))
    level = CameraModel(640, 480, mount_rpy_rad=(0.0, math.radians(90.0), 0.0))  # at the horizon
    assert level.viewing_range(pose) is None


@pytest.mark.parametrize("roll_deg", [-30.0, 22.0])
def test_levelling_mount_keeps_the_footprint_under_a_banked_aircraft(roll_deg: float) -> None:
    fixed, level_cam = CameraModel(), CameraModel(stabilise="level")
    roll_only = CameraModel(stabilise="roll")
    banked = level(h=150.0, roll=math.radians(roll_deg), pitch=0.08, yaw=0.4)
    flat = level(h=150.0, yaw=0.4)
    np.testing.assert_allclose(level_cam.footprint(banked).polygon, fixed.footprint(flat).polygon)
    # a roll-only mount keeps the pitch: the footprint is the fixed camera's at zero roll
    pitched = level(h=150.0, pitch=0.08, yaw=0.4)
    np.testing.assert_allclose(
        roll_only.footprint(banked).polygon, fixed.footprint(pitched).polygon, atol=1e-9
    )
    # the fixed camera's footprint does move (the test above would pass for any camera otherwise)
    moved = fixed.footprint(banked).polygon.mean(axis=0) - fixed.footprint(flat).polygon.mean(0)
    assert np.linalg.norm(moved) > 0.5 * 150.0 * math.tan(math.radians(abs(roll_deg)))


def test_levelling_mount_many_pose_footprint_agrees_with_single_pose() -> None:
    cam = CameraModel(hfov_rad=math.radians(60.0), stabilise="level")
    rng = np.random.default_rng(4)
    n = 400
    north, east = rng.uniform(-50, 50, n), rng.uniform(-50, 50, n)
    yaw, roll = rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.6, 0.6, n)
    pts = np.column_stack([north, east]) + rng.uniform(-90, 90, (n, 2))
    many = cam.in_footprint_level(north, east, yaw, roll, 120.0, pts)
    one = [
        cam.in_footprint(Pose([north[i], east[i], -120.0], roll[i], 0.0, yaw[i]), pts[i][None])[0]
        for i in range(n)
    ]
    np.testing.assert_array_equal(many, one)
    assert 0.2 < many.mean() < 0.8  # both outcomes exercised


def test_stabilise_from_config_and_its_errors() -> None:
    assert CameraModel.from_config({"stabilise": "level"}).stabilise == "level"
    assert CameraModel.from_config(None).stabilise == "none"
    with pytest.raises(ConfigError, match=r"camera\.stabilise"):
        CameraModel.from_config({"stabilise": "gyro"})
