"""Benchmark counting rules (camera.evaluate): frame classes, which detection is the target."""

from __future__ import annotations

import math

import numpy as np

from camera.classify import Detection
from camera.evaluate import FrameCase, Tally, bearing_ray, score_frame
from camera.geometry import CameraModel, Pose


def det(cam: CameraModel, px) -> Detection:
    c = np.asarray(px, float)
    return Detection(c, 100, 1.0, cam.bearing_of_pixel(c[None, :])[0])


def setup():
    cam = CameraModel()
    pose = Pose([0.0, 0.0, -150.0])
    return cam, pose


def corners_at(c, half=(10.0, 5.0)):
    hx, hy = half
    return np.array(
        [
            [c[0] - hx, c[1] - hy],
            [c[0] + hx, c[1] - hy],
            [c[0] + hx, c[1] + hy],
            [c[0] - hx, c[1] + hy],
        ]
    )


def test_full_frame_hit_miss_and_false_positive() -> None:
    cam, pose = setup()
    target, _ = cam.back_project(pose, np.array([[300.0, 200.0]]))
    case = FrameCase(pose, target[0], 0.0)
    centre = np.array([300.0, 200.0])
    t = Tally()
    assert (
        score_frame(t, cam, case, centre, corners_at(centre), [det(cam, [301.0, 200.5])]) == "full"
    )
    assert (t.full, t.found, t.true_detections, t.detections) == (1, 1, 1, 1)
    assert t.bearing_errors_rad[0] > 0.0 and t.bearing_errors_rad[0] < math.radians(0.1)
    # a detection far from the target is a false positive and the frame is a miss
    score_frame(t, cam, case, centre, corners_at(centre), [det(cam, [100.0, 100.0])])
    assert (t.full, t.found, t.true_detections, t.detections) == (2, 1, 1, 2)
    assert t.recall == 0.5 and t.precision == 0.5


def test_partial_and_absent_frames() -> None:
    cam, pose = setup()
    case = FrameCase(pose, np.zeros(2), 0.0)
    t = Tally()
    edge = np.array([5.0, 200.0])  # cut by the left border
    assert score_frame(t, cam, case, edge, corners_at(edge), [det(cam, [8.0, 201.0])]) == "partial"
    far = np.array([-100.0, 200.0])
    assert score_frame(t, cam, case, far, corners_at(far), [det(cam, [300.0, 300.0])]) == "absent"
    nan = np.full(2, np.nan)
    assert score_frame(t, cam, case, nan, np.full((4, 2), np.nan), []) == "absent"
    assert (t.partial, t.absent, t.full) == (1, 2, 0)
    assert t.true_detections == 1 and t.detections == 2  # partial hit counts, absent one is FP
    assert math.isnan(t.recall)


def test_bearing_ray_is_unit_and_on_axis_at_zero() -> None:
    r = bearing_ray(np.array([[0.0, 0.0], [0.3, -0.2]]))
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1.0)
    np.testing.assert_allclose(r[0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.arctan2(r[1, :2], r[1, 2]), [0.3, -0.2])
