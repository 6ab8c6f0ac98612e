"""Small geometry and JSON helpers of the web view: thinned particles, the 2-sigma ellipse, and
values made safe for ``json.dumps(allow_nan=False)`` (a browser's JSON.parse rejects NaN)."""

from __future__ import annotations

import base64
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from companion.tracking.particles import ParticleSet, normalize_log_weights
from infotrack.roads import RoadNetwork


def finite(x: Any, digits: int | None = None) -> float | None:
    """A float, or None when it is missing or not finite (NaN entropy right after a reseed)."""
    if x is None:
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(v):
        return None
    return round(v, digits) if digits is not None else v


def jsonable(value: Any, depth: int = 0) -> Any:
    """A copy of ``value`` that ``json.dumps(allow_nan=False)`` accepts: numpy scalars and arrays
    become numbers and lists, non-finite floats None, anything unknown its ``str``."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return finite(value)
    if depth > 6:
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): jsonable(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [jsonable(v, depth + 1) for v in value]
    return str(value)


def rounded_ne(points: Any, digits: int = 1) -> list[list[float]]:
    """(N, 2) north-east points as a list rounded to ``digits`` (0.1 m), non-finite rows dropped."""
    p = np.asarray(points, float).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    return np.round(p, digits).tolist()


def thin_particles(particles: ParticleSet, max_points: int) -> dict[str, Any]:
    """At most ``max_points`` particles for drawing, each with an alpha in (0, 1].

    Up to ``max_points`` particles: all of them, alpha = w / max w. More: systematic resampling to
    ``max_points`` draws (deterministic offset, so a still cloud does not flicker), duplicates
    merged, alpha = copies / max copies: heavy particles stay, negligible ones go."""
    pos = np.asarray(particles.positions, float)[:, :2]
    w = np.exp(normalize_log_weights(particles.log_weights))
    ok = np.all(np.isfinite(pos), axis=1) & np.isfinite(w)
    pos, w = pos[ok], w[ok]
    if len(pos) == 0 or max_points <= 0 or not np.sum(w) > 0.0:
        return {"n": [], "e": [], "a": [], "total": int(particles.n)}
    if len(pos) <= max_points:
        keep, alpha = np.arange(len(pos)), w / np.max(w)
    else:
        c = np.cumsum(w)
        u = (np.arange(max_points) + 0.5) / max_points * c[-1]
        idx = np.minimum(np.searchsorted(c, u, side="right"), len(w) - 1)
        keep, copies = np.unique(idx, return_counts=True)
        alpha = copies / np.max(copies)
    p = np.round(pos[keep], 1)
    return {
        "n": p[:, 0].tolist(),
        "e": p[:, 1].tolist(),
        "a": np.round(np.maximum(alpha, 0.01), 2).tolist(),
        "total": int(particles.n),
    }


def pack_particles(thin: dict[str, Any]) -> dict[str, Any]:
    """The thinned particles for the wire: float32 triples (north, east, alpha), little-endian,
    base64 (a few KB that the page decodes with atob; JSON numbers were the slowest part of an
    update, on the companion's thread and in the browser)."""
    arr = np.column_stack([thin["n"], thin["e"], thin["a"]]).astype("<f4")
    return {
        "packed": base64.b64encode(arr.tobytes()).decode("ascii"),
        "count": len(arr),
        "total": thin["total"],
    }


def unpack_particles(packed: dict[str, Any]) -> dict[str, Any]:
    """``pack_particles`` undone (what the page does), for tests and tools."""
    arr = np.frombuffer(base64.b64decode(packed["packed"]), "<f4").reshape(-1, 3)
    return {
        "n": arr[:, 0].tolist(),
        "e": arr[:, 1].tolist(),
        "a": arr[:, 2].tolist(),
        "total": packed["total"],
    }


def sigma_ellipse(
    mean: np.ndarray, cov: np.ndarray, k: float = 2.0, points: int = 36
) -> dict[str, Any] | None:
    """The ``k``-sigma ellipse of a 2-D Gaussian as a closed polygon, with its semi-axes (m);
    None for a non-finite estimate."""
    m = np.asarray(mean, float).reshape(-1)[:2]
    c = np.asarray(cov, float)[:2, :2]
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(c))):
        return None
    vals, vecs = np.linalg.eigh(0.5 * (c + c.T))
    axes = k * np.sqrt(np.maximum(vals, 0.0))
    a = np.linspace(0.0, 2.0 * math.pi, points, endpoint=False)
    ring = m + (vecs @ (axes[:, None] * np.vstack([np.cos(a), np.sin(a)]))).T
    return {
        "ne": rounded_ne(m, 2)[0],
        "axes_m": np.round(axes[::-1], 2).tolist(),
        "ellipse": rounded_ne(ring),
    }


def roads_json(roads: RoadNetwork) -> list[dict[str, Any]]:
    """The config's roads for the map (closed roads repeat their first vertex)."""
    out = []
    for road in roads.roads:
        pts = np.asarray(road.points, float)
        if road.closed and len(pts):
            pts = np.vstack([pts, pts[:1]])
        out.append({"points": rounded_ne(pts), "width_m": float(road.width_m)})
    return out
