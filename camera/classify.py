"""Colour classifier: HSV thresholds, morphological opening, connected components, area limits.

Every blob that passes is returned (zero or several are normal; the tracker decides). Area limits
in pixels come from the target's size and the altitude when it is given: the nominal area of the
target seen straight down is ``length * width * fx * fy / altitude^2``, and blobs outside
[``min_area_fraction``, ``max_area_fraction``] times it are dropped (an oblique view at 30 deg bank
shrinks the target to about 0.35 of nominal at the far image corner); without an altitude the fixed
[``min_area_px``, ``max_area_px``] apply. Blobs touching the image border are dropped by default
(``reject_border``): their centroid is not the target's centre and their area is not comparable.

Hue is configured in degrees (0-360, wrapping when ``hue_min_deg > hue_max_deg``), saturation and
value as fractions; the defaults match the bundled target colour (BGR 0, 90, 255: hue 21 deg) and
reject the renderer's near-colour distractors (washed-out rust/tan, saturated red and amber); the
band reaches 40 deg because over-exposure clips red first and pushes the target's hue up (gain
1.6: 34 deg). The 5 px opening removes the thin orange rims that anti-aliasing and blur leave
where red meets green.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from camera.geometry import CameraModel
from camera.target import TargetAppearance
from infotrack.config import ConfigError, Field, read_table

CLASSIFIER_FIELDS: tuple[Field, ...] = (
    Field("hue_min_deg", float, 12.0, lo=0.0, hi=360.0, doc="lowest hue accepted"),
    Field("hue_max_deg", float, 40.0, lo=0.0, hi=360.0, doc="highest hue (wraps if < min)"),
    Field("saturation_min", float, 0.70, lo=0.0, hi=1.0, doc="lowest saturation"),
    Field("value_min", float, 0.35, lo=0.0, hi=1.0, doc="lowest value (brightness)"),
    Field("open_px", int, 5, lo=0, hi=31, doc="morphological opening kernel size (0 = off)"),
    Field("min_area_px", int, 30, lo=1, doc="smallest blob without altitude"),
    Field("max_area_px", int, 50000, lo=1, doc="largest blob without altitude"),
    Field("min_area_fraction", float, 0.2, lo=0.0, doc="smallest blob / nominal target area"),
    Field("max_area_fraction", float, 2.0, lo=0.0, lo_open=True, doc="largest / nominal"),
    Field("reject_border", bool, True, doc="drop blobs touching the image border"),
)


@dataclass(frozen=True, eq=False)
class Detection:
    """One blob: pixel centroid (2,), area in pixels, score in [0, 1] (mean saturation above the
    threshold, scaled) and its bearing (2,) in radians in the camera frame (eq. 18)."""

    centroid_px: np.ndarray
    area_px: int
    score: float
    bearing: np.ndarray


class ColourClassifier:
    """Detect blobs of the target's colour in BGR frames."""

    def __init__(
        self,
        *,
        hue_min_deg: float = 12.0,
        hue_max_deg: float = 40.0,
        saturation_min: float = 0.70,
        value_min: float = 0.35,
        open_px: int = 5,
        min_area_px: int = 30,
        max_area_px: int = 50000,
        min_area_fraction: float = 0.2,
        max_area_fraction: float = 2.0,
        reject_border: bool = True,
        appearance: TargetAppearance | None = None,
    ) -> None:
        self.appearance = TargetAppearance() if appearance is None else appearance
        h0, h1 = round(hue_min_deg / 2.0) % 180, round(hue_max_deg / 2.0) % 180
        s0, v0 = round(saturation_min * 255.0), round(value_min * 255.0)
        if h0 <= h1:
            self._ranges = [((h0, s0, v0), (h1, 255, 255))]
        else:
            self._ranges = [((h0, s0, v0), (179, 255, 255)), ((0, s0, v0), (h1, 255, 255))]
        self._ranges = [(np.array(lo, np.uint8), np.array(hi, np.uint8)) for lo, hi in self._ranges]
        self.saturation_min = float(saturation_min)
        self._kernel = (
            cv2.getStructuringElement(cv2.MORPH_RECT, (open_px, open_px)) if open_px > 1 else None
        )
        self.min_area_px, self.max_area_px = int(min_area_px), int(max_area_px)
        self.min_area_fraction = float(min_area_fraction)
        self.max_area_fraction = float(max_area_fraction)
        self.reject_border = bool(reject_border)

    @classmethod
    def from_config(
        cls,
        table: Mapping[str, Any] | None,
        where: str = "classifier",
        appearance: TargetAppearance | None = None,
    ) -> ColourClassifier:
        """Build from the scenario's ``[classifier]`` table; ``appearance`` gives the target size
        used for the altitude-derived area limits (default: the bundled target)."""
        cfg = read_table(table, CLASSIFIER_FIELDS, where)
        if cfg["min_area_px"] > cfg["max_area_px"]:
            raise ConfigError(f"key '{where}.min_area_px': must be <= {where}.max_area_px")
        if cfg["min_area_fraction"] >= cfg["max_area_fraction"]:
            raise ConfigError(f"key '{where}.min_area_fraction': must be < max_area_fraction")
        return cls(**cfg, appearance=appearance)

    def area_limits(self, camera: CameraModel, altitude_m: float | None) -> tuple[float, float]:
        """(min, max) blob area in pixels for this camera and altitude."""
        if altitude_m is None or not altitude_m > 0.0:
            return float(self.min_area_px), float(self.max_area_px)
        a = self.appearance
        nominal = a.length_m * a.width_m * camera.K[0, 0] * camera.K[1, 1] / altitude_m**2
        return self.min_area_fraction * nominal, self.max_area_fraction * nominal

    def mask(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(binary mask after opening, saturation channel) of a BGR image."""
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        lo, hi = self._ranges[0]
        m = cv2.inRange(hsv, lo, hi)
        for lo, hi in self._ranges[1:]:
            m = cv2.bitwise_or(m, cv2.inRange(hsv, lo, hi))
        if self._kernel is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._kernel)
        return m, hsv[:, :, 1]

    def detect(
        self, image: np.ndarray, camera: CameraModel, altitude_m: float | None = None
    ) -> list[Detection]:
        """All blobs of the target colour within the area limits (zero or several)."""
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(
                f"image: expected (H, W, 3) uint8 BGR, got {image.shape} {image.dtype}"
            )
        m, sat = self.mask(image)
        if cv2.countNonZero(m) == 0:
            return []
        # label only the box around the mask's pixels (usually a small part of the frame)
        rx, ry, rw, rh = cv2.boundingRect(m)
        m, sat = m[ry : ry + rh, rx : rx + rw], sat[ry : ry + rh, rx : rx + rw]
        n, labels, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n <= 1:
            return []
        lo, hi = self.area_limits(camera, altitude_m)
        st = stats[1:]
        area = st[:, cv2.CC_STAT_AREA]
        keep = (area >= lo) & (area <= hi)
        if self.reject_border:
            h, w = image.shape[:2]
            x, y = st[:, cv2.CC_STAT_LEFT] + rx, st[:, cv2.CC_STAT_TOP] + ry
            bw, bh = st[:, cv2.CC_STAT_WIDTH], st[:, cv2.CC_STAT_HEIGHT]
            keep &= (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h)
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            return []
        centroids = cents[idx + 1].astype(float) + np.array([rx, ry], float)
        bearings = camera.bearing_of_pixel(centroids)
        s0 = self.saturation_min * 255.0
        out = []
        for k, c, b in zip(idx, centroids, bearings, strict=True):
            x, y, bw, bh = st[k, :4]
            sel = labels[y : y + bh, x : x + bw] == k + 1
            mean_s = float(sat[y : y + bh, x : x + bw][sel].mean())
            score = 1.0 if s0 >= 255.0 else float(np.clip((mean_s - s0) / (255.0 - s0), 0.0, 1.0))
            out.append(Detection(c, int(area[k]), score, b))
        return out


__all__ = ["CLASSIFIER_FIELDS", "ColourClassifier", "Detection"]
