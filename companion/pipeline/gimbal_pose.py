"""A frame's pose on the gimbal's attitude, shared by `companion run` and `companion replay`.

With a gimballed camera (``[camera.gimbal]``) a frame is placed on the attitude the gimbal had
at its exposure time: interpolated from the autopilot's reports in the pose history (the live
link's GIMBAL_DEVICE_ATTITUDE_STATUS, a log's), or given per frame (a recorded frames file). A
frame without one is not used: a guessed attitude would update the filter with the wrong
footprint."""

from __future__ import annotations

from typing import Any

from camera.geometry import CameraModel, Pose
from camera.gimbal import GimbalAttitude


def on_gimbal(
    camera: CameraModel, pose: Pose, attitude: tuple[float, float, float] | None
) -> Pose | None:
    """``pose`` on the gimbal ``attitude`` (roll, pitch from the horizon, yaw from the heading;
    radians) when the camera has a gimbal; None when it has one and the attitude is unknown."""
    if camera.gimbal is None:
        return pose
    if attitude is None:
        return None
    roll, pitch, yaw = attitude
    return pose.with_gimbal(GimbalAttitude(pitch, yaw, False, roll))


def camera_pose(poses: Any, camera: CameraModel, pose: Pose, t: float) -> Pose | None:
    """The pose a frame at ``t`` (s, autopilot clock) was taken with: the aircraft's, on the
    gimbal attitude ``poses`` (a ``PoseHistory``) interpolates at ``t`` when the camera has a
    gimbal (None when no report covers ``t``)."""
    if camera.gimbal is None:
        return pose
    return on_gimbal(camera, pose, poses.gimbal_at(t))
