"""Synthetic camera frames of the ground scene (``camera.ground``) with the target vehicle.

``SceneRenderer.render`` warps a mosaic of the tiles under the footprint into the image with the
ground-to-image homography (cv2.warpPerspective), paints sky where rays miss the ground and haze
beyond ``max_range_m``, draws the target as an oriented box from its projected corners with exact
sub-pixel area coverage (supersampled in a small window), applies the lens distortion (remap),
then optional exposure, blur and sensor noise.

The fast path (``render``) draws into one reused four-channel frame (so a renderer serves one
caller at a time, as the simulator's capture does) and returns a new BGR array;
``render_reference`` is the first, three-channel path, kept to test the fast one against.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np

from camera.footprint import clip_half_plane
from camera.geometry import CameraModel, Pose
from camera.ground import MAX_MOSAIC, GroundScene
from camera.render_config import RENDER_FIELDS, read_bgr
from camera.target import TargetAppearance
from infotrack.config import read_table
from infotrack.roads import RoadNetwork

_SUPERSAMPLE = 4


def _inset_convex(poly: np.ndarray, d: float) -> np.ndarray:
    """Move every edge of a convex polygon (M, 2) inward by ``d``: OpenCV's fill includes the
    samples on both edges, so filling the inset polygon covers the true area on average."""
    p = np.asarray(poly, float)
    e = np.roll(p, -1, axis=0) - p
    area2 = float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    if abs(area2) < 1e-9:
        return p
    n = np.column_stack([-e[:, 1], e[:, 0]]) * math.copysign(1.0, area2)  # inward normals
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    q = p + d * n  # a point on each shifted edge line (edge i from p[i] along e[i])
    qp, ep = np.roll(q, 1, axis=0), np.roll(e, 1, axis=0)  # previous edge meets edge i at p[i]
    den = ep[:, 0] * e[:, 1] - ep[:, 1] * e[:, 0]
    dq = q - qp
    ok = np.abs(den) > 1e-12
    t = np.where(ok, (dq[:, 0] * e[:, 1] - dq[:, 1] * e[:, 0]) / np.where(ok, den, 1.0), 0.0)
    return np.where(ok[:, None], qp + t[:, None] * ep, q)


class SceneRenderer:
    """Camera frames of a ``GroundScene`` with the target drawn at sub-pixel accuracy."""

    def __init__(
        self,
        camera: CameraModel,
        scene: GroundScene,
        target: TargetAppearance | None = None,
        *,
        max_range_m: float = 800.0,
        sky_bgr: tuple[int, int, int] = (235, 206, 170),
        haze_bgr: tuple[int, int, int] = (170, 180, 170),
        noise_sigma: float = 2.0,
        blur_sigma_px: float = 0.0,
        exposure_gain: float = 1.0,
        exposure_jitter: float = 0.0,
        reference: bool = False,
    ) -> None:
        self.camera = camera
        self.scene = scene
        self.target = TargetAppearance() if target is None else target
        self.max_range_m = float(max_range_m)
        self.sky_bgr = tuple(float(c) for c in sky_bgr)
        self.haze_bgr = tuple(float(c) for c in haze_bgr)
        self.noise_sigma = float(noise_sigma)
        self.blur_sigma_px = float(blur_sigma_px)
        self.exposure_gain = float(exposure_gain)
        self.exposure_jitter = float(exposure_jitter)
        self.reference = bool(reference)  # render_reference: the original three-channel path
        self._frame_bgra: np.ndarray | None = None  # the fast path's reused 4-channel frame
        w, h = camera.width, camera.height
        self._corners_h = np.array(  # the image corners (u, v, 1): the sky test's polygon
            [[-0.5, -0.5, 1.0], [w - 0.5, -0.5, 1.0], [w - 0.5, h - 0.5, 1.0], [-0.5, h - 0.5, 1.0]]
        )
        # inward unit normals (4, 3) of the planes through the camera and the image sides moved
        # 3 pixels out: line l . (u, v, 1) >= 0 inside is the plane (K^T l) . x >= 0
        m = 3.0
        sides = np.array(
            [
                [1.0, 0.0, 0.5 + m],
                [-1.0, 0.0, w - 0.5 + m],
                [0.0, 1.0, 0.5 + m],
                [0.0, -1.0, h - 0.5 + m],
            ]
        )
        normals = sides @ camera.K
        self._side_normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        self._mosaic_key: tuple[int, ...] | None = None
        self._mosaic: np.ndarray | None = None
        self._noise_bank: tuple[np.ndarray, np.ndarray] | None = None
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        if camera.dist.size:
            # distorted pixel -> ideal (undistorted) pixel of the pinhole render
            u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
            px = np.column_stack([u.ravel(), v.ravel()]).astype(float)
            xy = camera.undistort_normalized(px)
            ideal = xy @ camera.K[:2, :2].T + camera.K[:2, 2]
            self._maps = cv2.convertMaps(
                ideal[:, 0].reshape(u.shape).astype(np.float32),
                ideal[:, 1].reshape(u.shape).astype(np.float32),
                cv2.CV_16SC2,
            )

    @classmethod
    def from_config(
        cls,
        camera: CameraModel,
        roads: RoadNetwork,
        table: Mapping[str, Any] | None,
        where: str = "render",
    ) -> SceneRenderer:
        """Scene, target appearance (``[render.target]``) and post-processing from ``[render]``."""
        cfg = read_table(table, RENDER_FIELDS, where, allow_extra=("target",))
        scene = GroundScene.from_config(table, roads, where)
        target = TargetAppearance.from_config(cfg.get("target"), f"{where}.target")
        return cls(
            camera,
            scene,
            target,
            max_range_m=cfg["max_range_m"],
            sky_bgr=read_bgr(cfg["sky_bgr"], f"{where}.sky_bgr"),
            haze_bgr=read_bgr(cfg["haze_bgr"], f"{where}.haze_bgr"),
            noise_sigma=cfg["noise_sigma"],
            blur_sigma_px=cfg["blur_sigma_px"],
            exposure_gain=cfg["exposure_gain"],
            exposure_jitter=cfg["exposure_jitter"],
        )

    # ---- pieces ---------------------------------------------------------------------------
    def ground_to_image(self, pose: Pose) -> np.ndarray:
        """Homography (3, 3) from ground (north, east, 1) to ideal (undistorted) pixels."""
        R, C = self.camera.world_to_camera(pose)
        return self.camera.K @ np.column_stack([R[:, 0], R[:, 1], -R @ C])

    def _image_to_mosaic(self, R: np.ndarray, C: np.ndarray, key: tuple[int, ...]) -> np.ndarray:
        """Inverse (3, 3) of ground_to_image composed with the texel -> ground map of mosaic
        ``key``: the matrix the warp takes. Texel (col, row) lies at north = top - (row + 0.5)
        s, east = left + (col + 0.5) s."""
        top, left, s = self.scene.mosaic_origin(key)
        texel_to_ground = np.array([[0.0, -s, top - 0.5 * s], [s, 0.0, left + 0.5 * s], [0, 0, 1]])
        columns = R.copy()  # (R[:, 0], R[:, 1], -R @ C) as ground_to_image stacks them
        columns[:, 2] = -R @ C
        return np.linalg.inv(self.camera.K @ columns @ texel_to_ground)

    def _ground(self, pose: Pose) -> np.ndarray:
        h, w = self.camera.height, self.camera.width
        fp = self.camera.footprint(pose, max_range_m=self.max_range_m)
        if fp.empty:
            return np.full((h, w, 3), self.haze_bgr, np.uint8)
        key = self.scene.cover(fp.polygon.min(axis=0), fp.polygon.max(axis=0), MAX_MOSAIC)
        if key != self._mosaic_key or self._mosaic is None or self._mosaic.shape[2] != 3:
            self._mosaic = self.scene.mosaic(*key)
            self._mosaic_key = key
        # texel (col, row) -> ground (north, east): north = top - (row + 0.5) s, east = left + ...
        top, left, s = self.scene.mosaic_origin(key)
        texel_to_ground = np.array([[0.0, -s, top - 0.5 * s], [s, 0.0, left + 0.5 * s], [0, 0, 1]])
        m = self.ground_to_image(pose) @ texel_to_ground
        return cv2.warpPerspective(
            self._mosaic,
            np.linalg.inv(m),
            (w, h),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=self.haze_bgr,
        )

    def _paint_sky(self, img: np.ndarray, pose: Pose) -> None:
        """Sky where pixel rays point at or above the horizon (a half-plane of the ideal image)."""
        R, _ = self.camera.world_to_camera(pose)
        line = R[:, 2] @ self.camera.K_inv  # down component of the ray through (u, v, 1)
        h, w = self.camera.height, self.camera.width
        rect = np.array(
            [[-0.5, -0.5, 1.0], [w - 0.5, -0.5, 1.0], [w - 0.5, h - 0.5, 1.0], [-0.5, h - 0.5, 1.0]]
        )
        sky = clip_half_plane(rect, -line, 0.0)
        if len(sky) >= 3:
            pts = np.round(sky[:, :2] * 16).astype(np.int32)
            cv2.fillConvexPoly(img, pts, self.sky_bgr, cv2.LINE_AA, 4)

    def draw_target(
        self, img: np.ndarray, pose: Pose, target_ne: np.ndarray, heading: float
    ) -> None:
        """Blend the target box into ``img`` (ideal image) by its exact pixel-area coverage."""
        corners = self.target.corners(target_ne, heading)
        pc = self.camera.camera_points(pose, corners)
        if np.any(pc[:, 2] <= 1e-6):
            return
        px = (pc[:, :2] / pc[:, 2:3]) @ self.camera.K[:2, :2].T + self.camera.K[:2, 2]
        h, w = img.shape[:2]
        x0, y0 = np.floor(px.min(axis=0) - 1.0).astype(int)
        x1, y1 = np.ceil(px.max(axis=0) + 1.0).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w - 1), min(y1, h - 1)
        if x1 < x0 or y1 < y0:
            return
        ss = _SUPERSAMPLE
        mask = np.zeros(((y1 - y0 + 1) * ss, (x1 - x0 + 1) * ss), np.uint8)
        # pixel (x, y) covers [x - 0.5, x + 0.5]; supersampled pixel centres at (k + 0.5) / ss
        sub = _inset_convex((px - [x0 - 0.5, y0 - 0.5]) * ss - 0.5, 0.5) * 16
        cv2.fillConvexPoly(mask, np.round(sub).astype(np.int32), 255, cv2.LINE_8, 4)
        alpha = cv2.resize(mask, (x1 - x0 + 1, y1 - y0 + 1), interpolation=cv2.INTER_AREA)
        roi = img[y0 : y1 + 1, x0 : x1 + 1, :3]  # BGR of a BGR or BGRA frame
        a = alpha.astype(np.float32)[..., None] * (1.0 / 255.0)
        colour = np.asarray(self.target.colour_bgr, np.float32)
        roi[:] = np.clip(roi * (1.0 - a) + colour * a + 0.5, 0, 255).astype(np.uint8)

    def _noise(self) -> tuple[np.ndarray, np.ndarray]:
        if self._noise_bank is None:
            rng = np.random.default_rng([self.scene.seed, 104729])
            pad = 64
            n = rng.normal(
                0.0, self.noise_sigma, (self.camera.height + pad, self.camera.width + pad, 3)
            )
            n = np.round(n)
            self._noise_bank = (
                np.clip(n, 0, 255).astype(np.uint8),
                np.clip(-n, 0, 255).astype(np.uint8),
            )
        return self._noise_bank

    def _gain(self, rng: np.random.Generator | None) -> float:
        """The frame's exposure gain (its jitter drawn from ``rng``)."""
        gain = self.exposure_gain
        if rng is not None and self.exposure_jitter > 0.0:
            gain *= math.exp(self.exposure_jitter * float(rng.standard_normal()))
        return gain

    def _noise_windows(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The frame's (positive, negative) noise: windows of the bank at an offset from ``rng``."""
        pos, neg = self._noise()
        dy, dx = (int(v) for v in rng.integers(0, 64, 2))
        h, w = self.camera.height, self.camera.width
        return pos[dy : dy + h, dx : dx + w], neg[dy : dy + h, dx : dx + w]

    def _ground_bgra(self, pose: Pose, R: np.ndarray, C: np.ndarray) -> np.ndarray:
        """``_ground`` into the reused (H, W, 4) BGRA frame from a four-channel mosaic: the same
        BGR values (OpenCV's four-channel warp is the faster one), no per-frame allocation."""
        h, w = self.camera.height, self.camera.width
        if self._frame_bgra is None:
            self._frame_bgra = np.zeros((h, w, 4), np.uint8)
        buf = self._frame_bgra
        haze = (*self.haze_bgr, 0.0)
        fp = self.camera.footprint(pose, max_range_m=self.max_range_m)
        if fp.empty:
            buf[:] = haze
            return buf
        key = self.scene.cover(fp.polygon.min(axis=0), fp.polygon.max(axis=0), MAX_MOSAIC)
        if key != self._mosaic_key or self._mosaic is None or self._mosaic.shape[2] != 4:
            previous = None if self._mosaic is None else (self._mosaic_key, self._mosaic)
            self._mosaic = self.scene.mosaic(*key, channels=4, previous=previous)
            self._mosaic_key = key
        return cv2.warpPerspective(
            self._mosaic,
            self._image_to_mosaic(R, C, key),
            (w, h),
            dst=buf,
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=haze,
        )

    def _sky_in_view(self, R: np.ndarray) -> bool:
        """False when every image corner ray points below the horizon: ``_paint_sky`` would
        clip its polygon to nothing (the same test, without the clipping)."""
        return bool(np.any(self._corners_h @ -(R[:, 2] @ self.camera.K_inv) >= 0.0))

    def _target_may_show(self, R: np.ndarray, C: np.ndarray, target_ne: np.ndarray) -> bool:
        """False when the target's centre lies outside a side of the frustum (the image grown by
        3 pixels) by more than the box's half-diagonal: then every corner projects outside that
        margin or lies behind the camera, and ``draw_target`` would draw nothing."""
        centre = R[:, :2] @ target_ne - R @ C  # camera coordinates of the centre
        radius = 0.5 * math.hypot(self.target.length_m, self.target.width_m)
        return bool(np.all(self._side_normals @ centre >= -(radius + 1e-6)))

    # ---- frame ----------------------------------------------------------------------------
    def render(
        self,
        pose: Pose,
        target_ne: np.ndarray | None,
        target_heading_rad: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """One (H, W, 3) uint8 BGR frame; ``target_ne`` None draws no target. Noise and exposure
        jitter are drawn from ``rng`` (none without it, so the same call gives the same frame).

        Drawn in a reused four-channel frame, copied out as BGR, post-processed in place: equal
        pixel for pixel to ``render_reference`` (tests/camera/test_render_fast.py)."""
        if self.reference:
            return self.render_reference(pose, target_ne, target_heading_rad, rng)
        R, C = self.camera.world_to_camera(pose)
        buf = self._ground_bgra(pose, R, C)
        if self._sky_in_view(R):
            self._paint_sky(buf, pose)
        if target_ne is not None and pose.altitude_m > 0.0:
            ne = np.asarray(target_ne, float)
            if self._target_may_show(R, C, ne):
                self.draw_target(buf, pose, ne, float(target_heading_rad))
        if self._maps is not None:
            buf = cv2.remap(
                buf, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
        img = cv2.cvtColor(buf, cv2.COLOR_BGRA2BGR)  # a new array: the caller keeps the frame
        gain = self._gain(rng)
        if gain != 1.0:
            cv2.convertScaleAbs(img, dst=img, alpha=gain)
        if self.blur_sigma_px > 0.0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma_px)
        if rng is not None and self.noise_sigma > 0.0:
            pos, neg = self._noise_windows(rng)
            cv2.add(img, pos, dst=img)
            cv2.subtract(img, neg, dst=img)
        return img

    def render_reference(
        self,
        pose: Pose,
        target_ne: np.ndarray | None,
        target_heading_rad: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """``render`` as first written (three channels, a new array per step): the reference
        the fast path is tested against."""
        img = self._ground(pose)
        self._paint_sky(img, pose)
        if target_ne is not None and pose.altitude_m > 0.0:
            self.draw_target(img, pose, np.asarray(target_ne, float), float(target_heading_rad))
        if self._maps is not None:
            img = cv2.remap(
                img, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
        gain = self._gain(rng)
        if gain != 1.0:
            img = cv2.convertScaleAbs(img, alpha=gain)
        if self.blur_sigma_px > 0.0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma_px)
        if rng is not None and self.noise_sigma > 0.0:
            pos, neg = self._noise_windows(rng)
            img = cv2.subtract(cv2.add(img, pos), neg)
        return img

    def target_pixels(
        self, pose: Pose, target_ne: np.ndarray, heading: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Projected target centre (2,) and corners (4, 2) in the (distorted) image: the truth a
        detection is scored against; NaN when behind the camera."""
        pts = np.vstack(
            [np.asarray(target_ne, float).reshape(1, 2), self.target.corners(target_ne, heading)]
        )
        px, _ = self.camera.project(pose, pts)
        return px[0], px[1:]


def renderer_from_config(
    camera: CameraModel, roads: RoadNetwork, table: Mapping[str, Any] | None, where: str = "render"
) -> SceneRenderer:
    """Shorthand for ``SceneRenderer.from_config``."""
    return SceneRenderer.from_config(camera, roads, table, where)
