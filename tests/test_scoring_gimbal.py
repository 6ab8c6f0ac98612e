"""Scoring against truth with a gimballed camera: whether the target was in the footprint is
judged on the camera's attitude at that time (the simulator's gimbal in truth.jsonl), not on the
airframe's fixed mount; and a frame placed on a gimbal attitude records it."""

from __future__ import annotations

import math

import numpy as np

from camera.geometry import CameraModel, Pose
from camera.gimbal import GimbalAttitude
from companion.pipeline.scoring import score_run
from companion.pipeline.tracker_loop import FrameResult, frame_record


def _truth(t: float, gimbal: dict | None) -> dict:
    rec = {
        "time_s": t,
        "aircraft": {"position_ned": [0.0, 0.0, -150.0], "roll": 0.0, "pitch": 0.0, "yaw": 0.0},
        "target": {"position_ne": [150.0, 0.0]},  # 150 m ahead: 45 deg below the horizon
    }
    if gimbal is not None:
        rec["gimbal"] = gimbal
    return rec


def _steps() -> list[dict]:
    est = {"mean_ne": [150.0, 0.0], "cov_ne": [[1.0, 0.0], [0.0, 1.0]]}
    return [{"kind": "frame", "time_s": t, "used": 0, "estimate": est} for t in (0.0, 1.0)]


def test_in_footprint_follows_the_gimbal_in_truth():
    looking_ahead = {"pitch": -math.pi / 4, "yaw": 0.0}
    looking_down = {"pitch": -math.pi / 2, "yaw": 0.0}
    gimballed = CameraModel.from_config({"hfov_deg": 40.0, "gimbal": {}})
    fixed = CameraModel.from_config({"hfov_deg": 40.0})
    ahead = [_truth(t, looking_ahead) for t in (0.0, 0.5, 1.0)]
    down = [_truth(t, looking_down) for t in (0.0, 0.5, 1.0)]
    assert score_run(_steps(), ahead, gimballed)["fraction_time_target_in_footprint"] == 1.0
    assert score_run(_steps(), down, gimballed)["fraction_time_target_in_footprint"] == 0.0
    # a camera without a gimbal is its fixed mount whatever truth says
    assert score_run(_steps(), ahead, fixed)["fraction_time_target_in_footprint"] == 0.0


def test_a_frame_record_carries_the_gimbal_attitude_it_was_placed_on():
    res = FrameResult(
        time_s=1.0,
        detections=[],
        used=None,
        mean_ne=np.zeros(2),
        cov_ne=np.eye(2),
        entropy=1.0,
        update_ms=1.0,
        ground_ne=None,
    )
    pose = Pose(np.array([0.0, 0.0, -150.0]), 0.1, 0.0, 0.3)
    assert "gimbal" not in frame_record(res, 3, pose)
    rec = frame_record(res, 3, pose.with_gimbal(GimbalAttitude(-0.7, 0.4)))
    assert rec["gimbal"] == {"pitch": -0.7, "yaw": 0.4, "roll": 0.0}
    assert rec["pose"]["roll"] == 0.1 and rec["pose"]["yaw"] == 0.3  # the aircraft's own
