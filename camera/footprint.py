"""The camera's footprint on flat ground (the sensor footprint F(y) of eq. 18) as a polygon.

The ground seen by the camera, limited to ``max_range_m`` horizontal distance from the point
below the camera. Corner rays that miss the ground (at or above the horizon) are handled by
clipping the image in the camera's normalised plane against the half-plane of rays that point
down enough to land beyond that range; the result is then cut by the range disk (a 64-gon).
``Footprint.clipped`` tells that either cut happened. A camera that sees no ground (all rays
above the horizon, or altitude <= 0) has an empty footprint. With lens distortion the image
border is sampled at 32 points per edge (a polygon of 128 vertices: ``CameraModel``'s border).
``camera.geometry.CameraModel.footprint`` is the entry; this module holds the polygon arithmetic.
Pure array code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DISK_SIDES = 64  # the range disk's polygon


@dataclass(frozen=True, eq=False)
class Footprint:
    """Ground polygon (M, 2) north/east seen by the camera, in image-border order; ``clipped``
    when rays missed the ground or the range limit cut it; M == 0 when no ground is seen."""

    polygon: np.ndarray
    clipped: bool

    @property
    def empty(self) -> bool:
        return len(self.polygon) == 0

    def area_m2(self) -> float:
        """Polygon area (shoelace), 0 if empty."""
        if len(self.polygon) < 3:
            return 0.0
        x, y = self.polygon[:, 0], self.polygon[:, 1]
        return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def clip_half_plane(poly: np.ndarray, n: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: keep the part of polygon (M, d) where poly @ n >= offset."""
    if len(poly) == 0:
        return poly
    s = poly @ n - offset
    out = []
    m = len(poly)
    for i in range(m):
        j = (i + 1) % m
        a, b, sa, sb = poly[i], poly[j], s[i], s[j]
        if sa >= 0.0:
            out.append(a)
        if (sa >= 0.0) != (sb >= 0.0):
            out.append(a + (b - a) * (sa / (sa - sb)))
    return np.asarray(out, float).reshape(-1, poly.shape[1])


def ground_footprint(
    border_norm: np.ndarray, R: np.ndarray, C: np.ndarray, altitude_m: float, max_range_m: float
) -> Footprint:
    """The ground polygon of the image border ``border_norm`` (M, 2: undistorted normalised
    coordinates, in border order) seen from ``C`` (NED, m) with world -> camera rotation ``R``
    at ``altitude_m`` above the ground, cut at ``max_range_m`` (the module docstring)."""
    alt = altitude_m
    if alt <= 0.0:
        return Footprint(np.zeros((0, 2)), True)
    rmax = max_range_m
    poly = np.hstack([border_norm, np.ones((len(border_norm), 1))])
    n_down = R[:, 2]  # world down axis in camera coordinates: d_z = n_down . ray
    delta = min(0.5, alt / (2.0 * rmax))
    clipped = bool(np.any(poly @ n_down < delta))
    if clipped:
        poly = clip_half_plane(poly, n_down, delta)
        if len(poly) < 3:
            return Footprint(np.zeros((0, 2)), True)
    d = poly @ R  # world directions
    ground = C[:2] + (alt / d[:, 2])[:, None] * d[:, :2]
    rel = ground - C[:2]
    if np.any(np.sum(rel * rel, axis=1) > rmax * rmax):
        clipped = True
        ang = 2.0 * np.pi * (np.arange(DISK_SIDES) + 0.5) / DISK_SIDES
        normals = np.column_stack([np.cos(ang), np.sin(ang)])
        off = -rmax * math.cos(math.pi / DISK_SIDES)
        for nrm in normals:
            rel = clip_half_plane(rel, -nrm, off)
        if len(rel) < 3:
            return Footprint(np.zeros((0, 2)), True)
        ground = C[:2] + rel
    return Footprint(ground, clipped)


__all__ = ["DISK_SIDES", "Footprint", "clip_half_plane", "ground_footprint"]
