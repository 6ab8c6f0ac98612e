"""The likelihoods of the planner's weight columns, anywhere on the ground (for
``planning.column_entropy``).

A column of the fast planner (``planning.scoring``) is one candidate's pose group and one sampled
observation (or a sequence of looks, each with its own observation). Eq. (18) gives its
likelihood a structure the batched entropy uses: inside each look's camera footprint
``log p(z | x)`` is smooth in ``x`` (the bearing Gaussian, times ``1 - P_miss``, or ``P_miss``
for "saw nothing"), outside it is a constant (``log(1 - P_fa)``, or the clutter density, or
``-inf``). ``ColumnLikelihood`` is that interface; ``CameraColumns`` implements it for the camera
sensor (``tracking.camera_sensor``): the footprints as polygons (the image corners' rays on the
ground for level poses, as the planner flies them, else the camera's ``footprint``), the exact
share of a square inside one (``inside_share``), the bearings through ``predict`` and
``log_likelihood_many``. Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from companion.planning import column_kernels
from companion.tracking.camera_sensor import Prediction

BACKEND = "auto"  # the footprint tests: "numpy" (the reference), "compiled" or "auto"


def _compiled() -> bool:
    return BACKEND == "compiled" or (BACKEND == "auto" and column_kernels.COMPILED)


class ColumnLikelihood(Protocol):
    """The columns' likelihoods in the structure of eq. (18): per pose group ``L`` looks, each
    with a footprint; inside it ``log L_l`` is smooth, outside a constant per column; the column's
    log-likelihood is the sum over its looks."""

    group: np.ndarray  # (U,) pose group of each column

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per pose group the corners (G, 2), (G, 2) of a box holding its looks' footprints."""
        ...

    def inside(self, groups: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(L, M) bool: ``points[m]`` (M, 2) inside each look's footprint of ``groups[m]``."""
        ...

    def inside_share(self, groups: np.ndarray, points: np.ndarray, half: float) -> np.ndarray:
        """(L, M) in [0, 1]: the share of the square of half-side ``half`` around ``points[m]``
        inside each look's footprint of ``groups[m]``."""
        ...

    def parts(self, g: int, points: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The inside part ``(L, M, V)`` at ``points`` (as if inside) and the outside constants
        ``(L, V)`` of the columns ``cols`` (all of group ``g``)."""
        ...

    def parts_at(
        self, groups: np.ndarray, points: np.ndarray, pt: np.ndarray, cols: np.ndarray
    ) -> np.ndarray:
        """(L, E) the inside part of column ``cols[e]`` at ``points[pt[e]]`` (M, 2), a point of
        the column's pose group ``groups[pt[e]]`` (``parts`` for many groups at once)."""
        ...

    def outside(self, cols: np.ndarray) -> np.ndarray:
        """(L, V) the outside constants of the columns ``cols`` (as ``parts`` gives them)."""
        ...

    def constant(self, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Which of ``cols`` (V,) have a constant inside part too, with both parts (L, V) (valid
        where constant): the ones ``parts`` need not be asked about."""
        ...

    def scale(self, cols: np.ndarray) -> np.ndarray:
        """(V,) the smallest length (m) over which each column's inside part varies (inf: it
        is constant): a grid resolves the likelihood at a fraction of it."""
        ...


class CameraColumns:
    """``ColumnLikelihood`` of the camera sensor: ``looks[g]`` the posed sensor(s)
    (``CameraSensor.at(pose)``: one, or a sequence of looks, as many in every group) of pose
    group ``g``, ``group`` (U,) each column's group, ``z`` (U, obs_dim), or (U, L, obs_dim) with
    several looks, what it saw (NaN rows: nothing)."""

    def __init__(self, looks: Sequence[Any], group: np.ndarray, z: np.ndarray) -> None:
        self.looks = [list(v) if isinstance(v, list | tuple) else [v] for v in looks]
        self.group = np.asarray(group, int).reshape(-1)
        z = np.asarray(z, float)
        self.z = z[:, None, :] if z.ndim == 2 else z
        if len(self.z) != len(self.group):
            raise ValueError(f"z has {len(self.z)} rows for {len(self.group)} columns")
        if len({len(v) for v in self.looks}) > 1 or self.z.shape[1] != len(self.looks[0]):
            raise ValueError("every pose group needs as many looks, and z one row per look")
        self._bounds: tuple | None = None
        self._polys: list | None = None
        self._quads: np.ndarray | None = None  # (G, L, 4, 2) when every footprint is level
        self._edges: tuple | None = None
        self._empty: np.ndarray | None = None
        s0 = self.looks[0][0]
        cam = s0.sensor.camera
        one = all(s.sensor is s0.sensor for v in self.looks for s in v)
        self._plain = one and s0.sensor.detection_range_m is None
        level = one and all(
            s.pose.pitch == 0.0 and s.pose.altitude_m == s0.pose.altitude_m
            for v in self.looks
            for s in v
        )
        self._level = level and cam.dist.size == 0 and cam.K[0, 1] == 0.0
        # the batched paths (one transform per look, all groups at once): the camera's fast
        # in_footprint (undistorted pinhole) and, for parts, two-angle bearings without range
        self._linear = one and cam.dist.size == 0 and cam.K[0, 1] == 0.0
        self._bearings = self._plain and self._linear and s0.sensor.measurement == "bearing2"
        self._transforms: tuple | None = None
        self._outside: np.ndarray | None = None
        self._poses = np.array(
            [[[s.pose.position_ned[0], s.pose.position_ned[1], s.pose.yaw, s.pose.roll]
              for s in v] for v in self.looks]
        )  # fmt: skip

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if self._bounds is None:
            polys = self.polygons()
            if self._quads is not None:  # every footprint a level quadrilateral: at once
                pts = self._quads.reshape(len(self._quads), -1, 2)
                pad = 1.0 + 1e-6 * np.max(np.abs(pts), axis=(1, 2))
                self._bounds = (pts.min(axis=1) - pad[:, None], pts.max(axis=1) + pad[:, None])
                return self._bounds
            lo = np.full((len(self.looks), 2), np.inf)
            hi = np.full((len(self.looks), 2), -np.inf)
            for g, v in enumerate(polys):
                pts = np.vstack(v)
                if len(pts):
                    pad = 1.0 + 1e-6 * float(np.max(np.abs(pts)))
                    lo[g], hi[g] = pts.min(axis=0) - pad, pts.max(axis=0) + pad
            self._bounds = (lo, hi)
        return self._bounds

    def polygons(self) -> list[list[np.ndarray]]:
        """Per pose group and look the footprint (P, 2), counter-clockwise (north, east): the
        image corners' rays on the ground for a level pose within range, else the camera's own
        ``footprint`` polygon (cut at the horizon and the range)."""
        if self._polys is None:
            corners = self._level_corners() if self._level else None
            rmax = self.looks[0][0].sensor.camera.footprint_max_range_m
            ok = np.zeros((len(self.looks), len(self.looks[0])), bool)
            if corners is not None:  # (all looks at once; area: the shoelace sum, in order)
                d2 = np.sum((corners - self._poses[:, :, None, :2]) ** 2, axis=3)
                ok = np.all(np.isfinite(corners), axis=(2, 3)) & ~np.any(d2 > rmax * rmax, axis=2)
                nxt = np.roll(corners, -1, axis=2)
                t = corners[..., 0] * nxt[..., 1] - nxt[..., 0] * corners[..., 1]
                area = 0.5 * (((t[..., 0] + t[..., 1]) + t[..., 2]) + t[..., 3])
                corners = np.where((area < 0.0)[..., None, None], corners[:, :, ::-1], corners)
                if np.all(ok):
                    self._quads = corners
            out = []
            for g, v in enumerate(self.looks):
                row = []
                for k, s in enumerate(v):
                    if ok[g, k]:
                        row.append(corners[g, k])
                        continue
                    quad = s.sensor.camera.footprint(s.pose).polygon
                    area = 0.5 * np.sum(
                        quad[:, 0] * np.roll(quad[:, 1], -1) - np.roll(quad[:, 0], -1) * quad[:, 1]
                    )
                    row.append(quad[::-1] if area < 0.0 else quad)
                out.append(row)
            self._polys = out
        return self._polys

    def inside_share(self, groups: np.ndarray, points: np.ndarray, half: float) -> np.ndarray:
        """The share of each square inside the footprint polygon: per edge the exact share of
        the square on its inner side (the distribution of ``n . u`` over the square is
        trapezoidal), their product (exact where one edge crosses the square)."""
        if self._edges is None:  # every polygon's edges: inward unit normals, offsets (G, L, E)
            self._edges = self._polygon_edges()
        normal, offset = self._edges
        groups = np.asarray(groups, int)
        if _compiled():
            pts = np.ascontiguousarray(points, float)
            return column_kernels.inside_share(groups, pts, normal, offset, float(half))
        n = normal[groups]  # (M, L, E, 2)
        d = np.einsum("mlek,mk->mle", n, points) - offset[groups]
        share = _half_plane_share(d, half * np.abs(n[..., 0]), half * np.abs(n[..., 1]))
        return np.prod(share, axis=2).T

    def _polygon_edges(self) -> tuple[np.ndarray, np.ndarray]:
        polys = self.polygons()
        q = self._quads
        if q is not None:  # level quadrilaterals: every look at once
            edge = np.roll(q, -1, axis=2) - q
            length = np.hypot(edge[..., 0], edge[..., 1])
            if np.all(length > 0.0):
                n = np.stack([-edge[..., 1], edge[..., 0]], axis=-1) / length[..., None]
                return n, n[..., 0] * q[..., 0] + n[..., 1] * q[..., 1]
        e_n = max(len(p) for v in polys for p in v)
        normal = np.zeros((len(polys), len(polys[0]), e_n, 2))
        offset = np.full((len(polys), len(polys[0]), e_n), -np.inf)  # (padding: no edge)
        for g, v in enumerate(polys):
            for k, poly in enumerate(v):
                if len(poly) < 3:
                    offset[g, k] = np.inf  # sees nothing
                    continue
                edge = np.roll(poly, -1, axis=0) - poly
                length = np.hypot(edge[:, 0], edge[:, 1])
                ok = length > 0.0
                n = np.stack([-edge[:, 1], edge[:, 0]], axis=1)[ok] / length[ok, None]
                normal[g, k, : len(n)] = n
                offset[g, k, : len(n)] = np.sum(n * poly[ok], axis=1)
        return normal, offset

    def _level_corners(self) -> np.ndarray:
        """(G, L, 4, 2) where the image corners' rays meet the ground (NaN for a ray at or above
        the horizon): the footprint (before any range cut) is their convex hull."""
        s0 = self.looks[0][0]
        cam = s0.sensor.camera
        w, h = cam.width - 0.5, cam.height - 0.5
        px = np.array([[-0.5, -0.5], [w, -0.5], [w, h], [-0.5, h]])
        xy = cam.undistort_normalized(px)
        ray_b = np.hstack([xy, np.ones((4, 1))]) @ cam.R_cam_body  # body frame (4, 3)
        n, e, yaw, roll = (self._poses[..., k][..., None] for k in range(4))
        if cam.stabilise != "none":
            roll = np.zeros_like(roll)
        cr, sr, cy, sy = np.cos(roll), np.sin(roll), np.cos(yaw), np.sin(yaw)
        fwd = ray_b[:, 0]
        rgt = cr * ray_b[:, 1] - sr * ray_b[:, 2]
        down = sr * ray_b[:, 1] + cr * ray_b[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(down > 1e-9, s0.pose.altitude_m / down, np.nan)
        return np.stack([n + t * (cy * fwd - sy * rgt), e + t * (sy * fwd + cy * rgt)], axis=-1)

    def transforms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per pose group and look the world-to-camera rotation (G, L, 3, 3), translation
        (G, L, 3) (``x_cam = R x + t`` of a ground point) and the camera's position (G, L, 2)."""
        if self._transforms is None:
            shape = (len(self.looks), len(self.looks[0]))
            rot, tr, pos = np.empty((*shape, 3, 3)), np.empty((*shape, 3)), np.empty((*shape, 2))
            for g, v in enumerate(self.looks):
                for k, s in enumerate(v):
                    r, c = s.sensor.camera.world_to_camera(s.pose)
                    rot[g, k], tr[g, k], pos[g, k] = r, -r @ c, s.pose.position_ned[:2]
            self._transforms = (rot, tr, pos)
        return self._transforms

    def _camera_xyz(self, k: int, groups: np.ndarray, points: np.ndarray) -> tuple:
        """Look ``k``'s camera coordinates of ground points, each point in its group's pose (as
        ``CameraModel._ground_xyz``, operation for operation)."""
        rot, tr, _ = self.transforms()
        r, t = rot[groups, k], tr[groups, k]
        n, e = points[:, 0], points[:, 1]
        return tuple(r[:, i, 0] * n + r[:, i, 1] * e + t[:, i] for i in range(3))

    def inside(self, groups: np.ndarray, points: np.ndarray) -> np.ndarray:
        groups = np.asarray(groups, int)
        n_looks = len(self.looks[0])
        out = np.zeros((n_looks, len(points)), bool)
        if len(points) == 0:
            return out
        if self._linear:  # the camera's fast path for every group at once
            cam = self.looks[0][0].sensor.camera
            fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
            rot, tr, pos = self.transforms()
            alt = np.array([[s.pose.altitude_m > 0.0 for s in v] for v in self.looks])
            if _compiled():
                return column_kernels.inside_linear(
                    groups, np.ascontiguousarray(points, float), rot, tr, pos, alt, cam.K,
                    float(cam.width), float(cam.height), cam.footprint_max_range_m**2,
                )  # fmt: skip
            for k in range(n_looks):
                x, y, z = self._camera_xyz(k, groups, points)
                u, v = fx * x, fy * y
                dn = points[:, 0] - pos[groups, k, 0]
                de = points[:, 1] - pos[groups, k, 1]
                out[k] = (
                    (z > 1e-9)
                    & (u >= -(cx + 0.5) * z)
                    & (u <= (cam.width - 0.5 - cx) * z)
                    & (v >= -(cy + 0.5) * z)
                    & (v <= (cam.height - 0.5 - cy) * z)
                    & (dn * dn + de * de <= cam.footprint_max_range_m**2)
                    & alt[groups, k]
                )
            return out
        order = np.argsort(groups, kind="stable")  # one footprint test per pose and look
        gs = groups[order]
        cut = np.flatnonzero(np.diff(gs)) + 1
        for a, b in zip(np.r_[0, cut], np.r_[cut, len(gs)], strict=True):
            sel = order[a:b]
            for k, s in enumerate(self.looks[gs[a]]):
                out[k, sel] = s.sensor.camera.in_footprint(s.pose, points[sel])
        return out

    def parts(self, g: int, points: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        looks = self.looks[g]
        ll_in = np.empty((len(looks), len(points), len(cols)))
        ll_out = np.empty((len(looks), len(cols)))
        for i, s in enumerate(looks):
            z = self.z[cols, i]
            dim = s.sensor.obs_dim
            if np.all(np.isnan(z[:, 0])):  # nothing seen: no bearings needed
                bearing, pm = np.zeros((len(points), dim)), s.miss_probability(points)
            else:
                pred = s.predict(points)
                bearing, pm = pred.bearing, pred.p_miss
            if len(points):
                inner = Prediction(np.ones(len(points), bool), bearing, pm)
                ll_in[i] = s.log_likelihood_many(inner, z).T
            outer = Prediction(np.zeros(1, bool), np.zeros((1, dim)), s.sensor.p_miss)
            ll_out[i] = s.log_likelihood_many(outer, z)[:, 0]
        return ll_in, ll_out

    def outside(self, cols: np.ndarray) -> np.ndarray:
        if self._outside is None:
            out = np.empty((self.z.shape[1], len(self.z)))
            for g in range(len(self.looks)) if not self._plain else ():
                mine = np.flatnonzero(self.group == g)
                out[:, mine] = self.parts(g, np.zeros((0, 2)), mine)[1]
            for i in range(self.z.shape[1]) if self._plain else ():  # one sensor: all at once
                s = self.looks[0][i]
                outer = Prediction(
                    np.zeros(1, bool), np.zeros((1, s.sensor.obs_dim)), s.sensor.p_miss
                )
                out[i] = s.log_likelihood_many(outer, self.z[:, i])[:, 0]
            self._outside = out
        return self._outside[:, np.asarray(cols, int)]

    def parts_at(
        self, groups: np.ndarray, points: np.ndarray, pt: np.ndarray, cols: np.ndarray
    ) -> np.ndarray:
        groups, pt, cols = (np.asarray(a, int).reshape(-1) for a in (groups, pt, cols))
        out = np.empty((self.z.shape[1], len(pt)))
        if not self._bearings:  # per pose group through ``parts``
            for g in np.unique(groups[pt]):
                at = np.flatnonzero(groups[pt] == g)
                used, ui = np.unique(pt[at], return_inverse=True)
                mine, ci = np.unique(cols[at], return_inverse=True)
                out[:, at] = self.parts(int(g), points[used], mine)[0][:, ui.reshape(-1), ci]
            return out
        s = self.looks[0][0].sensor  # (log_likelihood_many's inside branch, per entry)
        pfa = s.false_alarm_prob
        with np.errstate(divide="ignore"):
            log_pm = np.log(s.p_miss)
            log_hit = np.log1p(-np.asarray(s.p_miss, float))
            log_empty_in = log_pm + math.log1p(-pfa)
        log_norm = 0.5 * s.obs_dim * math.log(2.0 * math.pi * s.sigma**2)
        for k in range(self.z.shape[1]):
            x, y, z = self._camera_xyz(k, groups, points)
            zs = self.z[cols, k]
            d0 = zs[:, 0] - np.arctan2(x, z)[pt]
            d1 = zs[:, 1] - np.arctan2(y, z)[pt]
            log_det = log_hit + (-0.5 * (d0 * d0 + d1 * d1) / s.sigma**2 - log_norm)
            if pfa > 0.0:
                log_det = np.logaddexp(log_det, log_pm + (math.log(pfa) + s.clutter_log_density))
            out[k] = np.where(np.isnan(zs[:, 0]), log_empty_in, log_det)
        return out

    def scale(self, cols: np.ndarray) -> np.ndarray:
        """A detection's bearing noise on the ground, at the altitude (the nadir case: slant
        views spread it), narrower by the square root of the looks that saw something."""
        s0 = self.looks[0][0]
        seen = np.sum(~np.isnan(self.z[cols, :, 0]), axis=1)
        with np.errstate(divide="ignore"):
            return np.where(seen > 0, s0.pose.altitude_m * s0.sensor.sigma / np.sqrt(seen), np.inf)

    def constant(self, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._empty is None:  # "saw nothing" without a detection range: P_miss inside
            s = self.looks[0][0]
            z = np.full((1, s.sensor.obs_dim), np.nan)
            pred = Prediction(np.array([True, False]), np.zeros((2, z.shape[1])), s.sensor.p_miss)
            self._empty = s.log_likelihood_many(pred, z)[0]
        empty = np.all(np.isnan(self.z[cols, :, 0]), axis=1) & self._plain
        shape = (self.z.shape[1], len(cols))
        return empty, np.full(shape, self._empty[0]), np.full(shape, self._empty[1])


def _half_plane_share(d: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Share of the square ``[-s, s]^2`` (projected half-widths ``a = s |n_x|``, ``b = s |n_y|``
    along the unit normal ``n``) where ``n . u >= -d``: ``1 - F(-d)``, ``F`` the distribution of
    the sum of uniforms on ``[-a, a]`` and ``[-b, b]`` (trapezoidal density). ``d = inf``: 1."""
    a, b = np.maximum(a, b), np.minimum(a, b)
    t = -np.asarray(d, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        thin = b <= 1e-9 * a
        f_thin = np.clip((t + a) / (2.0 * a), 0.0, 1.0)
        low = np.clip(t + a + b, 0.0, 2.0 * b) ** 2 / (8.0 * a * b)
        mid = (t + a) / (2.0 * a)
        high = 1.0 - np.clip(a + b - t, 0.0, None) ** 2 / (8.0 * a * b)
        f = np.where(t <= -a + b, low, np.where(t <= a - b, mid, high))
        f = np.where(thin, f_thin, f)
    f = np.where(np.isposinf(t), 1.0, np.where(np.isneginf(t), 0.0, f))
    return 1.0 - np.clip(f, 0.0, 1.0)
