"""The rollout heuristic beyond the horizon: vectorised footprint test and steps to view."""

import math

import numpy as np
import pytest

from camera.geometry import CameraModel, Pose
from companion.planning.terminal import footprint_centre_offset, time_to_view

NADIR = CameraModel(640, 480, hfov_rad=math.radians(24.0))
RIGHT = CameraModel(
    640, 480, hfov_rad=math.radians(60.0), mount_rpy_rad=(math.radians(-50.0), 0.0, 0.0)
)


@pytest.mark.parametrize("camera", [NADIR, RIGHT], ids=["nadir", "tilted"])
def test_vectorised_footprint_matches_the_camera_model(camera):
    rng = np.random.default_rng(4)
    c = 3000
    n, e = rng.uniform(-50, 50, c), rng.uniform(-50, 50, c)
    yaw, roll = rng.uniform(-math.pi, math.pi, c), rng.uniform(-0.5, 0.5, c)
    tgt = rng.uniform(-300, 300, (c, 2))
    fast = camera.in_footprint_level(n, e, yaw, roll, 150.0, tgt)
    ref = np.array(
        [
            camera.in_footprint(Pose(np.array([n[i], e[i], -150.0]), roll[i], 0.0, yaw[i]), tgt[i])[
                0
            ]
            for i in range(c)
        ]
    )
    assert fast.any() and not fast.all()
    np.testing.assert_array_equal(fast, ref)


def test_footprint_centre_offset():
    np.testing.assert_allclose(footprint_centre_offset(NADIR, 150.0), [0.0, 0.0], atol=1e-9)
    fwd, right = footprint_centre_offset(RIGHT, 150.0)
    assert fwd == pytest.approx(0.0, abs=1e-6)
    assert right == pytest.approx(150.0 * math.tan(math.radians(50.0)), rel=1e-6)


def _seconds(camera, yaw, track):
    state = (np.zeros(1), np.zeros(1), np.full(1, yaw))
    return float(time_to_view(camera, *state, 20.0, 150.0, track, 1.0, 0.2)[0])


def test_a_target_ahead_is_seen_sooner_than_one_behind():
    still = np.tile([300.0, 0.0], (61, 1))
    ahead = _seconds(NADIR, 0.0, still)
    behind = _seconds(NADIR, math.pi, still)
    assert 12.0 <= ahead <= 15.0  # 300 m at 20 m/s, the footprint reaching it about 1 s early
    assert behind > ahead + 10.0  # a half turn (about 16 s at 0.2 rad/s) first


def test_a_target_outrunning_the_aircraft_is_never_seen():
    track = np.stack([400.0 + 30.0 * np.arange(41), np.zeros(41)], axis=1)  # 30 m/s away
    assert _seconds(NADIR, 0.0, track) == math.inf


def test_a_head_on_pass_is_not_stepped_over():
    """Closing at 35 m/s the 48 m long footprint holds the target for about 1.4 s."""
    track = np.stack([300.0 - 15.0 * np.arange(41), np.zeros(41)], axis=1)
    assert _seconds(NADIR, 0.0, track) == pytest.approx((300.0 - 24.0) / 35.0, abs=0.3)


def test_the_tilted_camera_is_aimed_with_its_offset():
    """Pursuit aims the footprint, not the aircraft: a right-looking camera gets there too."""
    still = np.tile([400.0, 0.0], (81, 1))
    assert _seconds(RIGHT, 0.0, still) < math.inf
