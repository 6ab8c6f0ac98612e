"""The hand-off from the tracking loop to the web view: newest wins, the loop never waits.

The producer side (``frame``, ``plan``, ``health``, ``truth``) runs on the tracking loop's thread
and only stores references under a lock held for O(1) work: no numpy, no JSON, no encoding. The
consumer side (``snapshot``, ``overlay_jpeg``, ``collect``) runs on the web server's thread and
does all the work there: the histories (UAV path, entropy, predicted vs realised cost) are built
from the per-frame references it takes over in one swap. A frame replaced before any consumer
looked at it is counted in ``frames_superseded``.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from camera.geometry import CameraModel, Pose
from companion.pipeline.plots import realised_cost
from companion.pipeline.tracker_loop import FrameResult, draw_overlay
from companion.tracking.particles import ParticleSet
from companion.web.shapes import (
    finite,
    jsonable,
    pack_particles,
    roads_json,
    rounded_ne,
    sigma_ellipse,
    thin_particles,
)
from infotrack.roads import RoadNetwork

HISTORY_S = 240.0  # the entropy and cost charts' window
SERIES_STEP_S = 0.25  # entropy and path points: at most 4 per second
PENDING_FRAMES = 8192  # per-frame references kept between two consumer visits
COUNTERS = (
    "frames_published",
    "frames_superseded",
    "plans_published",
    "health_published",
    "truth_published",
    "snapshots_served",
    "jpeg_encoded",
    "jpeg_reused",
    "history_restarts",
)


@dataclass(frozen=True, eq=False)
class LatestFrame:
    """The references ``ViewFeed.frame`` stores (nothing copied)."""

    number: int
    time_s: float
    image: np.ndarray
    pose: Pose
    result: FrameResult
    particles: ParticleSet
    engagement: str | None
    wall_s: float


class ViewFeed:
    """Newest-wins hand-off from the live loop to the web view: the loop never waits."""

    def __init__(
        self,
        camera: CameraModel,
        roads: RoadNetwork,
        dt_s: float,
        horizon_steps: int,
        max_particles: int = 2000,
        path_points: int = 600,
    ) -> None:
        self.camera = camera
        self.roads = roads
        self.dt_s = float(dt_s)
        self.horizon_steps = int(horizon_steps)
        self.max_particles = int(max_particles)
        self.counters: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        # producer side, under self._lock
        self._lock = threading.Lock()
        self._latest: LatestFrame | None = None
        self._taken = False
        self._number = 0
        self._version = 0
        self._frames: deque = deque(maxlen=PENDING_FRAMES)  # (time_s, pose, entropy)
        self._plans: deque = deque(maxlen=1024)
        self._truths: deque = deque(maxlen=PENDING_FRAMES)
        self._plan: dict | None = None
        self._health: tuple[dict, dict, dict, float] | None = None
        self._truth: tuple[float, tuple[float, float]] | None = None
        # consumer side, under self._view_lock
        self._view_lock = threading.Lock()
        self._path: deque = deque(maxlen=int(path_points))
        self._truth_path: deque = deque(maxlen=int(path_points))
        series = int(HISTORY_S / SERIES_STEP_S) + 16
        self._entropy: deque = deque(maxlen=series)  # (t, h) at most 4 per second
        self._raw: deque = deque()  # (t, h) every frame, for the realised cost
        self._costs: deque = deque(maxlen=series)  # [t, predicted, bound, realised]
        self._unrealised: list[list] = []
        self._last_t: float | None = None
        self._jpeg_lock = threading.Lock()
        self._jpeg: tuple[int, int, int, bytes] | None = None  # number, quality, width, bytes

    # ---- producer side: O(1), references only --------------------------------------------
    def frame(
        self,
        time_s: float,
        image: np.ndarray,
        pose: Pose,
        result: FrameResult,
        particles: ParticleSet,
        engagement: str | None,
    ) -> None:
        """Publish one processed frame (the image and particle set must not change afterwards)."""
        wall = time.monotonic()
        with self._lock:
            self._number += 1
            self._version += 1
            if self._latest is not None and not self._taken:
                self.counters["frames_superseded"] += 1
            self._latest = LatestFrame(
                self._number, time_s, image, pose, result, particles, engagement, wall
            )
            self._taken = False
            self._frames.append((time_s, pose, result.entropy))
            self.counters["frames_published"] += 1

    def plan(self, record: dict) -> None:
        """Publish a plan record as companion writes it to steps.jsonl (kind "plan")."""
        with self._lock:
            self._version += 1
            self._plan = record
            self._plans.append(record)
            self.counters["plans_published"] += 1

    def health(self, link: dict, video: dict, counters: dict) -> None:
        """Publish the link, video and loop counters (about 2 Hz; shallow copies are kept)."""
        item = (dict(link), dict(video), dict(counters), time.monotonic())
        with self._lock:
            self._version += 1
            self._health = item
            self.counters["health_published"] += 1

    def truth(self, time_s: float, target_ne: tuple[float, float]) -> None:
        """Publish the true target position (simulation only; the tracker never sees it)."""
        with self._lock:
            self._version += 1
            self._truth = (time_s, target_ne)
            self._truths.append((time_s, target_ne))
            self.counters["truth_published"] += 1

    # ---- consumer side --------------------------------------------------------------------
    @property
    def frame_number(self) -> int:
        """How many frames were published (the number of the latest); a cheap change test."""
        return self._number

    @property
    def version(self) -> int:
        """Changes whenever anything was published: a snapshot of the same version is the same."""
        return self._version

    def scene(self) -> dict[str, Any]:
        """What does not change during a run: roads, camera, planner timing."""
        cam = self.camera
        return {
            "roads": roads_json(self.roads),
            "camera": {"width": cam.width, "height": cam.height, "rate_hz": cam.rate_hz},
            "dt_s": self.dt_s,
            "horizon_steps": self.horizon_steps,
            "max_particles": self.max_particles,
        }

    def collect(self) -> None:
        """Take over the references published since the last call and extend the histories
        (the server calls it about once a second even when nobody is watching)."""
        with self._lock:
            frames, self._frames = self._frames, deque(maxlen=PENDING_FRAMES)
            plans, self._plans = self._plans, deque(maxlen=1024)
            truths, self._truths = self._truths, deque(maxlen=PENDING_FRAMES)
        with self._view_lock:
            for t, pose, h in frames:
                self._add_frame(float(t), pose, finite(h))
            for rec in plans:
                self._add_plan(rec)
            for t, ne in truths:
                if not self._truth_path or t - self._truth_path[-1][0] >= SERIES_STEP_S:
                    self._truth_path.append((float(t), ne))
            self._realise()

    def _add_frame(self, t: float, pose: Pose, h: float | None) -> None:
        if self._last_t is not None and t < self._last_t - 1.0:  # clock restart, new replay
            for d in (self._path, self._truth_path, self._entropy, self._raw, self._costs):
                d.clear()
            self._unrealised.clear()
            self.counters["history_restarts"] += 1
        self._last_t = t
        if not self._path or t - self._path[-1][0] >= SERIES_STEP_S:
            self._path.append((t, pose.position_ned[0], pose.position_ned[1]))
        if not self._entropy or t - self._entropy[-1][0] >= SERIES_STEP_S:
            self._entropy.append((t, h))
        self._raw.append((t, np.nan if h is None else h))
        keep_raw = t - (self.horizon_steps + 2) * self.dt_s - 30.0
        while self._raw and self._raw[0][0] < keep_raw:
            self._raw.popleft()
        while self._entropy and self._entropy[0][0] < t - HISTORY_S:
            self._entropy.popleft()
        while self._costs and self._costs[0][0] < t - HISTORY_S:
            self._costs.popleft()

    def _add_plan(self, rec: dict) -> None:
        try:
            best, t = int(rec["best"]), float(rec["time_s"])
            row = [t, finite(rec["cost_mean"][best]), finite(rec["cost_bound"][best]), None]
        except (KeyError, TypeError, ValueError, IndexError):
            return  # the proportional controller predicts no cost
        self._costs.append(row)
        self._unrealised.append(row)
        if len(self._unrealised) > len(self._costs):  # rows no longer shown wait no more
            del self._unrealised[0]

    def _realise(self) -> None:
        """Realised cost of each plan whose horizon has passed (sum of H at t+dt ... t+T dt)."""
        if not self._unrealised or not self._raw:
            return
        span = self.horizon_steps * self.dt_s
        latest = self._raw[-1][0]
        due = [row for row in self._unrealised if latest >= row[0] + span]
        if not due:
            return
        self._unrealised = [row for row in self._unrealised if latest < row[0] + span]
        raw = np.asarray(self._raw, float)
        for row in due:
            cost = realised_cost(raw[:, 0], raw[:, 1], row[0], self.dt_s, self.horizon_steps)
            row[3] = finite(cost)

    def _take(self) -> LatestFrame | None:
        with self._lock:
            if self._latest is not None:
                self._taken = True
            return self._latest

    def snapshot(self, histories: bool = True) -> dict[str, Any]:
        """The view's state, JSON-ready (no NaN): built here, on the consumer's thread. Without
        ``histories`` the slowly growing series (path, entropy, costs, truth path) are left out
        (``"histories": false``): the event stream sends them once a second, the rest each tick,
        which keeps both this thread's and the browser's work small."""
        self.collect()
        fr = self._take()
        with self._lock:
            plan, health, truth = self._plan, self._health, self._truth
            version = self._version
        with self._view_lock:
            self.counters["snapshots_served"] += 1
            if histories:
                path = [[round(float(n), 1), round(float(e), 1)] for _, n, e in self._path]
                ent = list(self._entropy)
                costs = [list(r) for r in self._costs]
                truth_path = [list(ne) for _, ne in self._truth_path]
        now = time.monotonic()
        out: dict[str, Any] = {
            "version": version,
            "histories": histories,
            "frame": fr.number if fr else 0,
            "time_s": finite(fr.time_s) if fr else None,
            "frame_age_s": round(now - fr.wall_s, 2) if fr else None,
            "engagement": fr.engagement if fr else None,
            "plan": plan_view(plan),
            "truth": None,
            "health": None,
            "feed": dict(self.counters),
            **frame_view(fr, self.camera, self.max_particles),
        }
        if histories:
            out["path"] = path
            out["entropy"] = {
                "t": [round(t, 2) for t, _ in ent],
                "h": [finite(h, 4) for _, h in ent],
            }
            out["costs"] = {
                "t": [round(r[0], 2) for r in costs],
                "predicted": [r[1] for r in costs],
                "bound": [r[2] for r in costs],
                "realised": [r[3] for r in costs],
            }
        if truth is not None:
            ne = rounded_ne(truth[1])
            out["truth"] = {"time_s": finite(truth[0]), "ne": ne[0] if ne else None}
            if histories:
                out["truth"]["path"] = rounded_ne(truth_path) if truth_path else []
        if health is not None:
            link, video, counters, wall = health
            out["health"] = {
                "link": jsonable(link),
                "video": jsonable(video),
                "counters": jsonable(counters),
                "age_s": round(now - wall, 2),
            }
        return out

    def overlay_jpeg(self, quality: int = 80, max_width: int = 0) -> tuple[int, bytes] | None:
        """(frame number, JPEG) of the latest frame with detections and particles drawn, scaled
        down to ``max_width`` pixels when wider (0: full size); each frame is drawn and encoded
        at most once (per quality); None before the first frame."""
        import cv2

        fr = self._take()
        if fr is None:
            return None
        with self._jpeg_lock:
            if self._jpeg is not None and self._jpeg[:3] == (fr.number, quality, max_width):
                self.counters["jpeg_reused"] += 1
                return fr.number, self._jpeg[3]
            h = fr.result.entropy
            label = f"t={fr.time_s:7.1f}s H={h:5.2f} {fr.engagement or ''}"
            img = draw_overlay(fr.image, self.camera, fr.particles, fr.pose, fr.result, label)
            if 0 < max_width < img.shape[1]:
                size = (max_width, round(img.shape[0] * max_width / img.shape[1]))
                img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
            if not ok:
                return None
            self._jpeg = (fr.number, quality, max_width, buf.tobytes())
            self.counters["jpeg_encoded"] += 1
            return fr.number, self._jpeg[3]


def frame_view(fr: LatestFrame | None, camera: CameraModel, max_particles: int) -> dict[str, Any]:
    """The map's per-frame part: UAV, footprint, particles, estimate and detections."""
    if fr is None:
        return {
            "uav": None,
            "footprint": [],
            "particles": None,
            "estimate": None,
            "detections": None,
        }
    pose, res = fr.pose, fr.result
    p = pose.position_ned
    fp = camera.footprint(pose)
    return {
        "uav": {
            "ne": [round(float(p[0]), 1), round(float(p[1]), 1)],
            "alt_m": round(pose.altitude_m, 1),
            "yaw": round(pose.yaw, 4),
            "roll": round(pose.roll, 4),
            "pitch": round(pose.pitch, 4),
        },
        "footprint": [] if fp.empty else rounded_ne(fp.polygon),
        "particles": pack_particles(thin_particles(fr.particles, max_particles)),
        "estimate": sigma_ellipse(res.mean_ne, res.cov_ne, 2.0),
        "detections": {
            "count": len(res.detections),
            "used": res.used is not None,
            "ground_ne": None if res.ground_ne is None else rounded_ne(res.ground_ne)[0],
            "entropy": finite(res.entropy, 4),
            "update_ms": finite(res.update_ms, 2),
        },
    }


def plan_view(rec: dict | None) -> dict[str, Any] | None:
    """The last plan as the page draws it: path, P(detect) per candidate, the best's cost."""
    if rec is None:
        return None
    best = rec.get("best")
    cm, cb = rec.get("cost_mean") or [], rec.get("cost_bound") or []
    return {
        "time_s": finite(rec.get("time_s")),
        "plan_ms": finite(rec.get("plan_ms"), 1),
        "airspeed_cmd": finite(rec.get("airspeed_cmd")),
        "path": rounded_ne(rec["planned_path_ne"]) if rec.get("planned_path_ne") else [],
        "sequence": [finite(u, 4) for u in rec.get("sequence") or []],
        "best": best,
        "p_detect": [finite(x, 4) for x in rec.get("p_detect") or []],
        "cost_mean": [finite(x, 4) for x in cm],
        "cost_bound": [finite(x, 4) for x in cb],
        "n_samples": rec.get("n_samples"),
    }
