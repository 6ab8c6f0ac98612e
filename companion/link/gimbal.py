"""The companion's side of the MAVLink Gimbal Protocol v2: the gimbal's reported attitude in the
vehicle frame, the limits its manager announces, and the look-at pointing it is asked for.

Frames as the protocol defines them: pitch is relative to the horizon (positive up), yaw is
relative to the vehicle's heading ("vehicle frame": the earth frame turned to the heading) or to
north ("earth frame"), positive to the right. GIMBAL_DEVICE_ATTITUDE_STATUS says which by its
flags (YAW_IN_VEHICLE_FRAME / YAW_IN_EARTH_FRAME; older devices only YAW_LOCK: locked = earth).
Pure: the link sends and receives, these compute.
"""

from __future__ import annotations

import math
from typing import Any

from camera.gimbal import wrap_pi
from camera.pointing import GimbalLimits
from infotrack.quaternion import euler_from_quaternion

YAW_LOCK = 16  # GIMBAL_MANAGER_FLAGS_YAW_LOCK = GIMBAL_DEVICE_FLAGS_YAW_LOCK
YAW_IN_VEHICLE_FRAME = 32
YAW_IN_EARTH_FRAME = 64


def quaternion_to_euler(q: Any) -> tuple[float, float, float]:
    """Roll, pitch, yaw (ZYX, radians) of a rotation quaternion (w, x, y, z) as MAVLink sends it,
    normalised first; ValueError for one that is no rotation (zero, non-finite)."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(n) and n > 1e-6):
        raise ValueError(f"not a rotation quaternion: {tuple(q)}")
    return euler_from_quaternion((w / n, x / n, y / n, z / n))


def yaw_is_earth_frame(flags: int) -> bool:
    """Whether a gimbal attitude's yaw is from north (else from the vehicle's heading)."""
    if flags & YAW_IN_EARTH_FRAME:
        return True
    if flags & YAW_IN_VEHICLE_FRAME:
        return False
    return bool(flags & YAW_LOCK)  # devices before the frame flags: locked yaw is earth-fixed


def attitude_in_vehicle_frame(q: Any, flags: int, vehicle_yaw: float) -> tuple[float, float, float]:
    """A GIMBAL_DEVICE_ATTITUDE_STATUS attitude as roll, pitch (from the horizon) and yaw from
    the vehicle's heading, whichever frame the device reported it in."""
    roll, pitch, yaw = quaternion_to_euler(q)
    if yaw_is_earth_frame(flags):
        yaw -= vehicle_yaw
    return roll, pitch, wrap_pi(yaw)


GIMBAL_MESSAGES = (
    "GIMBAL_MANAGER_INFORMATION",
    "GIMBAL_MANAGER_STATUS",
    "GIMBAL_DEVICE_ATTITUDE_STATUS",
)


class GimbalReports:
    """What the autopilot's gimbal manager tells the link: its limits and device id
    (GIMBAL_MANAGER_INFORMATION), who controls it (GIMBAL_MANAGER_STATUS) and the attitude,
    put into ``poses`` (a ``PoseHistory``) in the vehicle frame on the autopilot's clock. A
    report that cannot be read (a bad quaternion, an earth-frame yaw before any aircraft
    attitude) is counted in ``counters`` and skipped."""

    def __init__(self, poses: Any, counters: Any) -> None:
        self.poses = poses
        self.counters = counters
        self.limits: GimbalLimits | None = None
        self.device_id = 0  # 0: any (until the manager names its device)
        self.primary_control: tuple[int, int] | None = None

    def on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        try:
            if kind == "GIMBAL_MANAGER_INFORMATION":
                self.limits = GimbalLimits.from_information(msg)
                self.device_id = int(msg.gimbal_device_id)
            elif kind == "GIMBAL_MANAGER_STATUS":
                self.primary_control = (msg.primary_control_sysid, msg.primary_control_compid)
            elif kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
                self._on_attitude(msg)
        except ValueError:
            self.counters[f"bad_{kind.lower()}"] += 1

    def _on_attitude(self, msg: Any) -> None:
        t = msg.time_boot_ms / 1000.0
        flags = int(msg.flags)
        vehicle_yaw = 0.0
        if yaw_is_earth_frame(flags):
            delta = float(getattr(msg, "delta_yaw", math.nan))
            if math.isfinite(delta):
                vehicle_yaw = delta
            else:
                at = self.poses.yaw_at(t)
                if at is None:
                    self.counters["gimbal_attitude_unplaced"] += 1
                    return
                vehicle_yaw = at
        roll, pitch, yaw = attitude_in_vehicle_frame(msg.q, flags, vehicle_yaw)
        if not self.poses.add_gimbal(t, roll, pitch, yaw):
            self.counters["bad_gimbal_device_attitude_status"] += 1


def send_pitchyaw(
    send: Any, mav: Any, target_system: int, device_id: int, pitch: float, yaw_vehicle: float
) -> bool:
    """GIMBAL_MANAGER_SET_PITCHYAW through ``send(fn, *args)``: pitch from the horizon, yaw from
    the heading (YAW_IN_VEHICLE_FRAME), rates unused (NaN); False for a non-finite angle."""
    if not (math.isfinite(pitch) and math.isfinite(yaw_vehicle)):
        return False
    nan = float("nan")
    send(
        mav.gimbal_manager_set_pitchyaw_send,
        target_system,
        1,
        YAW_IN_VEHICLE_FRAME,
        device_id,
        float(pitch),
        float(yaw_vehicle),
        nan,
        nan,
    )
    return True
