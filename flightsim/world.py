"""The simulated world: flat ground, the shared road network and the truth target (eq. 16).

The target moves in steps of ``dt_s`` exactly as eq. (16) says (the same reading as
``companion.tracking.motion``): on a road (within ``capture_m`` of a centreline) its next position
is the point ``v_nom dt`` along the road from its foot point (``RoadNetwork.advance``) plus
``N(0, q dt I)``; off road it is a random walk ``x + N(0, q dt I)``; ``q`` is
``random_var_m2_per_s``. A road's travel direction comes from its ``direction`` key; on a "both"
road the direction is drawn once from the seed. At the end of an open road the target turns around.
Between steps the position is interpolated linearly, so the truth is defined at any time (frames
at 10 Hz, steps at 1 Hz). ``motion = "scripted"`` follows a piecewise-linear time/position table
(held at its ends), ``"static"`` stays at the start. Same seed, same path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightsim.scenario import TargetConfig
from infotrack.roads import RoadNetwork


@dataclass(frozen=True, eq=False)
class TargetTruth:
    """Where the target really is (for scoring and rendering; never given to the tracker).

    position_ne (2,) m; heading_rad (from north toward east: the road direction of travel on a
    road, else the direction of motion); velocity_ne (2,) m/s over the current step; on_road.
    """

    time_s: float
    position_ne: np.ndarray
    heading_rad: float
    velocity_ne: np.ndarray
    on_road: bool

    def to_dict(self) -> dict[str, float | bool | list[float]]:
        return {
            "time_s": self.time_s,
            "position_ne": [float(x) for x in self.position_ne],
            "heading_rad": self.heading_rad,
            "velocity_ne": [float(x) for x in self.velocity_ne],
            "on_road": self.on_road,
        }


class TargetMotion:
    """Truth target trajectory generated step by step from a ``numpy.random.Generator``."""

    def __init__(self, roads: RoadNetwork, config: TargetConfig) -> None:
        self.roads = roads
        self.config = config
        self.rng = np.random.default_rng(0)
        self._keys: list[np.ndarray] = []
        self._heading: list[float] = []
        self._on: list[bool] = []
        self._sign = np.zeros(len(roads))

    def reset(self, rng: np.random.Generator) -> TargetTruth:
        """Start over at the configured start (time 0)."""
        self.rng = rng
        fixed = self.roads.direction_sign(np.arange(len(self.roads))) if len(self.roads) else []
        self._sign = np.array(
            [s if s != 0 else (1.0 if rng.random() < 0.5 else -1.0) for s in fixed], float
        )
        start = np.asarray(self.config.start_ne, float)
        if self.config.motion == "scripted":
            start = self._scripted(0.0)
        self._keys = [start]
        self._heading = []
        self._on = []
        return self.at(0.0)

    def road_sign(self, road: int) -> float:
        """Travel direction on road ``road``: +1 vertex order, -1 reverse."""
        return float(self._sign[road])

    def at(self, time_s: float) -> TargetTruth:
        """The truth at ``time_s`` >= 0 (steps generated as needed, linear in between)."""
        cfg = self.config
        if cfg.motion == "scripted":
            return self._scripted_truth(time_s)
        dt = cfg.dt_s
        k = max(0, math.floor(time_s / dt + 1e-9))
        while len(self._keys) < k + 2:
            self._step()
        frac = min(max(time_s / dt - k, 0.0), 1.0)
        a, b = self._keys[k], self._keys[k + 1]
        pos = a + frac * (b - a)
        return TargetTruth(float(time_s), pos, self._heading[k], (b - a) / dt, self._on[k])

    def _step(self) -> None:
        cfg = self.config
        x = self._keys[-1]
        dt = cfg.dt_s
        sigma = math.sqrt(cfg.random_var_m2_per_s * dt)
        on = False
        heading = self._heading[-1] if self._heading else 0.0
        nominal = x
        if cfg.motion == "road" and len(self.roads):
            road, _, dist = self.roads.arc_position(x[None])
            if dist[0] <= self.roads.capture_m:
                on = True
                r = int(road[0])
                distance = cfg.v_nom_mps * dt
                moved, _ = self.roads.advance(x[None], distance, self._sign[r])
                _, foot, _, _ = self.roads.nearest(x[None])
                if distance > 0 and np.linalg.norm(moved[0] - foot[0]) < 0.5 * distance:
                    # dead end of an open road: turn around
                    self._sign[r] = -self._sign[r]
                    moved, _ = self.roads.advance(x[None], distance, self._sign[r])
                nominal = moved[0]
                _, _, _, tangent = self.roads.nearest(nominal[None])
                t = tangent[0] * self._sign[r]
                heading = math.atan2(t[1], t[0])
        if cfg.motion == "static":
            new = x.copy()
        else:
            new = nominal + sigma * self.rng.standard_normal(2)
        if not on:
            d = new - x
            if float(d @ d) > 1e-12:
                heading = math.atan2(d[1], d[0])
        self._keys.append(new)
        self._heading.append(heading)
        self._on.append(on)

    def _scripted(self, time_s: float) -> np.ndarray:
        s = self.config.script
        assert s is not None
        return np.array([np.interp(time_s, s[:, 0], s[:, 1]), np.interp(time_s, s[:, 0], s[:, 2])])

    def _scripted_truth(self, time_s: float) -> TargetTruth:
        h = 0.05
        a, b = self._scripted(time_s - h), self._scripted(time_s + h)
        v = (b - a) / (2 * h)
        heading = math.atan2(v[1], v[0]) if float(v @ v) > 1e-12 else 0.0
        pos = self._scripted(time_s)
        on = (
            bool(self.roads.nearest(pos[None])[0][0] <= self.roads.capture_m)
            if len(self.roads)
            else False
        )
        return TargetTruth(float(time_s), pos, heading, v, on)
