"""The road network the target drives on: polylines in local NED (north, east) metres.

One network is read from the scenario's ``[[world.roads]]`` tables and shared by the truth motion
(flightsim), the tracker's terrain-dependent motion model (companion) and the renderer (camera), so
all three agree on where the roads are.

Road-following motion (eq. 16): a point within ``capture_m`` of a road centreline is "on the road";
its nominal next position is the point found by moving ``distance`` metres along the polyline from
its foot point on the centreline (wrapping on closed roads, stopping at the ends of open ones).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from infotrack.config import ConfigError, Field, read_table

ROAD_FIELDS = (
    Field("points_m", list, doc="polyline vertices [[north_m, east_m], ...], at least 2"),
    Field("closed", bool, False, doc="true: the last vertex joins the first (a loop)"),
    Field(
        "direction",
        str,
        "both",
        choices=("forward", "backward", "both"),
        doc="travel direction relative to vertex order; 'both' = either way",
    ),
    Field("width_m", float, 6.0, lo=0.5, hi=50.0, doc="drawn road width"),
)


@dataclass(frozen=True)
class Road:
    points: np.ndarray  # (M, 2) north, east
    closed: bool = False
    direction: str = "both"
    width_m: float = 6.0


class RoadNetwork:
    """Polylines with vectorised nearest-point and along-road advance queries."""

    def __init__(self, roads: Sequence[Road], capture_m: float = 10.0) -> None:
        self.roads = tuple(roads)
        self.capture_m = float(capture_m)
        a_list, b_list, poly_list, s0_list = [], [], [], []
        lengths, offsets = [], []
        goff = 0.0
        for k, road in enumerate(self.roads):
            pts = np.asarray(road.points, float)
            if road.closed:
                pts = np.vstack([pts, pts[:1]])
            seg_a, seg_b = pts[:-1], pts[1:]
            seg_len = np.linalg.norm(seg_b - seg_a, axis=1)
            s0 = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
            a_list.append(seg_a)
            b_list.append(seg_b)
            poly_list.append(np.full(len(seg_a), k))
            s0_list.append(s0)
            lengths.append(float(seg_len.sum()))
            offsets.append(goff)
            goff += float(seg_len.sum())
        if self.roads:
            self._a = np.vstack(a_list)
            self._b = np.vstack(b_list)
            self._poly = np.concatenate(poly_list)
            self._s0 = np.concatenate(s0_list)
        else:
            self._a = self._b = np.zeros((0, 2))
            self._poly = np.zeros(0, int)
            self._s0 = np.zeros(0)
        d = self._b - self._a
        self._len = np.linalg.norm(d, axis=1)
        self._dir = d / np.maximum(self._len, 1e-12)[:, None]
        self._poly_len = np.asarray(lengths)
        self._poly_off = np.asarray(offsets)
        self._closed = np.array([r.closed for r in self.roads], bool)
        self._gstart = self._poly_off[self._poly] + self._s0 if self.roads else np.zeros(0)
        sign = {"forward": 1.0, "backward": -1.0, "both": 0.0}
        self._direction = np.array([sign[r.direction] for r in self.roads])

    def __len__(self) -> int:
        return len(self.roads)

    @property
    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Segment start and end points, each (S, 2)."""
        return self._a, self._b

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For (N, 2) points: distance to the nearest centreline, its foot point (N, 2), segment
        index (N,) and unit tangent (N, 2) in vertex order. Empty network: distance is inf."""
        p = np.asarray(points, float).reshape(-1, 2)
        n = len(p)
        if len(self._a) == 0:
            return np.full(n, np.inf), p.copy(), np.zeros(n, int), np.zeros((n, 2))
        rel = p[:, None, :] - self._a[None, :, :]
        t = np.einsum("nsk,sk->ns", rel, self._dir)
        t = np.clip(t, 0.0, self._len[None, :])
        foot = self._a[None, :, :] + t[..., None] * self._dir[None, :, :]
        d2 = np.sum((p[:, None, :] - foot) ** 2, axis=2)
        seg = np.argmin(d2, axis=1)
        rows = np.arange(n)
        return np.sqrt(d2[rows, seg]), foot[rows, seg], seg, self._dir[seg]

    def arc_position(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest road index (N,), arc length along it (N,) and distance to it (N,)."""
        dist, foot, seg, _ = self.nearest(points)
        if len(self._a) == 0:
            return np.zeros(len(dist), int), np.zeros(len(dist)), dist
        s = self._s0[seg] + np.linalg.norm(foot - self._a[seg], axis=1)
        return self._poly[seg], s, dist

    def point_at(self, road: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Point (N, 2) and unit tangent (N, 2) at arc length ``s`` on road ``road`` (wrapped on
        closed roads, clamped to the ends of open ones)."""
        road = np.asarray(road, int)
        s = np.asarray(s, float)
        length = self._poly_len[road]
        s = np.where(
            self._closed[road], np.mod(s, np.maximum(length, 1e-12)), np.clip(s, 0.0, length)
        )
        g = self._poly_off[road] + s
        seg = np.searchsorted(self._gstart, g, side="right") - 1
        first = np.searchsorted(self._poly, road, side="left")
        last = np.searchsorted(self._poly, road, side="right") - 1
        seg = np.clip(seg, first, last)
        t = np.clip(g - self._gstart[seg], 0.0, self._len[seg])
        return self._a[seg] + t[:, None] * self._dir[seg], self._dir[seg]

    def direction_sign(self, road: np.ndarray) -> np.ndarray:
        """+1 forward, -1 backward, 0 either way, per road index."""
        return self._direction[np.asarray(road, int)]

    def advance(
        self,
        points: np.ndarray,
        distance: np.ndarray | float,
        sign: np.ndarray | float,
        arc: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Nominal next positions of (N, 2) points moved ``distance`` along their nearest road in
        direction ``sign`` (+1 vertex order, -1 reverse). Returns (positions (N, 2), on_road (N,));
        points farther than ``capture_m`` from every road are returned unchanged with on_road False.
        ``arc``: the points' ``arc_position`` when the caller has it already.
        """
        p = np.asarray(points, float).reshape(-1, 2)
        road, s, dist = self.arc_position(p) if arc is None else arc
        on = dist <= self.capture_m
        out = p.copy()
        if np.any(on):
            moved, _ = self.point_at(
                road[on],
                s[on] + np.broadcast_to(sign, len(p))[on] * np.broadcast_to(distance, len(p))[on],
            )
            out[on] = moved
        return out, on


def roads_from_config(
    tables: Sequence[Mapping[str, Any]] | None, where: str = "world.roads", capture_m: float = 10.0
) -> RoadNetwork:
    """Build the network from the scenario's ``[[world.roads]]`` array of tables."""
    roads = []
    for i, table in enumerate(tables or []):
        key = f"{where}[{i}]"
        cfg = read_table(table, ROAD_FIELDS, key)
        try:
            pts = np.asarray(cfg["points_m"], float)
        except (TypeError, ValueError):
            raise ConfigError(f"key '{key}.points_m': expected [[north_m, east_m], ...]") from None
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
            raise ConfigError(
                f"key '{key}.points_m': expected at least 2 finite [north_m, east_m] pairs"
            )
        if np.any(np.linalg.norm(np.diff(pts, axis=0), axis=1) < 1e-6):
            raise ConfigError(f"key '{key}.points_m': repeated consecutive vertex")
        roads.append(Road(pts, cfg["closed"], cfg["direction"], cfg["width_m"]))
    return RoadNetwork(roads, capture_m)
