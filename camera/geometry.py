"""Geometry of a pinhole camera fixed to a (banking) aircraft over flat ground.

Frames (docs/architecture.md): world NED with the ground at z = 0; body FRD; camera as OpenCV (x
right, y down, z along the optical axis). The aircraft attitude is ZYX Euler (yaw, pitch, roll) of
body relative to NED. The mount rotation body -> camera is, at zero mount angles, "straight down,
image top toward the nose": camera z = body z, camera x = body y (right wing), camera y = -body x.
Non-zero ``mount_roll/pitch/yaw`` rotate the camera like a gimbal in body axes (ZYX): a positive
mount roll tilts the view like a positive aircraft roll (toward the left wing), a positive mount
pitch tilts the optical axis toward the nose.

``stabilise`` models a levelling mount (a roll or roll-pitch stabilising gimbal): "roll" removes
the aircraft's roll from the camera attitude, "level" its roll and pitch, so the footprint no
longer swings to the outside of a turn; "none" (the paper's fixed camera) keeps the full attitude.
The mount angles then apply to the levelled frame (heading-aligned, down).

Gimbal (``camera.gimbal``): a ``Pose`` may carry the camera's ``GimbalAttitude`` at that instant;
the camera attitude is then the gimbal's, whatever ``stabilise`` says (the mount's frame is the
gimbal frame pitched up 90 deg: pitch -90 deg, yaw 0 is the zero-mount nadir view, and a camera
with a ``[camera.gimbal]`` table keeps zero mount angles). ``gimbal=None``: the mounts above.

Pixels: OpenCV convention, pixel (u, v) has its centre at integer coordinates, so the image covers
u in [-0.5, W - 0.5], v in [-0.5, H - 0.5]; the default principal point is ((W-1)/2, (H-1)/2) and
the default focal length gives exactly ``hfov`` across the full image width.

Footprint (the sensor footprint F(y) of eq. 18): ``CameraModel.footprint``, the polygon built by
``camera.footprint``; ``in_footprint`` uses the same definition (in image, in front, within
``footprint_max_range_m`` horizontal distance), with lens distortion through the exact model.

A pose with a NaN or infinite value is rejected by ``Pose`` with a ValueError.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from camera.footprint import Footprint, ground_footprint
from camera.gimbal import GimbalAttitude, GimbalSpec
from infotrack.config import ConfigError, Field, read_table

STABILISE = ("none", "roll", "level")

CAMERA_FIELDS: tuple[Field, ...] = (
    Field("width_px", int, 640, lo=16, hi=8192, doc="image width"),
    Field("height_px", int, 480, lo=16, hi=8192, doc="image height"),
    Field(
        "hfov_deg",
        float,
        24.0,
        lo=0.5,
        hi=170.0,
        doc="horizontal field of view across the full width (the paper's beta); ignored if fx_px",
    ),
    Field("fx_px", float, None, lo=1.0, doc="focal length in pixels (optional, overrides hfov)"),
    Field("fy_px", float, None, lo=1.0, doc="vertical focal length (optional; default fx)"),
    Field("cx_px", float, None, doc="principal point u (optional; default (width-1)/2)"),
    Field("cy_px", float, None, doc="principal point v (optional; default (height-1)/2)"),
    Field(
        "distortion",
        list,
        None,
        doc="OpenCV distortion coefficients [k1, k2, p1, p2(, k3(, k4, k5, k6))] (optional)",
    ),
    Field("mount_roll_deg", float, 0.0, lo=-180.0, hi=180.0, doc="mount roll about body x"),
    Field("mount_pitch_deg", float, 0.0, lo=-90.0, hi=90.0, doc="mount pitch (+ toward nose)"),
    Field("mount_yaw_deg", float, 0.0, lo=-180.0, hi=180.0, doc="mount yaw about body z"),
    Field(
        "stabilise",
        str,
        "none",
        choices=STABILISE,
        doc="levelling mount: none (fixed to the airframe, the paper's), roll or level "
        "(roll and pitch removed from the camera attitude)",
    ),
    Field("rate_hz", float, 10.0, lo=0.0, hi=240.0, lo_open=True, doc="frame rate"),
    Field(
        "gimbal", dict, None, doc="a two-axis gimbal (camera.gimbal.GIMBAL_FIELDS; off if absent)"
    ),
    Field(
        "footprint_max_range_m",
        float,
        2000.0,
        lo=1.0,
        doc="footprint limited to this horizontal distance from the point below the camera",
    ),
)

# body -> camera at zero mount angles: x_c = y_b, y_c = -x_b, z_c = z_b
_R_CB0 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
# the mount's frame in the gimbal frame: the gimbal frame pitched up by 90 deg (Ry(pi/2))
_R_GIMBAL_MOUNT = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def euler_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix (3, 3) of ZYX Euler angles: maps body vectors to the reference frame."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def gimbal_mount_bases(pitch: np.ndarray, yaw_earth: np.ndarray) -> np.ndarray:
    """``CameraModel.mount_base`` (P, 3, 3) of many gimbal attitudes at once (roll 0 from the
    horizon, as the planner models a two-axis gimbal): pitch from the horizon and yaw from north,
    arrays (P,); the frame the mount sits in -> NED."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw_earth), np.sin(yaw_earth)
    zero = np.zeros_like(cp)
    gimbal_to_ned = np.stack(  # euler_zyx(0, pitch, yaw)
        [
            np.stack([cy * cp, -sy, cy * sp], axis=-1),
            np.stack([sy * cp, cy, sy * sp], axis=-1),
            np.stack([-sp, zero, cp], axis=-1),
        ],
        axis=-2,
    )
    return gimbal_to_ned @ _R_GIMBAL_MOUNT


@dataclass(frozen=True, eq=False)
class Pose:
    """Aircraft pose: NED position (m; altitude above ground = -z) and FRD attitude (rad, ZYX);
    ``gimbal``: the camera's gimbal attitude at that instant (None: the fixed mount)."""

    position_ned: np.ndarray
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    gimbal: GimbalAttitude | None = None

    def __post_init__(self) -> None:
        p = np.asarray(self.position_ned, float).reshape(-1).copy()
        if p.shape != (3,):
            raise ValueError(f"Pose.position_ned: expected 3 values, got {p.shape[0]}")
        p.flags.writeable = False
        object.__setattr__(self, "position_ned", p)
        for name in ("roll", "pitch", "yaw"):
            object.__setattr__(self, name, float(getattr(self, name)))
        values = (*p, self.roll, self.pitch, self.yaw)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(
                f"Pose: non-finite value (position_ned={p.tolist()}, roll={self.roll}, "
                f"pitch={self.pitch}, yaw={self.yaw})"
            )

    @property
    def altitude_m(self) -> float:
        """Height above the flat ground (z = 0)."""
        return -float(self.position_ned[2])

    def body_to_ned(self) -> np.ndarray:
        """Rotation (3, 3) body FRD -> NED."""
        return euler_zyx(self.roll, self.pitch, self.yaw)

    def with_gimbal(self, gimbal: GimbalAttitude | None) -> Pose:
        """The same aircraft pose with the camera on this gimbal attitude."""
        return Pose(self.position_ned, self.roll, self.pitch, self.yaw, gimbal)


def _as_points3(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, float)
    if p.ndim == 1:
        p = p.reshape(1, -1)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"points: expected shape (N, 2) or (N, 3), got {p.shape}")
    if p.shape[1] == 2:
        p = np.hstack([p, np.zeros((len(p), 1))])
    return p


def _as_pixels(pixels: np.ndarray) -> np.ndarray:
    px = np.asarray(pixels, float)
    if px.ndim == 1:
        px = px.reshape(1, -1)
    if px.ndim != 2 or px.shape[1] != 2:
        raise ValueError(f"pixels: expected shape (N, 2), got {px.shape}")
    return px


class CameraModel:
    """Pinhole camera (optional OpenCV distortion) on a fixed mount; all methods are vectorised."""

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        K: np.ndarray | None = None,
        dist: np.ndarray | None = None,
        *,
        hfov_rad: float = math.radians(24.0),
        mount_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
        rate_hz: float = 10.0,
        footprint_max_range_m: float = 2000.0,
        stabilise: str = "none",
        gimbal: GimbalSpec | None = None,
    ) -> None:
        if stabilise not in STABILISE:
            raise ValueError(f"stabilise: expected one of {STABILISE}, got {stabilise!r}")
        self.stabilise = stabilise
        self.gimbal = gimbal  # the gimbal's limits (the simulator moves it); None: no gimbal
        self.width = int(width)
        self.height = int(height)
        if K is None:
            fx = (self.width / 2.0) / math.tan(hfov_rad / 2.0)
            K = np.array(
                [[fx, 0.0, (self.width - 1) / 2.0], [0.0, fx, (self.height - 1) / 2.0], [0, 0, 1]]
            )
        self.K = np.asarray(K, float).reshape(3, 3)
        self.K_inv = np.linalg.inv(self.K)
        d = np.zeros(0) if dist is None else np.asarray(dist, float).reshape(-1)
        if d.size not in (0, 4, 5, 8):
            raise ValueError(f"dist: expected 4, 5 or 8 coefficients, got {d.size}")
        self.dist = d if np.any(d != 0.0) else np.zeros(0)
        self.mount_rpy_rad = tuple(float(a) for a in mount_rpy_rad)
        self.R_cam_body = _R_CB0 @ euler_zyx(*self.mount_rpy_rad).T
        self.rate_hz = float(rate_hz)
        self.footprint_max_range_m = float(footprint_max_range_m)
        # normalised (undistorted) image border, in order TL, TR, BR, BL, and its max radius
        w, h = self.width - 0.5, self.height - 0.5
        n_edge = 2 if self.dist.size == 0 else 33
        t = np.linspace(0.0, 1.0, n_edge)[:-1]
        border = np.vstack(
            [
                np.column_stack([-0.5 + t * (w + 0.5), np.full_like(t, -0.5)]),
                np.column_stack([np.full_like(t, w), -0.5 + t * (h + 0.5)]),
                np.column_stack([w - t * (w + 0.5), np.full_like(t, h)]),
                np.column_stack([np.full_like(t, -0.5), h - t * (h + 0.5)]),
            ]
        )
        self.border_px = border
        self._border_norm = self.undistort_normalized(border)
        self._r2_max = 1.05 * float(np.max(np.sum(self._border_norm**2, axis=1)))

    # ---- construction -------------------------------------------------------------------------
    @classmethod
    def from_config(cls, table: Mapping[str, Any] | None, where: str = "camera") -> CameraModel:
        """Build from the scenario's ``[camera]`` table (keys: CAMERA_FIELDS)."""
        cfg = read_table(table, CAMERA_FIELDS, where)
        w, h = cfg["width_px"], cfg["height_px"]
        K = None
        if cfg["fx_px"] is not None:
            fx = cfg["fx_px"]
            fy = cfg["fy_px"] if cfg["fy_px"] is not None else fx
            cx = cfg["cx_px"] if cfg["cx_px"] is not None else (w - 1) / 2.0
            cy = cfg["cy_px"] if cfg["cy_px"] is not None else (h - 1) / 2.0
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        else:
            for key in ("fy_px", "cx_px", "cy_px"):
                if cfg[key] is not None:
                    raise ConfigError(f"key '{where}.{key}': needs '{where}.fx_px' as well")
        dist = None
        if cfg["distortion"] is not None:
            d = cfg["distortion"]
            ok = len(d) in (4, 5, 8) and all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                for x in d
            )
            if not ok:
                raise ConfigError(
                    f"key '{where}.distortion': expected 4, 5 or 8 finite numbers, got {d!r}"
                )
            dist = np.asarray(d, float)
        gimbal = None
        if cfg["gimbal"] is not None:
            gimbal = GimbalSpec.from_config(cfg["gimbal"], f"{where}.gimbal")
            for key in ("mount_roll_deg", "mount_pitch_deg", "mount_yaw_deg"):
                if cfg[key] != 0.0:
                    raise ConfigError(
                        f"key '{where}.{key}': must be 0 with '{where}.gimbal' (the gimbal "
                        "sets the camera attitude)"
                    )
        return cls(
            w,
            h,
            K,
            dist,
            hfov_rad=math.radians(cfg["hfov_deg"]),
            mount_rpy_rad=(
                math.radians(cfg["mount_roll_deg"]),
                math.radians(cfg["mount_pitch_deg"]),
                math.radians(cfg["mount_yaw_deg"]),
            ),
            rate_hz=cfg["rate_hz"],
            footprint_max_range_m=cfg["footprint_max_range_m"],
            stabilise=cfg["stabilise"],
            gimbal=gimbal,
        )

    @property
    def hfov_rad(self) -> float:
        """Horizontal field of view across the full width (undistorted pinhole)."""
        fx, cx = self.K[0, 0], self.K[0, 2]
        return math.atan((cx + 0.5) / fx) + math.atan((self.width - 0.5 - cx) / fx)

    @property
    def vfov_rad(self) -> float:
        fy, cy = self.K[1, 1], self.K[1, 2]
        return math.atan((cy + 0.5) / fy) + math.atan((self.height - 0.5 - cy) / fy)

    # ---- lens ---------------------------------------------------------------------------------
    def distort_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Apply the OpenCV distortion model to normalised coordinates (N, 2)."""
        if self.dist.size == 0:
            return xy
        d = np.zeros(8)
        d[: self.dist.size] = self.dist
        k1, k2, p1, p2, k3, k4, k5, k6 = d
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.column_stack([xd, yd])

    def undistort_normalized(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> undistorted normalised coordinates (N, 2) (x_c/z_c, y_c/z_c)."""
        px = _as_pixels(pixels)
        if self.dist.size == 0:
            return (px - self.K[:2, 2]) @ self.K_inv[:2, :2].T
        target = (px - self.K[:2, 2]) @ self.K_inv[:2, :2].T  # distorted normalised
        # OpenCV's initial guess (its fixed-point iteration), then Newton steps to ~1e-12
        xy = cv2.undistortPoints(px.reshape(-1, 1, 2), self.K, self.dist).reshape(-1, 2)
        xy = xy.astype(float)
        eps = 1e-7
        for _ in range(6):
            f = self.distort_normalized(xy) - target
            jx = (self.distort_normalized(xy + np.array([eps, 0.0])) - target - f) / eps
            jy = (self.distort_normalized(xy + np.array([0.0, eps])) - target - f) / eps
            det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
            with np.errstate(divide="ignore", invalid="ignore"):
                dx = (f[:, 0] * jy[:, 1] - jy[:, 0] * f[:, 1]) / det
                dy = (jx[:, 0] * f[:, 1] - f[:, 0] * jx[:, 1]) / det
            xy = xy - np.column_stack([dx, dy])
            if np.nanmax(np.abs(f), initial=0.0) < 1e-13:
                break
        return xy

    def normalized_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (N, 2) -> pixels (N, 2) (distortion applied)."""
        xd = self.distort_normalized(xy)
        K = self.K
        return np.column_stack(
            [K[0, 0] * xd[:, 0] + K[0, 1] * xd[:, 1] + K[0, 2], K[1, 1] * xd[:, 1] + K[1, 2]]
        )

    # ---- pose ---------------------------------------------------------------------------------
    def world_to_camera(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), C (3,)) with x_cam = R @ (x_world - C)."""
        return self.R_cam_body @ self.mount_base(pose).T, pose.position_ned

    def mount_base(self, pose: Pose) -> np.ndarray:
        """Rotation (3, 3) of the frame the mount sits in -> NED: the body, or for a
        stabilising mount the body with its roll (and for "level" its pitch) taken out, or for a
        pose with a gimbal attitude the gimbal frame pitched up by 90 deg."""
        if pose.gimbal is not None:
            g = pose.gimbal  # the gimbal frame (x along the optical axis) is ZYX (earth yaw, p, r)
            return euler_zyx(g.roll, g.pitch, g.yaw_earth(pose.yaw)) @ _R_GIMBAL_MOUNT
        if self.stabilise == "none":
            return pose.body_to_ned()
        pitch = 0.0 if self.stabilise == "level" else pose.pitch
        return euler_zyx(0.0, pitch, pose.yaw)

    def camera_points(self, pose: Pose, points: np.ndarray) -> np.ndarray:
        """World points (N, 3), or ground points (N, 2), in the camera frame (N, 3)."""
        R, C = self.world_to_camera(pose)
        p = np.asarray(points, float)
        if p.ndim == 2 and p.shape[1] == 2:  # ground points: skip building (N, 3)
            return p @ R[:, :2].T - R @ C
        return (_as_points3(p) - C) @ R.T

    def project(self, pose: Pose, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 2) on the ground or (N, 3) NED -> (pixels (N, 2), visible (N,)).

        ``visible``: in front of the camera and inside the image; pixels of points behind the
        camera are NaN.
        """
        pc = self.camera_points(pose, points)
        z = pc[:, 2]
        front = z > 1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = pc[:, :2] / np.where(front, z, np.nan)[:, None]
        px = self.normalized_to_pixels(xy)
        visible = front & self._inside(px)
        if self.dist.size:
            with np.errstate(invalid="ignore"):
                visible &= np.sum(xy * xy, axis=1) <= self._r2_max
        return px, visible

    def _inside(self, px: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return (
                (px[:, 0] >= -0.5)
                & (px[:, 0] <= self.width - 0.5)
                & (px[:, 1] >= -0.5)
                & (px[:, 1] <= self.height - 0.5)
            )

    def pixel_ray(self, pose: Pose, pixels: np.ndarray) -> np.ndarray:
        """Unit ray directions (N, 3) in NED through pixels (N, 2)."""
        xy = self.undistort_normalized(pixels)
        rays = np.hstack([xy, np.ones((len(xy), 1))])
        R, _ = self.world_to_camera(pose)
        d = rays @ R  # R.T @ ray for each row
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def back_project(self, pose: Pose, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat-ground intersection (N, 2) north/east of pixel rays; ``valid`` False (and NaN)
        where the ray misses the ground (at/above the horizon) or the camera is not above it."""
        d = self.pixel_ray(pose, pixels)
        alt = pose.altitude_m
        valid = (d[:, 2] > 1e-12) & (alt > 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(valid, alt / d[:, 2], np.nan)
        ground = pose.position_ned[:2] + t[:, None] * d[:, :2]
        return ground, valid

    # ---- footprint ----------------------------------------------------------------------------
    def viewing_range(self, pose: Pose) -> float | None:
        """Distance (m) from the camera to the ground along the optical axis: the altitude for a
        nadir camera, the slant range for a tilted one; None if the axis misses the ground."""
        centre = np.array([[(self.width - 1) / 2.0, (self.height - 1) / 2.0]])
        ground, ok = self.back_project(pose, centre)
        if not bool(ok[0]):
            return None
        return float(np.linalg.norm(np.append(ground[0], 0.0) - pose.position_ned))

    def footprint(self, pose: Pose, max_range_m: float | None = None) -> Footprint:
        """The ground polygon seen by the camera (``camera.footprint.ground_footprint``: the
        clipping); ``max_range_m`` overrides ``footprint_max_range_m``."""
        R, C = self.world_to_camera(pose)
        rmax = self.footprint_max_range_m if max_range_m is None else float(max_range_m)
        return ground_footprint(self._border_norm, R, C, pose.altitude_m, rmax)

    def _ground_xyz(self, pose: Pose, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera coordinates (x, y, z), each (N,), of ground points (N, 2), without temporaries."""
        R, C = self.world_to_camera(pose)
        t = -R @ C
        n, e = p[:, 0], p[:, 1]
        return (
            R[0, 0] * n + R[0, 1] * e + t[0],
            R[1, 0] * n + R[1, 1] * e + t[1],
            R[2, 0] * n + R[2, 1] * e + t[2],
        )

    def _inside_linear(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """In front and inside the image, as linear inequalities (pinhole without distortion):
        -0.5 <= fx x/z + cx <= W - 0.5 and likewise for v."""
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        u = fx * x
        v = fy * y
        return (
            (z > 1e-9)
            & (u >= -(cx + 0.5) * z)
            & (u <= (self.width - 0.5 - cx) * z)
            & (v >= -(cy + 0.5) * z)
            & (v <= (self.height - 0.5 - cy) * z)
        )

    def _in_range(self, pose: Pose, p: np.ndarray) -> np.ndarray:
        dn = p[:, 0] - pose.position_ned[0]
        de = p[:, 1] - pose.position_ned[1]
        return dn * dn + de * de <= self.footprint_max_range_m**2

    def in_footprint_level(
        self,
        north: np.ndarray,
        east: np.ndarray,
        yaw: np.ndarray,
        roll: np.ndarray,
        altitude_m: float,
        points: np.ndarray,
    ) -> np.ndarray:
        """(C,) bool: ground point ``points[c]`` (C, 2) inside the footprint of pose ``c`` (zero
        pitch, arrays (C,)), for many poses at once (a planner's rollouts). The undistorted
        pinhole is used: exact where ``in_footprint`` takes its fast path. A stabilising mount
        ignores ``roll``."""
        if self.stabilise != "none":
            roll = np.zeros_like(np.asarray(roll, float))
        dn = points[:, 0] - north
        de = points[:, 1] - east
        dd = np.full_like(dn, float(altitude_m))  # the ground is altitude_m below (NED down +)
        cy, sy = np.cos(yaw), np.sin(yaw)
        cr, sr = np.cos(roll), np.sin(roll)
        fwd = cy * dn + sy * de  # world -> heading frame
        rgt = -sy * dn + cy * de
        by = cr * rgt + sr * dd  # heading frame -> body (roll about x)
        bz = -sr * rgt + cr * dd
        r = self.R_cam_body
        x = r[0, 0] * fwd + r[0, 1] * by + r[0, 2] * bz
        y = r[1, 0] * fwd + r[1, 1] * by + r[1, 2] * bz
        z = r[2, 0] * fwd + r[2, 1] * by + r[2, 2] * bz
        near = dn * dn + de * de <= self.footprint_max_range_m**2
        return self._inside_linear(x, y, z) & near

    def in_footprint(self, pose: Pose, points: np.ndarray) -> np.ndarray:
        """(N,) bool: ground points (N, 2) inside the footprint (in image, within range)."""
        p = np.asarray(points, float).reshape(-1, 2)
        if pose.altitude_m <= 0.0:
            return np.zeros(len(p), bool)
        if self.dist.size == 0 and self.K[0, 1] == 0.0:
            visible = self._inside_linear(*self._ground_xyz(pose, p))  # fast path
        else:
            _, visible = self.project(pose, p)  # reference path
        return visible & self._in_range(pose, p)

    # ---- bearings (eq. 18) --------------------------------------------------------------------
    def bearing_of_pixel(self, pixels: np.ndarray) -> np.ndarray:
        """Two angles (N, 2) in radians: (atan2(x_c, z_c), atan2(y_c, z_c)) of the undistorted
        ray through each pixel (N, 2)."""
        return np.arctan(self.undistort_normalized(pixels))

    def predicted_bearing(self, pose: Pose, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bearing angles (N, 2) of world points (N, 2)/(N, 3) in the camera frame and an
        ``in_front`` mask (N,) (z_c > 0); angles of points behind the camera are still defined."""
        p = np.asarray(points, float)
        if p.ndim == 2 and p.shape[1] == 2:
            x, y, z = self._ground_xyz(pose, p)
        else:
            pc = self.camera_points(pose, p)
            x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
        return np.column_stack([np.arctan2(x, z), np.arctan2(y, z)]), z > 0.0

    def bearing_in_footprint(self, pose: Pose, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``predicted_bearing`` angles (N, 2) and ``in_footprint`` mask (N,) of ground points
        (N, 2) from one transform: the particle update of eq. (18) needs both."""
        p = np.asarray(points, float).reshape(-1, 2)
        x, y, z = self._ground_xyz(pose, p)
        angles = np.column_stack([np.arctan2(x, z), np.arctan2(y, z)])
        if pose.altitude_m <= 0.0:
            return angles, np.zeros(len(p), bool)
        if self.dist.size == 0 and self.K[0, 1] == 0.0:
            inside = self._inside_linear(x, y, z) & self._in_range(pose, p)
        else:
            inside = self.in_footprint(pose, p)
        return angles, inside


__all__ = [
    "CAMERA_FIELDS",
    "CameraModel",
    "GimbalAttitude",
    "Pose",
    "euler_zyx",
    "gimbal_mount_bases",
]
