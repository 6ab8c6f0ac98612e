"""Batched piecewise-linear entropy (eqs. 13-14) for many value columns on one triangulation.

The planner's fast mode evaluates the paper's estimator for every candidate x observation-sample
column at once: the particles of a horizon step (shared by all columns) and zero-valued virtual
particles at the motion model's 3-sigma radius are triangulated once (Delaunay), and each column
brings its own vertex values ``f(x_i)`` (eq. 14). For a linear ``f`` on a triangle of area ``A``
with vertex values ``a, b, c``, ``int f log f dA = 2 A G[a, b, c]``, the second divided difference
of ``G(f) = f^3 log f / 6 - 5 f^3 / 36`` (``G'' = f log f``). Divided differences cancel badly when
values are close, so nearly-equal pairs use a midpoint series and nearly-equal triples a Taylor
expansion about their mean (both exact to ~1e-12 relative); ``triangle_xlogx_reference`` is the
adaptive-quadrature reference the tests compare against.

Then ``H = log Z - (1/Z) sum_T int_T f log f`` with ``Z = sum_T A (a + b + c) / 3``, the entropy
(nats) of the density ``f / Z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay, cKDTree

from companion.tracking.entropy import virtual_particles

PAIR_TOL = 1e-3  # |x - y| <= PAIR_TOL * max(x, y): first divided difference by series
TRIPLE_TOL = 0.05  # (hi - lo) <= TRIPLE_TOL * hi: whole triangle by Taylor series
COLUMN_BLOCK = 1 << 18  # (triangle, column) pairs per block in entropy_columns
GENERIC_TOL = 1e-4  # |(a-b)(b-c)(c-a)| > GENERIC_TOL (a+b+c)^3: symmetric closed form


@dataclass(frozen=True)
class Triangulation:
    """Delaunay triangles over ``n_real`` particles followed by virtual (zero-valued) points.

    ``simplices`` (K, 3) index into ``points``; triangles made only of virtual points are dropped
    (they contribute nothing); ``area`` (K,).
    """

    points: np.ndarray
    simplices: np.ndarray
    area: np.ndarray
    n_real: int


def triangulate(positions: np.ndarray, radius: float) -> Triangulation:
    """Triangulation of particles (N, 2) plus the virtual points of the tracking estimator
    (``companion.tracking.entropy``: ring points at ``radius`` not nearer than it to a particle)."""
    p = np.asarray(positions, float).reshape(-1, 2)
    v = virtual_points(p, radius)
    pts = np.vstack([p, v])
    n = len(p)
    if len(pts) < 3:
        return Triangulation(pts, np.zeros((0, 3), int), np.zeros(0), n)
    tri = Delaunay(pts)
    s = tri.simplices
    s = s[(s < n).any(axis=1)]
    a, b, c = pts[s[:, 0]], pts[s[:, 1]], pts[s[:, 2]]
    area = 0.5 * np.abs(
        (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    )
    keep = area > 0.0
    return Triangulation(pts, s[keep], area[keep], n)


def virtual_points(x: np.ndarray, r: float, directions: int = 8) -> np.ndarray:
    """``companion.tracking.entropy.virtual_particles`` (the reference; same points, same order)
    for 2-D particles, with most rejections done on a grid: the ring candidates ``x_i + r (cos,
    sin)`` are kept when no particle is nearer than ``r (1 - 1e-9)``, and a candidate in a grid
    cell (side below that distance over sqrt 2) holding a particle has one nearer, so only the
    candidates in empty cells go to the KD-tree (few, for a dense cloud; all of them for a spread
    one), whose search stops at that distance."""
    x = np.asarray(x, float)
    if x.ndim != 2 or x.shape[1] != 2 or len(x) == 0 or not r > 0.0:
        return virtual_particles(x, r, directions)
    ang = 2.0 * np.pi * np.arange(directions) / directions
    ring = r * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    cand = (x[:, None, :] + ring[None, :, :]).reshape(-1, 2)
    bound = r * (1.0 - 1e-9)
    side = 0.99 * bound / math.sqrt(2.0)  # any two points of one cell are nearer than bound
    lo = x.min(axis=0) - 2.0 * r
    tree = cKDTree(x)
    if float(np.prod(x.max(axis=0) - lo + 2.0 * r)) > 2.0 * len(x) * side * side:
        maybe = np.arange(len(cand))  # mostly empty cells: the grid would save nothing
    else:
        cells = np.floor((x - lo) / side).astype(np.int64)
        ccell = np.floor((cand - lo) / side).astype(np.int64)
        width = int(max(cells[:, 1].max(), ccell[:, 1].max())) + 2
        occupied = np.unique(cells[:, 0] * width + cells[:, 1])
        key = ccell[:, 0] * width + ccell[:, 1]
        pos = np.minimum(np.searchsorted(occupied, key), len(occupied) - 1)
        maybe = np.flatnonzero(occupied[pos] != key)  # candidates in an empty cell
    # the search stops at the bound: a nearer particle is found, a farther one is not needed
    dist, _ = tree.query(cand[maybe], k=1, distance_upper_bound=bound)
    return cand[maybe[~(dist < bound)]]


def _g(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """G(x) = x^3 log x / 6 - 5 x^3 / 36, G(0) = 0 (in place passes over ``out``, which may be
    given: the same operations and roundings as ``x^3 * (log x / 6 - 5 / 36)``)."""
    x = np.asarray(x, float)
    lx = np.zeros(x.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.log(x, out=lx, where=x > 0.0)
    lx /= 6.0
    lx -= 5.0 / 36.0
    x3 = np.multiply(x, x, out=out)
    x3 *= x
    x3 *= lx
    return x3


def _dd1(x: np.ndarray, y: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """First divided difference G[x, y] for x <= y (arrays of one shape)."""
    h = y - x
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (gy - gx) / h
    close = h <= PAIR_TOL * y
    if np.any(close):
        m = 0.5 * (x[close] + y[close])
        hc = h[close]
        pos = m > 0.0
        lm = np.log(np.where(pos, m, 1.0))
        g1 = m * m * (0.5 * lm - 0.25)  # G'(m)
        g3 = np.where(pos, lm + 1.0, 0.0)  # G'''(m), multiplied by h^2 = 0 when m = 0
        out[close] = np.where(pos, g1 + hc * hc / 24.0 * g3, 0.0)
    return out


def _triangle_xlogx_stable(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Sorted divided differences with series fallbacks (1-D arrays)."""
    lo = np.minimum(np.minimum(a, b), c)
    hi = np.maximum(np.maximum(a, b), c)
    mid = np.clip(a + b + c - lo - hi, lo, hi)
    glo, gmid, ghi = _g(lo), _g(mid), _g(hi)
    d_lm = _dd1(lo, mid, glo, gmid)
    d_mh = _dd1(mid, hi, gmid, ghi)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 2.0 * (d_mh - d_lm) / (hi - lo)
    near = (hi - lo) <= TRIPLE_TOL * hi
    if np.any(near):
        out[near] = _taylor(a[near], b[near], c[near])
    return out


def _taylor(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Taylor expansion of ``(1/A) int f log f`` about the mean vertex value (small spread)."""
    m = (a + b + c) / 3.0
    pos = m > 0.0
    ms = np.where(pos, m, 1.0)
    ra, rb, rc = a / ms - 1.0, b / ms - 1.0, c / ms - 1.0  # relative deviations
    q2 = ra * ra + rb * rb + rc * rc
    q3 = ra**3 + rb**3 + rc**3
    q4 = ra**4 + rb**4 + rc**4
    val = ms * (np.log(ms) + q2 / 24.0 - q3 / 180.0 + (q2 * q2 / 2.0 + q4) / 720.0)
    return np.where(pos, val, 0.0)


def triangle_xlogx(
    a: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    ga: np.ndarray | None = None,
    gb: np.ndarray | None = None,
    gc: np.ndarray | None = None,
) -> np.ndarray:
    """``(1 / A) int_T f log f dA`` for linear f with vertex values a, b, c >= 0 (any shape).

    Well-separated triples use the symmetric closed form
    ``-2 (G(a)(b - c) + G(b)(c - a) + G(c)(a - b)) / ((a - b)(b - c)(c - a))`` (``G`` values may be
    passed in, precomputed per vertex); the rest the stable sorted form.
    """
    a, b, c = (np.asarray(v, float) for v in np.broadcast_arrays(a, b, c))
    shape = a.shape
    a, b, c = a.reshape(-1), b.reshape(-1), c.reshape(-1)
    ga = _g(a) if ga is None else np.asarray(ga, float).reshape(-1)
    gb = _g(b) if gb is None else np.asarray(gb, float).reshape(-1)
    gc = _g(c) if gc is None else np.asarray(gc, float).reshape(-1)
    dab, dbc, dca = a - b, b - c, c - a
    den = dab * dbc * dca
    s = a + b + c
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -2.0 * (ga * dbc + gb * dca + gc * dab) / den
    bad = np.abs(den) <= GENERIC_TOL * s * s * s
    if np.any(bad):
        ab, bb, cb = a[bad], b[bad], c[bad]
        zeros = (ab == 0.0).astype(np.int8) + (bb == 0.0) + (cb == 0.0)
        vb = np.zeros(len(ab))
        two = zeros == 2  # (0, 0, m): 2 G(m) / m^2 = m log m / 3 - 5 m / 18
        m = (ab + bb + cb)[two]
        vb[two] = m * np.log(m) / 3.0 - 5.0 * m / 18.0
        hi = np.maximum(np.maximum(ab, bb), cb)
        lo = np.minimum(np.minimum(ab, bb), cb)
        near = (zeros == 0) & (hi - lo <= TRIPLE_TOL * hi)
        if np.any(near):
            vb[near] = _taylor(ab[near], bb[near], cb[near])
        rest = (zeros < 2) & ~near
        if np.any(rest):
            vb[rest] = _triangle_xlogx_stable(ab[rest], bb[rest], cb[rest])
        out[bad] = vb
    return out.reshape(shape)


def triangle_xlogx_reference(a: float, b: float, c: float) -> float:
    """Reference: ``(1/A) int f log f`` by adaptive quadrature over barycentric coordinates."""
    from scipy.integrate import dblquad

    def integrand(l2: float, l1: float) -> float:
        f = l1 * a + l2 * b + (1.0 - l1 - l2) * c
        return f * math.log(f) if f > 0.0 else 0.0

    val, _ = dblquad(integrand, 0.0, 1.0, 0.0, lambda l1: 1.0 - l1, epsabs=1e-13, epsrel=1e-11)
    return 2.0 * val


def entropy_columns(
    tri: Triangulation, log_values: np.ndarray, backend: str = "auto"
) -> np.ndarray:
    """Entropy (nats) of each column of the piecewise-linear density with log vertex values
    ``log_values`` (n_real, B) at the real particles (virtual points are 0). -inf columns
    (no mass at all) give NaN. ``backend``: "numpy" (the reference), "compiled" (numba) or
    "auto" (compiled when numba is installed)."""
    lv = np.asarray(log_values, float)
    if lv.ndim == 1:
        lv = lv[:, None]
    b = lv.shape[1]
    if len(tri.simplices) == 0:
        return np.full(b, np.nan)
    mx = np.max(lv, axis=0)
    ok = np.isfinite(mx)
    vals = np.zeros((len(tri.points), b))
    with np.errstate(invalid="ignore"):
        vals[: tri.n_real] = np.exp(lv - np.where(ok, mx, 0.0)[None, :])
    s = tri.simplices
    gv = np.empty_like(vals)
    gv[tri.n_real :] = 0.0  # G(0) = 0 at the virtual points
    _g(vals[: tri.n_real], out=gv[: tri.n_real])
    if backend == "auto":
        backend = "compiled" if numba is not None else "numpy"
    if backend == "compiled":
        if numba is None:
            raise ValueError("backend 'compiled' needs numba (pip install 'infotrack[fast]')")
        z, i = _columns_compiled(s.astype(np.int64), tri.area, vals, gv)
        with np.errstate(divide="ignore", invalid="ignore"):
            h = np.log(z) - i / z
        return np.where(ok & (z > 0), h, np.nan)
    if backend != "numpy":
        raise ValueError(f"unknown backend {backend!r}")
    area = tri.area[:, None]
    z = np.empty(b)
    i = np.empty(b)
    step = max(1, COLUMN_BLOCK // max(len(s), 1))
    for c0 in range(0, b, step):  # column blocks keep the temporaries small
        blk = slice(c0, min(b, c0 + step))
        v, g = vals[:, blk], gv[:, blk]
        fa, fb, fc = v[s[:, 0]], v[s[:, 1]], v[s[:, 2]]
        z[blk] = (area * (fa + fb + fc)).sum(axis=0) / 3.0
        i[blk] = (area * triangle_xlogx(fa, fb, fc, g[s[:, 0]], g[s[:, 1]], g[s[:, 2]])).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.log(z) - i / z
    return np.where(ok & (z > 0), h, np.nan)


# ---------------------------------------------------------------------------------------------
# optional compiled path (numba, the ``fast`` extra): the same formulas, one pass over
# triangles x columns without temporaries; ``entropy_columns(..., backend="numpy")`` is the
# reference it is tested against.

try:  # pragma: no cover - exercised when numba is installed (it is in the test extra)
    import numba
except ImportError:  # pragma: no cover
    numba = None

if numba is not None:

    @numba.njit(cache=False, error_model="numpy")
    def _g_scalar(x: float) -> float:
        if x <= 0.0:
            return 0.0
        return x * x * x * (math.log(x) / 6.0 - 5.0 / 36.0)

    @numba.njit(cache=False, error_model="numpy")
    def _dd1_scalar(x: float, y: float, gx: float, gy: float) -> float:
        h = y - x
        if h > PAIR_TOL * y:
            return (gy - gx) / h
        m = 0.5 * (x + y)
        if m <= 0.0:
            return 0.0
        lm = math.log(m)
        return m * m * (0.5 * lm - 0.25) + h * h / 24.0 * (lm + 1.0)

    @numba.njit(cache=False, error_model="numpy")
    def _xlogx_scalar(a: float, b: float, c: float, ga: float, gb: float, gc: float) -> float:
        dab, dbc, dca = a - b, b - c, c - a
        den = dab * dbc * dca
        s = a + b + c
        if abs(den) > GENERIC_TOL * s * s * s:
            return -2.0 * (ga * dbc + gb * dca + gc * dab) / den
        zeros = (a == 0.0) + (b == 0.0) + (c == 0.0)
        if zeros == 3:
            return 0.0
        if zeros == 2:
            return s * math.log(s) / 3.0 - 5.0 * s / 18.0
        hi = max(a, max(b, c))
        lo = min(a, min(b, c))
        mid = min(max(s - hi - lo, lo), hi)
        if zeros == 0 and hi - lo <= TRIPLE_TOL * hi:
            m = s / 3.0
            ra, rb, rc = a / m - 1.0, b / m - 1.0, c / m - 1.0
            q2 = ra * ra + rb * rb + rc * rc
            q3 = ra**3 + rb**3 + rc**3
            q4 = ra**4 + rb**4 + rc**4
            return m * (math.log(m) + q2 / 24.0 - q3 / 180.0 + (q2 * q2 / 2.0 + q4) / 720.0)
        glo, gmid, ghi = _g_scalar(lo), _g_scalar(mid), _g_scalar(hi)
        return 2.0 * (_dd1_scalar(mid, hi, gmid, ghi) - _dd1_scalar(lo, mid, glo, gmid)) / (hi - lo)

    @numba.njit(cache=False, error_model="numpy")
    def _columns_compiled(
        simplices: np.ndarray, area: np.ndarray, vals: np.ndarray, gv: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        b = vals.shape[1]
        z = np.zeros(b)
        it = np.zeros(b)
        for t in range(simplices.shape[0]):
            i0, i1, i2 = simplices[t, 0], simplices[t, 1], simplices[t, 2]
            ar = area[t]
            for j in range(b):
                fa, fb, fc = vals[i0, j], vals[i1, j], vals[i2, j]
                if fa == 0.0 and fb == 0.0 and fc == 0.0:
                    continue  # adds 0 to both sums (underflowed or virtual vertices)
                z[j] += ar * (fa + fb + fc)
                it[j] += ar * _xlogx_scalar(fa, fb, fc, gv[i0, j], gv[i1, j], gv[i2, j])
        return z / 3.0, it
