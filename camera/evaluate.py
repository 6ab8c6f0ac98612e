"""Scoring rendered frames against the known target truth (used by the benchmark and the tests).

Counting rules (per frame, against the projected truth):
- ``full``: all four target corners project inside the image at least ``margin_px`` (2 px) from
  the border; ``absent``: the corners' bounding box misses the image entirely (or the target is
  behind the camera); ``partial``: otherwise (cut by the border).
- A detection is *of the target* when its centroid lies within ``max(3 px, half the projected
  diagonal)`` of the projected target centre (full frames), or inside the projected bounding
  box grown by 3 px (partial frames). Every other detection is a false positive.
- recall = full frames with at least one target detection / full frames;
  precision = target detections / all detections, over all frames (full, partial, absent).
- bearing error (full frames, nearest target detection): the angle between the detected ray
  (from its two bearing angles) and the true ray to the target centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from camera.classify import Detection
from camera.geometry import CameraModel, Pose
from infotrack.roads import Road, RoadNetwork


def demo_roads() -> RoadNetwork:
    """A 2 km x 2 km test world: a loop, a diagonal highway and a side road (NED metres)."""
    return RoadNetwork(
        [
            Road(
                np.array([[-600.0, -600.0], [-600.0, 600.0], [600.0, 600.0], [600.0, -600.0]]),
                True,
                "both",
                6.0,
            ),
            Road(
                np.array([[-1000.0, -900.0], [-200.0, -100.0], [300.0, 250.0], [1000.0, 950.0]]),
                False,
                "both",
                9.0,
            ),
            Road(
                np.array([[-300.0, 900.0], [0.0, 300.0], [100.0, -200.0], [50.0, -1000.0]]),
                False,
                "both",
                5.0,
            ),
        ]
    )


def bearing_ray(angles: np.ndarray) -> np.ndarray:
    """Unit camera-frame rays (N, 3) from bearing angles (N, 2) (tan of each angle over z = 1)."""
    a = np.atleast_2d(angles)
    v = np.column_stack([np.tan(a[:, 0]), np.tan(a[:, 1]), np.ones(len(a))])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@dataclass
class FrameCase:
    """One random benchmark frame: pose and target truth."""

    pose: Pose
    target_ne: np.ndarray
    heading: float


def random_case(rng: np.random.Generator, camera: CameraModel, area_m: float = 2000.0) -> FrameCase:
    """Altitude 100-200 m, roll +-30 deg, pitch +-10 deg, any yaw, anywhere in the area; the
    target is placed under a random pixel of the image grown by 15 % on each side (in, partly in
    or just out of view) with probability 0.8, else 300-600 m away (out of view)."""
    h = rng.uniform(100.0, 200.0)
    pose = Pose(
        np.array([*rng.uniform(-area_m / 2, area_m / 2, 2), -h]),
        math.radians(rng.uniform(-30.0, 30.0)),
        math.radians(rng.uniform(-10.0, 10.0)),
        rng.uniform(-math.pi, math.pi),
    )
    if rng.uniform() < 0.8:
        w, hh = camera.width, camera.height
        px = rng.uniform([-0.15 * w, -0.15 * hh], [1.15 * w, 1.15 * hh])[None, :]
        target, ok = camera.back_project(pose, px)
        target = target[0] if ok[0] else pose.position_ned[:2] + 500.0
    else:
        ang = rng.uniform(-math.pi, math.pi)
        target = pose.position_ned[:2] + rng.uniform(300.0, 600.0) * np.array(
            [math.cos(ang), math.sin(ang)]
        )
    return FrameCase(pose, np.asarray(target, float), float(rng.uniform(-math.pi, math.pi)))


@dataclass
class Tally:
    """Running counts for recall, precision and bearing errors."""

    full: int = 0
    partial: int = 0
    absent: int = 0
    found: int = 0
    true_detections: int = 0
    detections: int = 0
    bearing_errors_rad: list[float] = field(default_factory=list)

    @property
    def recall(self) -> float:
        return self.found / self.full if self.full else float("nan")

    @property
    def precision(self) -> float:
        return self.true_detections / self.detections if self.detections else float("nan")


def score_frame(
    tally: Tally,
    camera: CameraModel,
    case: FrameCase,
    centre_px: np.ndarray,
    corners_px: np.ndarray,
    detections: list[Detection],
    margin_px: float = 2.0,
) -> str:
    """Add one frame to ``tally`` (rules in the module docstring); return its class."""
    w, h = camera.width, camera.height
    if np.any(~np.isfinite(corners_px)) or not np.isfinite(centre_px).all():
        status = "absent"
    else:
        lo, hi = corners_px.min(axis=0), corners_px.max(axis=0)
        if np.all(lo >= -0.5 + margin_px) and np.all(hi <= np.array([w, h]) - 0.5 - margin_px):
            status = "full"
        elif hi[0] < -0.5 or hi[1] < -0.5 or lo[0] > w - 0.5 or lo[1] > h - 0.5:
            status = "absent"
        else:
            status = "partial"
    setattr(tally, status, getattr(tally, status) + 1)
    tally.detections += len(detections)
    if not detections or status == "absent":
        return status
    cents = np.array([d.centroid_px for d in detections])
    if status == "full":
        radius = max(3.0, float(np.max(np.linalg.norm(corners_px - centre_px, axis=1))))
        dist = np.linalg.norm(cents - centre_px, axis=1)
        hit = dist <= radius
        if np.any(hit):
            tally.found += 1
            k = int(np.argmin(dist))
            true_ang, _ = camera.predicted_bearing(case.pose, case.target_ne[None, :])
            r_det, r_true = bearing_ray(detections[k].bearing), bearing_ray(true_ang)
            cross = float(np.linalg.norm(np.cross(r_det[0], r_true[0])))
            tally.bearing_errors_rad.append(math.atan2(cross, float(np.dot(r_det[0], r_true[0]))))
    else:
        lo, hi = corners_px.min(axis=0) - 3.0, corners_px.max(axis=0) + 3.0
        hit = np.all((cents >= lo) & (cents <= hi), axis=1)
    tally.true_detections += int(np.sum(hit))
    return status
