"""The ground's appearance: procedural terrain, roads and distractors in cached texture tiles.

``GroundScene`` is the world's appearance: a procedural terrain texture (grass and soil value
noise) generated deterministically from a seed, the roads of the shared ``RoadNetwork`` and
optional distractor patches (cars, some close to the target's colour, litter, tarps). It is
produced on demand in square tiles (``tile_px`` texels of ``texel_m`` metres) kept in a bounded
LRU cache, so any area (2 km x 2 km at 0.25 m is about 1000 tiles, 190 MB) works within
``tile_cache_mb``. Coarser tiles (levels: texel size doubled per level) serve oblique views whose
footprint would need more than ``MAX_MOSAIC`` texels at full resolution. ``camera.render``
projects the mosaic of these tiles into camera frames.

Tile (i, j) at level L covers north [i S, (i+1) S) and east [j S, (j+1) S), S = tile_px texel_L;
texture rows run from north (row 0) to south, columns from west to east.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np

from camera.distractors import CELL_M, MAX_DISTRACTOR_M, Distractor, random_distractor
from camera.noise import hash_uniform, interp_matrix
from camera.render_config import RENDER_FIELDS
from camera.target import TargetAppearance, box_corners
from infotrack.config import read_table
from infotrack.roads import RoadNetwork

MAX_MOSAIC = 2048  # texels along the longer side of the per-frame mosaic
_COARSE = 4  # texels between the coarse colour samples of a tile

GRASS_BGR = (np.array([42.0, 124.0, 78.0]), np.array([38.0, 104.0, 96.0]))
SOIL_BGR = np.array([72.0, 102.0, 136.0])
ROAD_BGR = np.array([92.0, 94.0, 98.0])


class GroundScene:
    """Procedural ground appearance over the road network, generated per tile on demand."""

    def __init__(
        self,
        roads: RoadNetwork,
        seed: int = 0,
        *,
        texel_m: float = 0.25,
        tile_px: int = 256,
        tile_cache_mb: float = 64.0,
        distractors: bool = True,
        distractor_density_per_ha: float = 6.0,
        reference: bool = False,
    ) -> None:
        self.roads = roads
        self.reference = bool(reference)  # the original per-distractor drawing (tests compare)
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
        self._upsampled: np.ndarray | None = None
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
            lam = self.distractor_density_per_ha * CELL_M * CELL_M / 1e4
            for _ in range(int(rng.poisson(lam))):
                out.append(random_distractor(rng, ci, cj))
        if len(self._cells) > 100_000:
            self._cells.clear()
        self._cells[key] = out
        return out

    def distractors_near(self, ne_min: np.ndarray, ne_max: np.ndarray) -> list[Distractor]:
        """Distractors whose centres lie in the cells overlapping the box (north/east, metres)
        grown by the largest distractor size."""
        lo = np.floor((np.asarray(ne_min) - MAX_DISTRACTOR_M) / CELL_M).astype(int)
        hi = np.floor((np.asarray(ne_max) + MAX_DISTRACTOR_M) / CELL_M).astype(int)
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
        gi, gj = (np.arange(nn) + n0)[:, None], (np.arange(ne) + e0)[None, :]  # broadcast
        v = (hash_uniform(self.seed, salt, gi, gj) - 0.5).astype(np.float32)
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
            m, k0 = interp_matrix(centres, n / cells)
            k = (np.arange(m.shape[1]) + k0) % cells
            gi, gj = np.meshgrid(k, k, indexing="ij")
            v = hash_uniform(self.seed, salt + 16 * level, gi, gj) - 0.5
            total += amp * (m @ v @ m.T)
        factor = 1.0 + 0.45 * total
        if level == 0:
            gi, gj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
            factor += (hash_uniform(self.seed, 8, gi, gj) - 0.5) * 0.08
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
        if self._upsampled is None:  # reused: a fresh float image per tile costs page faults
            self._upsampled = np.empty((self.tile_px, self.tile_px, 3), np.float32)
        up = cv2.warpAffine(
            np.ascontiguousarray(coarse),
            np.array([[a, 0.0, 0.5 * a], [0.0, a, 0.5 * a]]),
            (self.tile_px, self.tile_px),
            dst=self._upsampled,
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
        tile = cv2.convertScaleAbs(cv2.multiply(up, self._detail(level), dst=up))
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
        """The distractors over the tile, in cell order: their boxes in one array operation,
        one fill per box that reaches the tile (``_draw_distractors_reference`` box by box)."""
        if self.reference:
            self._draw_distractors_reference(tile, level, i, j)
            return
        size = self.tile_size_m(level)
        lo = np.array([i * size, j * size])
        near = self.distractors_near(lo, lo + size)
        if not near:
            return
        boxes = box_corners(
            np.array([d.centre_ne for d in near]),
            np.array([d.heading_rad for d in near]),
            np.array([d.length_m for d in near]),
            np.array([d.width_m for d in near]),
        )
        quads = self._to_texel(boxes.reshape(-1, 2), level, i, j).reshape(-1, 4, 2)
        outside = np.all(quads < -2, axis=(1, 2)) | np.all(quads > self.tile_px + 2, axis=(1, 2))
        fixed = np.round(quads * 8).astype(np.int32)
        for k in np.flatnonzero(~outside):
            cv2.fillConvexPoly(tile, fixed[k], near[k].colour_bgr, cv2.LINE_AA, 3)

    def _draw_distractors_reference(self, tile: np.ndarray, level: int, i: int, j: int) -> None:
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
        self, lo: np.ndarray, hi: np.ndarray, max_texels: int = MAX_MOSAIC
    ) -> tuple[int, int, int, int, int]:
        """Mosaic key (level, i0, i1, j0, j1): the tiles covering the north/east box [lo, hi]
        at the finest level whose texels keep the box within ``max_texels`` on a side."""
        (lo_n, lo_e), (hi_n, hi_e) = (float(v) for v in lo), (float(v) for v in hi)
        extent = max(hi_n - lo_n, hi_e - lo_e)  # floats, not arrays: once a frame
        level = max(0, math.ceil(math.log2(max(extent / (max_texels * self.texel_m), 1e-9))))
        size = self.tile_size_m(level)
        return (
            level,
            math.floor(lo_n / size),
            math.floor(hi_n / size),
            math.floor(lo_e / size),
            math.floor(hi_e / size),
        )

    def mosaic_origin(self, key: tuple[int, int, int, int, int]) -> tuple[float, float, float]:
        """(north of the top edge, east of the left edge, texel size) of mosaic ``key``."""
        level, _, i1, j0, _ = key
        size = self.tile_size_m(level)
        return (i1 + 1) * size, j0 * size, self.texel_m * 2**level

    def mosaic(
        self,
        level: int,
        i0: int,
        i1: int,
        j0: int,
        j1: int,
        channels: int = 3,
        previous: tuple[tuple[int, int, int, int, int], np.ndarray] | None = None,
    ) -> np.ndarray:
        """Tiles i0..i1 (north index) x j0..j1 (east index) assembled, north at the top; with
        ``channels`` 4 as BGRA (OpenCV warps four channels faster than three, with the same
        BGR values). ``previous`` (key, mosaic) of the same channels: its tiles are copied from
        it instead of looked up and converted again (the frames' mosaics overlap)."""
        t = self.tile_px
        out = np.empty(((i1 - i0 + 1) * t, (j1 - j0 + 1) * t, channels), np.uint8)
        (old_level, pi0, pi1, pj0, pj1), old = previous or ((-1, 0, -1, 0, -1), None)
        reuse = old is not None and old_level == level and old.shape[2] == channels
        for a, i in enumerate(range(i1, i0 - 1, -1)):
            for b, j in enumerate(range(j0, j1 + 1)):
                block = out[a * t : (a + 1) * t, b * t : (b + 1) * t]
                key = (level, i, j)
                if reuse and pi0 <= i <= pi1 and pj0 <= j <= pj1 and key in self._tiles:
                    self._tiles.move_to_end(key)  # the cache sees the same uses as ever
                    oa, ob = pi1 - i, j - pj0
                    block[:] = old[oa * t : (oa + 1) * t, ob * t : (ob + 1) * t]
                    continue
                tile = self.tile(level, i, j)
                if channels == 4:  # OpenCV's channel copy: numpy's strided one is 50x slower
                    tile = cv2.cvtColor(tile, cv2.COLOR_BGR2BGRA)
                block[:] = tile
        return out
