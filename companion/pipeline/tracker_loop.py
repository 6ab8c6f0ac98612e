"""The per-frame tracking loop shared by `companion run` and `companion replay`.

Every processed frame: classifier -> predict the filter to the frame's own time -> update with the
chosen detection or with the no-detection observation, using the camera pose at that time. Frames
that are not processed never reach this loop, so they remove no probability from the footprint.
``process`` is ``update_frame`` (the filter step: the estimate is ready) then ``finish`` (the
step's entropy, eq. 13, for the log, the plots and the ENTROPY publication); `companion run` takes
its frame-to-update latency between the two.

Several blobs in one frame are normal: the one with the largest predictive likelihood under the
current particle set (eq. 11, clutter included) is used. A detection that no particle can explain
(farther than ``reseed_sigma`` bearing sigmas from every particle's predicted bearing) for
``reseed_after`` consecutive frames at about the same ground point means the filter lost the
target: a ``reseed_fraction`` of the particles is re-drawn uniformly in a disc of
``reseed_radius_m`` around the detection's ground point (counted in ``counters["reseeds"]``).

With ``[tracker] detection_correlation`` the sensor is told whether the frame before saw the
target (a detection used), when that frame is at most ``CHAIN_GAP_S`` older: a run of misses
then counts as the correlated looks it is, not as independent evidence.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from camera.classify import ColourClassifier, Detection
from camera.geometry import CameraModel, Pose
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.entropy import DEFAULT_ESTIMATOR
from companion.tracking.filter import ParticleFilter
from companion.tracking.particles import ParticleSet, log_sum_exp, normalize_log_weights

CHAIN_GAP_S = 0.5  # frames further apart than this are taken as independent looks


@dataclass(frozen=True)
class FrameResult:
    """What one processed frame did to the estimate."""

    time_s: float
    detections: list[Detection]
    used: int | None  # index of the detection used, None for the no-detection update
    mean_ne: np.ndarray
    cov_ne: np.ndarray
    entropy: float
    update_ms: float
    ground_ne: np.ndarray | None  # back-projected ground point of the used detection
    entropy_ms: float = math.nan  # the entropy's own time (after the update, not in update_ms)


@dataclass(frozen=True)
class FrameUpdate:
    """A frame whose filter step is done (mean and covariance ready), its entropy not yet."""

    time_s: float
    detections: list[Detection]
    used: int | None
    mean_ne: np.ndarray
    cov_ne: np.ndarray
    update_ms: float
    ground_ne: np.ndarray | None


class FrameTracker:
    """Particle filter + camera sensor + classifier, stepped one frame at a time."""

    def __init__(
        self,
        pf: ParticleFilter,
        sensor: CameraSensor,
        classifier: ColourClassifier,
        camera: CameraModel,
        estimator: str = DEFAULT_ESTIMATOR,
        reseed_sigma: float = 6.0,
        reseed_after: int = 3,
        reseed_fraction: float = 0.3,
        reseed_radius_m: float = 15.0,
    ) -> None:
        self.pf = pf
        self.sensor = sensor
        self.classifier = classifier
        self.camera = camera
        self.estimator = estimator
        self.time_s: float | None = None
        self.counters: Counter = Counter()
        self.reseed_sigma = reseed_sigma
        self.reseed_after = reseed_after
        self.reseed_fraction = reseed_fraction
        self.reseed_radius_m = reseed_radius_m
        self._unexplained: list[np.ndarray] = []
        self.first_detection_s: float | None = None
        self._previous_seen: bool | None = None  # the last processed frame used a detection

    def _choose(self, posed, detections: list[Detection]) -> tuple[int, float]:
        """Index of the most plausible detection and its best particle distance in sigmas."""
        ps = self.pf.particles
        pred = posed.predict(ps.positions)
        best, best_ll, best_sig = 0, -math.inf, math.inf
        for i, det in enumerate(detections):
            z = np.asarray(det.bearing, float)
            ll = log_sum_exp(ps.log_weights + posed.log_likelihood(z, ps.positions))
            d = np.where(pred.inside, np.linalg.norm(pred.bearing - z, axis=1), np.inf)
            sig = float(np.min(d)) / self.sensor.sigma if len(d) else math.inf
            if ll > best_ll:
                best, best_ll, best_sig = i, ll, sig
        return best, best_sig

    def _maybe_reseed(self, ground: np.ndarray | None, unexplained: bool) -> None:
        if not unexplained or ground is None:
            self._unexplained.clear()
            return
        if (
            self._unexplained
            and np.linalg.norm(self._unexplained[-1] - ground) > 4 * self.reseed_radius_m
        ):
            self._unexplained.clear()
        self._unexplained.append(ground)
        if len(self._unexplained) < self.reseed_after:
            return
        ps = self.pf.particles
        rng = self.pf.rng
        n = ps.n
        k = max(1, int(self.reseed_fraction * n))
        idx = rng.choice(n, size=k, replace=False)
        r = self.reseed_radius_m * np.sqrt(rng.uniform(size=k))
        a = rng.uniform(0, 2 * np.pi, size=k)
        pos = ps.positions.copy()
        pos[idx] = ground + np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
        lw = np.full(n, -math.log(n))
        self.pf.reseed(ParticleSet(pos, lw))  # the entropy of the next step starts from it
        self.counters["reseeds"] += 1
        self._unexplained.clear()

    def process(self, time_s: float, image: np.ndarray, pose: Pose) -> FrameResult | None:
        """One frame at its own time with the pose at that time; None if out of order or not
        of the camera's size (its pixels would be read with another camera's geometry)."""
        step = self.update_frame(time_s, image, pose)
        return None if step is None else self.finish(step)

    def update_frame(self, time_s: float, image: np.ndarray, pose: Pose) -> FrameUpdate | None:
        """``process`` up to the end of the filter update (None as there); ``finish`` must
        follow before the next frame (the entropy is of the filter's last step)."""
        t0 = time.perf_counter()
        if self.time_s is not None and time_s <= self.time_s:
            self.counters["out_of_order"] += 1
            return None
        if image.shape[:2] != (self.camera.height, self.camera.width):
            self.counters["wrong_size"] += 1
            return None
        # area limits scale with the slant range along the optical axis (tilted cameras)
        dets = self.classifier.detect(image, self.camera, self.camera.viewing_range(pose))
        previous = None
        if self.time_s is not None:
            self.pf.predict(time_s - self.time_s)
            previous = self._previous_seen if time_s - self.time_s <= CHAIN_GAP_S else None
        self.time_s = time_s
        posed = self.sensor.at(pose, previous)
        used, ground = None, None
        if dets:
            self.counters["frames_with_blobs"] += 1
            used, sig = self._choose(posed, dets)
            z = np.asarray(dets[used].bearing, float)
            g, ok = self.camera.back_project(pose, np.asarray(dets[used].centroid_px, float)[None])
            ground = g[0] if bool(ok[0]) else None
            self.pf.update(posed, z)
            self.counters["detections"] += 1
            if self.first_detection_s is None:
                self.first_detection_s = time_s
            self._maybe_reseed(ground, sig > self.reseed_sigma)
        else:
            self.pf.update(posed, None)
            self.counters["no_detections"] += 1
            self._unexplained.clear()
        self._previous_seen = used is not None
        self.counters["frames"] += 1
        mean, cov = self.pf.estimate()
        update_ms = (time.perf_counter() - t0) * 1e3
        return FrameUpdate(time_s, dets, used, mean, cov, update_ms, ground)

    def finish(self, step: FrameUpdate) -> FrameResult:
        """The frame's result with the entropy of the filter's last step (NaN after a reseed)."""
        t0 = time.perf_counter()
        entropy = self.pf.entropy(self.estimator)
        entropy_ms = (time.perf_counter() - t0) * 1e3
        return FrameResult(
            step.time_s,
            step.detections,
            step.used,
            step.mean_ne,
            step.cov_ne,
            entropy,
            step.update_ms,
            step.ground_ne,
            entropy_ms,
        )

    def snapshot(self, max_particles: int, rng: np.random.Generator) -> ParticleSet:
        """A copy of the particle set for the planner, resampled down to ``max_particles``."""
        ps = self.pf.particles
        if ps.n <= max_particles:
            return ParticleSet(ps.positions.copy(), ps.log_weights.copy())
        w = np.exp(normalize_log_weights(ps.log_weights))
        idx = rng.choice(ps.n, size=max_particles, replace=True, p=w / w.sum())
        return ParticleSet(
            ps.positions[idx].copy(), np.full(max_particles, -math.log(max_particles))
        )


def frame_record(res: FrameResult, seq: int, pose: Pose, **extra) -> dict:
    """The steps.jsonl record of one processed frame (``extra``: the caller's own fields); the
    aircraft's pose, and the gimbal attitude the frame was placed on when it had one."""
    gimbal = pose.gimbal
    if gimbal is not None:
        extra = {"gimbal": {"pitch": gimbal.pitch, "yaw": gimbal.yaw, "roll": gimbal.roll}, **extra}
    return {
        "kind": "frame",
        "time_s": res.time_s,
        "seq": seq,
        "pose": {
            "ned": pose.position_ned.tolist(),
            "roll": pose.roll,
            "pitch": pose.pitch,
            "yaw": pose.yaw,
        },
        "detections": [
            {
                "px": d.centroid_px.tolist(),
                "area_px": d.area_px,
                "score": d.score,
                "bearing": np.asarray(d.bearing).tolist(),
            }
            for d in res.detections
        ],
        "used": res.used,
        "estimate": {"mean_ne": res.mean_ne.tolist(), "cov_ne": res.cov_ne.tolist()},
        "entropy": res.entropy,
        **extra,
        "update_ms": res.update_ms,
        "entropy_ms": res.entropy_ms,
    }


PARTICLE_DOT = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))  # pixel offsets of a particle's dot


def draw_overlay(
    image: np.ndarray,
    camera: CameraModel,
    particles: ParticleSet,
    pose: Pose,
    res: FrameResult,
    label: str,
) -> np.ndarray:
    """A copy of the frame with up to 400 particles, the detections (green: used) and a label."""
    import cv2

    img = image.copy()
    idx = np.linspace(0, particles.n - 1, min(particles.n, 400)).astype(int)
    px, vis = camera.project(pose, particles.positions[idx])
    uv = np.round(px[vis]).astype(int)
    h, w = img.shape[:2]
    for du, dv in PARTICLE_DOT:  # a 3-pixel plus per particle, set in one indexing per offset
        u, v = uv[:, 0] + du, uv[:, 1] + dv
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        img[v[inside], u[inside]] = (255, 255, 0)
    for i, d in enumerate(res.detections):
        colour = (0, 255, 0) if i == res.used else (0, 165, 255)
        cv2.circle(img, tuple(int(x) for x in d.centroid_px), 12, colour, 2)
    cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1)
    return img
