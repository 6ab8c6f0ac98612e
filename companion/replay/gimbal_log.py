"""`companion replay` with a gimballed camera: the gimbal's attitude from the log.

A MAVLink ``.tlog`` holds the autopilot's GIMBAL_DEVICE_ATTITUDE_STATUS; they go into the pose
history through the live link's own ``GimbalReports`` (one parser: the quaternion, the yaw frame
flags, ``delta_yaw``), after the aircraft's attitude (an earth-frame yaw without ``delta_yaw``
is turned into the vehicle frame with it). An ArduPilot DataFlash ``.bin`` logs the mount as
``MNT`` (ArduPilot 4.x, degrees: ``Roll`` and ``Pitch`` from the horizon, ``YawB`` from the
vehicle's heading, ``YawE`` from north; NaN when the mount does not know). The stream is cleaned
(duplicates and backward stamps dropped) and shifted across autopilot reboots as the pose
streams are: its k-th clock restart is the log's k-th reboot (``companion/replay/reboots.py``).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from camera.geometry import CameraModel, Pose
from camera.gimbal import wrap_pi
from companion.link.gimbal import GimbalReports
from companion.link.pose_history import PoseHistory
from companion.pipeline.gimbal_pose import camera_pose, on_gimbal
from companion.replay.reboots import BootMap, epochs_of, restart_points

TLOG_GIMBAL = "GIMBAL_DEVICE_ATTITUDE_STATUS"
DATAFLASH_GIMBAL = "MNT"


class _OnReplayClock:
    """A logged GIMBAL_DEVICE_ATTITUDE_STATUS with its stamp moved onto the replay clock."""

    def __init__(self, msg: Any, time_s: float) -> None:
        self._msg = msg
        self.time_boot_ms = time_s * 1000.0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._msg, name)


@dataclass
class GimbalLog:
    """The gimbal attitudes a log holds, in log order, on their boot clock (s)."""

    t: list[float] = field(default_factory=list)
    messages: list[Any] = field(default_factory=list)  # tlog: the messages themselves
    mount: list[tuple[float, float, float, float]] = field(default_factory=list)  # DataFlash
    source: str | None = None  # what they are, for the summary

    def __len__(self) -> int:
        return len(self.t)

    def add_message(self, msg: Any) -> None:
        """A tlog's GIMBAL_DEVICE_ATTITUDE_STATUS."""
        self.t.append(msg.time_boot_ms / 1000.0)
        self.messages.append(msg)
        self.source = f"log {TLOG_GIMBAL}"

    def add_mount(self, msg: Any) -> None:
        """A DataFlash MNT record: roll, pitch, yaw from the heading, yaw from north (rad)."""
        pick = [getattr(msg, f, math.nan) for f in ("Roll", "Pitch", "YawB", "YawE")]
        roll, pitch, yaw_b, yaw_e = (math.radians(float(v)) for v in pick)
        self.t.append(msg.TimeUS * 1e-6)
        self.mount.append((roll, pitch, yaw_b, yaw_e))
        self.source = f"log {DATAFLASH_GIMBAL}"


def _epochs(t: np.ndarray, reboots: int) -> np.ndarray:
    """Each sample's boot: one more after each of the stream's own clock restarts (the
    ``JumpRule`` the pose streams are judged by), the k-th going with the log's k-th reboot;
    restarts beyond the log's reboots stay in its last boot."""
    starts = [i for i, _, _ in restart_points(t)][:reboots]
    return epochs_of(len(t), starts)


def _kept(t: np.ndarray, epoch: np.ndarray) -> np.ndarray:
    """Strictly increasing stamps within each boot: duplicates and stamps going back dropped."""
    keep = np.zeros(len(t), bool)
    for k in np.unique(epoch):
        last = -math.inf
        for i in np.flatnonzero(epoch == k):
            if math.isfinite(t[i]) and t[i] > last:
                keep[i] = True
                last = t[i]
    return keep


def add_gimbal_log(hist: PoseHistory, gimbal: GimbalLog, boots: BootMap) -> dict[str, int]:
    """Put the log's gimbal attitudes into ``hist`` (whose aircraft attitude is in already) on
    the replay clock; the counts for the summary."""
    counts: Counter = Counter()
    if not len(gimbal):
        return {}
    t = np.asarray(gimbal.t, float)
    epoch = _epochs(t, boots.count)
    keep = _kept(t, epoch)
    counts["gimbal_dropped"] = int((~keep).sum())
    on_clock = np.array([boots.line_time(int(e), ti) for e, ti in zip(epoch, t, strict=True)])
    reports = GimbalReports(hist, counts)
    for i in np.flatnonzero(keep):
        before = sum(counts.values())
        if gimbal.messages:
            reports.on_message(_OnReplayClock(gimbal.messages[i], float(on_clock[i])))
        else:
            _add_mount(hist, float(on_clock[i]), gimbal.mount[i], counts)
        if sum(counts.values()) == before:
            counts["gimbal_samples"] += 1
    return {k: int(v) for k, v in counts.items()}


def _add_mount(
    hist: PoseHistory, t: float, row: tuple[float, float, float, float], counts: Counter
) -> None:
    """One MNT attitude into the history in the vehicle frame (yaw from north made relative to
    the aircraft's heading when the mount gives no body-frame yaw)."""
    roll, pitch, yaw_b, yaw_e = row
    if not math.isfinite(roll):
        roll = 0.0  # a two-axis mount logs no roll
    yaw = yaw_b
    if not math.isfinite(yaw) and math.isfinite(yaw_e):
        heading = hist.yaw_at(t)
        if heading is None:
            counts["gimbal_attitude_unplaced"] += 1
            return
        yaw = yaw_e - heading
    if not hist.add_gimbal(t, roll, pitch, wrap_pi(yaw)):
        counts["bad_mnt"] += 1


def angle_field(parts: list[str], i: int) -> float:
    """Column ``i`` of a frames-file row as an angle (NaN when missing or unreadable)."""
    try:
        return float(parts[i])
    except (ValueError, IndexError):
        return math.nan


class FrameGimbal:
    """Where each replayed frame's gimbal attitude comes from: with ``[camera.gimbal]``, the
    log's reports (interpolated at the frame's time, as live), else the frames file's angles
    (the simulator's at the exposure); without one, none is needed. A frame with none is
    counted (``frames_no_gimbal``) and skipped, as `companion run` does."""

    def __init__(self, camera: CameraModel, poses: PoseHistory, frames: Any, log: GimbalLog):
        self.camera, self.poses, self.frames = camera, poses, frames
        self.no_gimbal = 0
        self.source: str | None = None
        if camera.gimbal is None:
            return
        if len(log):
            self.source = log.source
        elif getattr(frames, "gimbal", None) is not None:
            self.source = "frames file gimbal_pitch_rad,gimbal_yaw_rad"

    def pose(self, i: int, t: float, pose: Pose) -> Pose | None:
        """Frame ``i`` (at ``t`` on the replay clock) on its gimbal attitude; None: unknown."""
        if self.camera.gimbal is None:
            return pose
        if self.source is not None and self.source.startswith("frames file"):
            placed = on_gimbal(self.camera, pose, self.frames.gimbal_of(i))
        else:
            placed = camera_pose(self.poses, self.camera, pose, t)
        if placed is None:
            self.no_gimbal += 1
        return placed
