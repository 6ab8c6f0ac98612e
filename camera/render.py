"""Synthetic camera frames of a flat ground scene with roads, distractors and the target vehicle.

``GroundScene`` is the world's appearance: a procedural terrain texture (grass and soil value
noise) generated deterministically from a seed, the roads of the shared ``RoadNetwork`` and
optional distractor patches (cars, some close to the target's colour, litter, tarps). It is
produced on demand in square tiles (``tile_px`` texels of ``texel_m`` metres) kept in a bounded
LRU cache, so any area (2 km x 2 km at 0.25 m is about 1000 tiles, 190 MB) works within
``tile_cache_mb``. Coarser tiles (levels: texel size doubled per level) serve oblique views whose
footprint would need more than ``_MAX_MOSAIC`` texels at full resolution.

``SceneRenderer.render`` warps a mosaic of the tiles under the footprint into the image with the
ground-to-image homography (cv2.warpPerspective), paints sky where rays miss the ground and haze
beyond ``max_range_m``, draws the target as an oriented box from its projected corners with exact
sub-pixel area coverage (supersampled in a small window), applies the lens distortion (remap),
then optional exposure, blur and sensor noise.

Tile (i, j) at level L covers north [i S, (i+1) S) and east [j S, (j+1) S), S = tile_px texel_L;
texture rows run from north (row 0) to south, columns from west to east.
"""

from __future__ import annotations

import colorsys
import math
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from camera.config import ConfigError, Field, read_table
from camera.geometry import CameraModel, Pose, _clip_half_plane
from camera.roads import RoadNetwork

_MAX_MOSAIC = 2048  # texels along the longer side of the per-frame mosaic
_CELL_M = 50.0  # distractor cells (independent of the tile level)
_MAX_DISTRACTOR_M = 16.0
_SUPERSAMPLE = 4
_COARSE = 4  # texels between the coarse colour samples of a tile

GRASS_BGR = (np.array([42.0, 124.0, 78.0]), np.array([38.0, 104.0, 96.0]))
SOIL_BGR = np.array([72.0, 102.0, 136.0])
ROAD_BGR = np.array([92.0, 94.0, 98.0])


def _bgr_field(name: str, default: tuple[int, int, int], doc: str) -> Field:
    return Field(name, list, list(default), doc=doc)


TARGET_FIELDS: tuple[Field, ...] = (
    Field("length_m", float, 4.5, lo=0.2, hi=50.0, doc="target box length (along heading)"),
    Field("width_m", float, 2.0, lo=0.2, hi=20.0, doc="target box width"),
    _bgr_field("colour_bgr", (0, 90, 255), "target colour [blue, green, red] 0-255"),
)

RENDER_FIELDS: tuple[Field, ...] = (
    Field("seed", int, 0, lo=0, doc="texture and distractor seed"),
    Field("texel_m", float, 0.25, lo=0.02, hi=5.0, doc="ground texture resolution"),
    Field("tile_px", int, 256, lo=32, hi=2048, doc="texture tile size in texels"),
    Field("tile_cache_mb", float, 256.0, lo=8.0, hi=4096.0, doc="texture tile cache bound"),
    Field("distractors", bool, True, doc="draw distractor patches"),
    Field("distractor_density_per_ha", float, 6.0, lo=0.0, hi=200.0, doc="distractors/hectare"),
    Field(
        "max_range_m", float, 800.0, lo=10.0, doc="ground drawn up to this distance; haze beyond"
    ),
    _bgr_field("sky_bgr", (235, 206, 170), "sky colour"),
    _bgr_field("haze_bgr", (170, 180, 170), "colour of ground beyond max_range_m"),
    Field("noise_sigma", float, 2.0, lo=0.0, hi=50.0, doc="sensor noise std (grey levels)"),
    Field("blur_sigma_px", float, 0.0, lo=0.0, hi=10.0, doc="Gaussian blur std"),
    Field("exposure_gain", float, 1.0, lo=0.05, hi=10.0, doc="brightness gain"),
    Field("exposure_jitter", float, 0.0, lo=0.0, hi=1.0, doc="per-frame std of log gain"),
)


def _read_bgr(value: Any, key: str) -> tuple[int, int, int]:
    ok = (
        isinstance(value, list)
        and len(value) == 3
        and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255 for v in value)
    )
    if not ok:
        raise ConfigError(f"key '{key}': expected [blue, green, red] integers 0-255, got {value!r}")
    return (int(value[0]), int(value[1]), int(value[2]))


@dataclass(frozen=True)
class TargetAppearance:
    """The target vehicle seen from above: an oriented box of a uniform colour."""

    length_m: float = 4.5
    width_m: float = 2.0
    colour_bgr: tuple[int, int, int] = (0, 90, 255)

    @classmethod
    def from_config(
        cls, table: Mapping[str, Any] | None, where: str = "render.target"
    ) -> TargetAppearance:
        cfg = read_table(table, TARGET_FIELDS, where)
        return cls(
            cfg["length_m"], cfg["width_m"], _read_bgr(cfg["colour_bgr"], f"{where}.colour_bgr")
        )

    def corners(self, centre_ne: np.ndarray, heading_rad: float) -> np.ndarray:
        """Ground corners (4, 2) north/east of the box centred at ``centre_ne`` with the given
        heading (radians from north toward east)."""
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        fwd, right = np.array([c, s]), np.array([-s, c])
        hl, hw = 0.5 * self.length_m, 0.5 * self.width_m
        return np.asarray(centre_ne, float) + np.array(
            [
                hl * fwd - hw * right,
                hl * fwd + hw * right,
                -hl * fwd + hw * right,
                -hl * fwd - hw * right,
            ]
        )


# ---- deterministic hashing ------------------------------------------------------------------
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _hash_uniform(seed: int, salt: int, ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
    """Uniform [0, 1) values that depend only on (seed, salt, ia, ib) (splitmix64 finaliser)."""
    with np.errstate(over="ignore"):
        x = (
            ia.astype(np.int64).astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
            + ib.astype(np.int64).astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
            + np.uint64((seed * 0x165667B19E3779F9 + salt * 0x27D4EB2F165667C5) % 2**64)
        )
        x ^= x >> np.uint64(30)
        x *= _M1
        x ^= x >> np.uint64(27)
        x *= _M2
        x ^= x >> np.uint64(31)
    return (x >> np.uint64(11)).astype(np.float64) * (1.0 / 2**53)


def _interp_matrix(coords: np.ndarray, spacing: float) -> tuple[np.ndarray, int]:
    """Smoothstep interpolation weights (n, k) from lattice values at multiples of ``spacing``
    to ``coords``; returns the weights and the first lattice index."""
    q = coords / spacing
    k = np.floor(q).astype(np.int64)
    f = q - k
    f = f * f * (3.0 - 2.0 * f)
    k0 = int(k.min())
    m = np.zeros((len(coords), int(k.max()) - k0 + 2))
    rows = np.arange(len(coords))
    m[rows, k - k0] = 1.0 - f
    m[rows, k - k0 + 1] = f
    return m, k0


@dataclass(frozen=True)
class Distractor:
    centre_ne: np.ndarray
    heading_rad: float
    length_m: float
    width_m: float
    colour_bgr: tuple[float, float, float]
    kind: str


def _hsv_to_bgr(h_deg: float, s: float, v: float) -> tuple[float, float, float]:
    """BGR 0-255 of a hue in degrees and saturation/value in [0, 1]."""
    r, g, b = colorsys.hsv_to_rgb((h_deg % 360.0) / 360.0, s, v)
    return (255.0 * b, 255.0 * g, 255.0 * r)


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


class GroundScene:
    """Procedural ground appearance over the road network, generated per tile on demand."""

    def __init__(
        self,
        roads: RoadNetwork,
        seed: int = 0,
        *,
        texel_m: float = 0.25,
        tile_px: int = 256,
        tile_cache_mb: float = 256.0,
        distractors: bool = True,
        distractor_density_per_ha: float = 6.0,
    ) -> None:
        self.roads = roads
        self.seed = int(seed)
        self.texel_m = float(texel_m)
        self.tile_px = int(tile_px)
        self.distractors = bool(distractors)
        self.distractor_density_per_ha = float(distractor_density_per_ha)
        tile_bytes = self.tile_px * self.tile_px * 3
        self.cache_tiles = max(4, int(tile_cache_mb * 2**20 // tile_bytes))
        self._tiles: OrderedDict[tuple[int, int, int], np.ndarray] = OrderedDict()
        self._cells: dict[tuple[int, int], list[Distractor]] = {}
        self._details: dict[int, np.ndarray] = {}
        a, b = roads.segments
        widths = []
        for road in roads.roads:
            nseg = len(road.points) - 1 + (1 if road.closed else 0)
            widths.extend([road.width_m] * nseg)
        self._seg_a, self._seg_b = a, b
        self._seg_w = np.asarray(widths, float)
        self.tiles_generated = 0

    @classmethod
    def from_config(
        cls, table: Mapping[str, Any] | None, roads: RoadNetwork, where: str = "render"
    ) -> GroundScene:
        cfg = read_table(table, RENDER_FIELDS, where, allow_extra=("target",))
        return cls(
            roads,
            cfg["seed"],
            texel_m=cfg["texel_m"],
            tile_px=cfg["tile_px"],
            tile_cache_mb=cfg["tile_cache_mb"],
            distractors=cfg["distractors"],
            distractor_density_per_ha=cfg["distractor_density_per_ha"],
        )

    def tile_size_m(self, level: int) -> float:
        return self.tile_px * self.texel_m * 2**level

    # ---- distractors ----------------------------------------------------------------------
    def distractors_in_cell(self, ci: int, cj: int) -> list[Distractor]:
        """The distractors whose centres lie in the 50 m cell (ci, cj) (deterministic)."""
        key = (ci, cj)
        if key in self._cells:
            return self._cells[key]
        out: list[Distractor] = []
        if self.distractors and self.distractor_density_per_ha > 0.0:
            rng = np.random.default_rng([self.seed, 7919, ci + 2**31, cj + 2**31])
            lam = self.distractor_density_per_ha * _CELL_M * _CELL_M / 1e4
            for _ in range(int(rng.poisson(lam))):
                out.append(self._random_distractor(rng, ci, cj))
        if len(self._cells) > 100_000:
            self._cells.clear()
        self._cells[key] = out
        return out

    @staticmethod
    def _random_distractor(rng: np.random.Generator, ci: int, cj: int) -> Distractor:
        centre = (np.array([ci, cj]) + rng.uniform(0.0, 1.0, 2)) * _CELL_M
        heading = float(rng.uniform(-math.pi, math.pi))
        u = rng.uniform()
        if u < 0.40:  # ordinary cars: white, silver, dark, blue, green
            kind, length, width = "car", rng.uniform(3.8, 5.2), rng.uniform(1.6, 2.0)
            colour = [
                (235.0, 235.0, 235.0),
                (170.0, 168.0, 165.0),
                (40.0, 40.0, 45.0),
                (150.0, 60.0, 20.0),
                (40.0, 90.0, 30.0),
            ][int(rng.integers(5))]
        elif u < 0.65:  # close to the target colour: same hue, washed out (rust, brick, tan)
            kind, length, width = "near_hue_low_sat", rng.uniform(3.5, 6.0), rng.uniform(1.6, 3.0)
            colour = _hsv_to_bgr(
                rng.uniform(14.0, 30.0), rng.uniform(0.35, 0.55), rng.uniform(0.5, 0.9)
            )
        elif u < 0.85:  # close to the target colour: saturated red or amber
            kind, length, width = "near_hue_sat", rng.uniform(3.8, 5.2), rng.uniform(1.6, 2.0)
            hue = rng.uniform(0.0, 5.0) if rng.uniform() < 0.5 else rng.uniform(46.0, 56.0)
            colour = _hsv_to_bgr(hue, rng.uniform(0.85, 1.0), rng.uniform(0.8, 1.0))
        elif u < 0.95:  # target-coloured litter, far too small
            kind, length, width = "litter", rng.uniform(0.2, 0.7), rng.uniform(0.2, 0.7)
            colour = _hsv_to_bgr(rng.uniform(18.0, 24.0), 1.0, 1.0)
        else:  # red tarp or roof: a hue below the target's, and far too large
            kind, length, width = "tarp", rng.uniform(11.0, 16.0), rng.uniform(10.0, 14.0)
            colour = _hsv_to_bgr(
                rng.uniform(5.0, 9.0), rng.uniform(0.9, 1.0), rng.uniform(0.85, 1.0)
            )
        return Distractor(centre, heading, float(length), float(width), colour, kind)

    def distractors_near(self, ne_min: np.ndarray, ne_max: np.ndarray) -> list[Distractor]:
        """Distractors whose centres lie in the cells overlapping the box (north/east, metres)
        grown by the largest distractor size."""
        lo = np.floor((np.asarray(ne_min) - _MAX_DISTRACTOR_M) / _CELL_M).astype(int)
        hi = np.floor((np.asarray(ne_max) + _MAX_DISTRACTOR_M) / _CELL_M).astype(int)
        out: list[Distractor] = []
        for ci in range(lo[0], hi[0] + 1):
            for cj in range(lo[1], hi[1] + 1):
                out.extend(self.distractors_in_cell(ci, cj))
        return out

    # ---- tiles ----------------------------------------------------------------------------
    def tile(self, level: int, i: int, j: int) -> np.ndarray:
        """Texture tile (tile_px, tile_px, 3) uint8 BGR at ``level`` (LRU-cached)."""
        key = (level, i, j)
        t = self._tiles.get(key)
        if t is not None:
            self._tiles.move_to_end(key)
            return t
        t = self._make_tile(level, i, j)
        self._tiles[key] = t
        while len(self._tiles) > self.cache_tiles:
            self._tiles.popitem(last=False)
        return t

    def texel_centres(self, level: int, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        """North coordinates of the tile's rows and east coordinates of its columns."""
        s = self.texel_m * 2**level
        size = self.tile_size_m(level)
        k = np.arange(self.tile_px) + 0.5
        return (i + 1) * size - k * s, j * size + k * s

    def _noise(self, north: np.ndarray, east: np.ndarray, salt: int, spacing: float) -> np.ndarray:
        """Value noise in [-0.5, 0.5] at the texel centres: hashed lattice values every
        ``spacing`` metres, smoothstep-interpolated separably (gathers, not BLAS: faster on a
        busy machine and the same everywhere, so tiles join seamlessly)."""

        def axis(coords: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, int]:
            q = coords / spacing
            k = np.floor(q).astype(np.int64)
            f = q - k
            k0 = int(k.min())
            return k - k0, (f * f * (3.0 - 2.0 * f)).astype(np.float32), k0, int(k.max()) - k0 + 2

        kn, fn, n0, nn = axis(north)
        ke, fe, e0, ne = axis(east)
        gi, gj = np.meshgrid(np.arange(nn) + n0, np.arange(ne) + e0, indexing="ij")
        v = (_hash_uniform(self.seed, salt, gi, gj) - 0.5).astype(np.float32)
        rows = v[kn] + (v[kn + 1] - v[kn]) * fn[:, None]
        out = rows[:, ke] + (rows[:, ke + 1] - rows[:, ke]) * fe[None, :]
        return np.ascontiguousarray(out)

    def _detail(self, level: int) -> np.ndarray:
        """Fine brightness detail (tile_px, tile_px, 3) float32 factors, periodic over one tile so
        every tile reuses it (octaves of about 3, 1.1 and 0.55 m; per-texel grain at level 0)."""
        d = self._details.get(level)
        if d is not None:
            return d
        n, s = self.tile_px, self.texel_m * 2**level
        size = n * s
        centres = np.arange(n) + 0.5
        total = np.zeros((n, n))
        for salt, spacing, amp in ((5, 3.0, 0.6), (6, 1.1, 0.5), (7, 0.55, 0.4)):
            cells = max(1, round(size / spacing))
            if size / cells < 2.0 * s:
                continue
            m, k0 = _interp_matrix(centres, n / cells)
            k = (np.arange(m.shape[1]) + k0) % cells
            gi, gj = np.meshgrid(k, k, indexing="ij")
            v = _hash_uniform(self.seed, salt + 16 * level, gi, gj) - 0.5
            total += amp * (m @ v @ m.T)
        factor = 1.0 + 0.45 * total
        if level == 0:
            gi, gj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
            factor += (_hash_uniform(self.seed, 8, gi, gj) - 0.5) * 0.08
        d = np.ascontiguousarray(np.repeat(factor.astype(np.float32)[..., None], 3, axis=2))
        self._details[level] = d
        return d

    def _make_tile(self, level: int, i: int, j: int) -> np.ndarray:
        """Ground colour from the coarse noise (soil patches, two grasses) sampled every
        ``_COARSE`` texels on a grid that includes the tile's edges (shared with the neighbours,
        so tiles join), bilinearly upsampled, times the periodic fine detail; then roads and
        distractors."""
        s = self.texel_m * 2**level
        size = self.tile_size_m(level)
        k = np.arange(self.tile_px // _COARSE + 1) * (_COARSE * s)
        north, east = (i + 1) * size - k, j * size + k

        def octave(salt: int, spacing: float) -> np.ndarray | float:
            return self._noise(north, east, salt, spacing) if spacing >= 2.0 * s else 0.0

        soil = octave(1, 70.0) + 0.5 * octave(2, 23.0) + 0.25 * octave(3, 7.0)
        m = np.clip((soil - 0.12) / 0.12 + 0.5, 0.0, 1.0).astype(np.float32)[..., None]
        g_mix = np.clip(0.5 + 1.5 * octave(4, 31.0), 0.0, 1.0).astype(np.float32)[..., None]
        g0, g1, soil_c = (c.astype(np.float32) for c in (*GRASS_BGR, SOIL_BGR))
        coarse = g0 + (g1 - g0) * g_mix
        coarse += (soil_c - coarse) * m
        # texel centre x + 0.5 lies at sample coordinate (x + 0.5) / _COARSE
        a = 1.0 / _COARSE
        up = cv2.warpAffine(
            np.ascontiguousarray(coarse),
            np.array([[a, 0.0, 0.5 * a], [0.0, a, 0.5 * a]]),
            (self.tile_px, self.tile_px),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
        tile = cv2.convertScaleAbs(cv2.multiply(up, self._detail(level)))
        self._draw_roads(tile, level, i, j)
        if self.distractors:
            self._draw_distractors(tile, level, i, j)
        self.tiles_generated += 1
        return tile

    def _to_texel(self, ne: np.ndarray, level: int, i: int, j: int) -> np.ndarray:
        """(N, 2) north/east -> (N, 2) texel (x = column, y = row) coordinates in a tile."""
        s = self.texel_m * 2**level
        size = self.tile_size_m(level)
        ne = np.asarray(ne, float).reshape(-1, 2)
        return np.column_stack(
            [(ne[:, 1] - j * size) / s - 0.5, ((i + 1) * size - ne[:, 0]) / s - 0.5]
        )

    def _draw_roads(self, tile: np.ndarray, level: int, i: int, j: int) -> None:
        if len(self._seg_a) == 0:
            return
        size = self.tile_size_m(level)
        lo = np.array([i * size, j * size])
        hi = lo + size
        a, b, w = self._seg_a, self._seg_b, self._seg_w
        pad = w[:, None]
        near = np.all(np.minimum(a, b) - pad <= hi, axis=1) & np.all(
            np.maximum(a, b) + pad >= lo, axis=1
        )
        if not np.any(near):
            return
        s = self.texel_m * 2**level
        colour = tuple(float(c) for c in ROAD_BGR)
        for pa, pb, width in zip(a[near], b[near], w[near], strict=True):
            d = pb - pa
            n = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9) * 0.5 * width
            quad = self._to_texel(np.array([pa + n, pb + n, pb - n, pa - n]), level, i, j)
            cv2.fillConvexPoly(tile, np.round(quad * 8).astype(np.int32), colour, cv2.LINE_AA, 3)
            for p in (pa, pb):
                c = self._to_texel(p, level, i, j)[0]
                r = round(0.5 * width / s * 8)
                cv2.circle(
                    tile, tuple(int(v) for v in np.round(c * 8)), r, colour, -1, cv2.LINE_AA, 3
                )

    def _draw_distractors(self, tile: np.ndarray, level: int, i: int, j: int) -> None:
        size = self.tile_size_m(level)
        lo = np.array([i * size, j * size])
        for d in self.distractors_near(lo, lo + size):
            box = TargetAppearance(d.length_m, d.width_m).corners(d.centre_ne, d.heading_rad)
            quad = self._to_texel(box, level, i, j)
            if np.all(quad < -2) or np.all(quad > self.tile_px + 2):
                continue
            cv2.fillConvexPoly(
                tile, np.round(quad * 8).astype(np.int32), d.colour_bgr, cv2.LINE_AA, 3
            )

    def cover(
        self, lo: np.ndarray, hi: np.ndarray, max_texels: int = _MAX_MOSAIC
    ) -> tuple[int, int, int, int, int]:
        """Mosaic key (level, i0, i1, j0, j1): the tiles covering the north/east box [lo, hi]
        at the finest level whose texels keep the box within ``max_texels`` on a side."""
        extent = float(np.max(np.asarray(hi) - np.asarray(lo)))
        level = max(0, math.ceil(math.log2(max(extent / (max_texels * self.texel_m), 1e-9))))
        size = self.tile_size_m(level)
        i0, j0 = np.floor(np.asarray(lo) / size).astype(int)
        i1, j1 = np.floor(np.asarray(hi) / size).astype(int)
        return level, int(i0), int(i1), int(j0), int(j1)

    def mosaic_origin(self, key: tuple[int, int, int, int, int]) -> tuple[float, float, float]:
        """(north of the top edge, east of the left edge, texel size) of mosaic ``key``."""
        level, _, i1, j0, _ = key
        size = self.tile_size_m(level)
        return (i1 + 1) * size, j0 * size, self.texel_m * 2**level

    def mosaic(self, level: int, i0: int, i1: int, j0: int, j1: int) -> np.ndarray:
        """Tiles i0..i1 (north index) x j0..j1 (east index) assembled, north at the top."""
        t = self.tile_px
        out = np.empty(((i1 - i0 + 1) * t, (j1 - j0 + 1) * t, 3), np.uint8)
        for a, i in enumerate(range(i1, i0 - 1, -1)):
            for b, j in enumerate(range(j0, j1 + 1)):
                out[a * t : (a + 1) * t, b * t : (b + 1) * t] = self.tile(level, i, j)
        return out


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
            sky_bgr=_read_bgr(cfg["sky_bgr"], f"{where}.sky_bgr"),
            haze_bgr=_read_bgr(cfg["haze_bgr"], f"{where}.haze_bgr"),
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

    def _ground(self, pose: Pose) -> np.ndarray:
        h, w = self.camera.height, self.camera.width
        fp = self.camera.footprint(pose, max_range_m=self.max_range_m)
        if fp.empty:
            return np.full((h, w, 3), self.haze_bgr, np.uint8)
        key = self.scene.cover(fp.polygon.min(axis=0), fp.polygon.max(axis=0), _MAX_MOSAIC)
        if key != self._mosaic_key:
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
        sky = _clip_half_plane(rect, -line, 0.0)
        if len(sky) >= 3:
            pts = np.round(sky[:, :2] * 16).astype(np.int32)
            cv2.fillConvexPoly(img, pts, self.sky_bgr, cv2.LINE_AA, 4)

    def draw_target(
        self, img: np.ndarray, pose: Pose, target_ne: np.ndarray, heading: float
    ) -> None:
        """Blend the target box into ``img`` (ideal image) by its exact pixel-area coverage."""
        corners = self.target.corners(target_ne, heading)
        pc = self.camera._camera_points(pose, corners)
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
        roi = img[y0 : y1 + 1, x0 : x1 + 1]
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

    # ---- frame ----------------------------------------------------------------------------
    def render(
        self,
        pose: Pose,
        target_ne: np.ndarray | None,
        target_heading_rad: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """One (H, W, 3) uint8 BGR frame; ``target_ne`` None draws no target. Noise and exposure
        jitter are drawn from ``rng`` (none without it, so the same call gives the same frame)."""
        img = self._ground(pose)
        self._paint_sky(img, pose)
        if target_ne is not None and pose.altitude_m > 0.0:
            self.draw_target(img, pose, np.asarray(target_ne, float), float(target_heading_rad))
        if self._maps is not None:
            img = cv2.remap(
                img, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
        gain = self.exposure_gain
        if rng is not None and self.exposure_jitter > 0.0:
            gain *= math.exp(self.exposure_jitter * float(rng.standard_normal()))
        if gain != 1.0:
            img = cv2.convertScaleAbs(img, alpha=gain)
        if self.blur_sigma_px > 0.0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma_px)
        if rng is not None and self.noise_sigma > 0.0:
            pos, neg = self._noise()
            dy, dx = (int(v) for v in rng.integers(0, 64, 2))
            h, w = self.camera.height, self.camera.width
            img = cv2.subtract(
                cv2.add(img, pos[dy : dy + h, dx : dx + w]), neg[dy : dy + h, dx : dx + w]
            )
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
