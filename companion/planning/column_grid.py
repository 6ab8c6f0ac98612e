"""Grid quadrature of eq. (13) for many weight columns at once (for ``planning.column_entropy``).

Each column ``u`` has a box (``column_entropy.reference_rule``: where ``GridQuadrature`` puts its
grid) and the density ``f_u = L_u q_u`` to integrate over it: ``H = log C - (1/C) int f log f``.
Every column's grid is the part over its box of one lattice of spacing ``h = GRID_SPACING s_f``
(``s_f`` the smallest scale of any ``f``: the motion sigma and the likelihood's scale, in
quadrature), so that the columns share the sensor's work and the mixture's factors:

- ``log q`` at the nodes: the separable kernel ``G0 diag(w) G1^T`` in float32, for every parent
  on the union of the grids, or per column over its components (``_lattice_mixture``, the
  reference); compiled (``column_fused.lattice_log_mixture``), each component over its band of
  nodes, a parent's columns sharing the components in reach of all their grids;
- ``log L`` at the nodes: the footprint tested once per pose group on a window of the lattice
  around its footprints, the smooth inside part asked for only where a column's likelihood
  varies (``_touched_values``); a column whose box no footprint reaches has a constant
  likelihood and the entropy of its prior (computed once per parent);
- the integral: in every cell a tensor Gauss-Legendre rule (``GL_POINTS`` per axis) on ``log f``
  interpolated from the 3 x 3 nodes around (tensor quadratic: exact for a Gaussian bump). The
  composite midpoint rule is spectrally accurate for a smooth ``f`` on the whole plane, but the
  box and the footprint cut ``f``, and next to a cut it errs by ``(h^2 / 24) f'``: a posterior a
  few sigma wide cut by either lost up to ~0.05 nat at ``h = 1.5 s_f``. The cells the box cuts
  get the rule on their part inside it; the cells a footprint edge crosses ``EDGE_SUBSAMPLES``^2
  sub-cells, each split in its parts inside and outside the footprint by the footprint's exact
  share of it (``ColumnLikelihood.inside_share``).

Errors against the reference's own integral converged: ~0.001-0.003 nat RMS, below the
reference's at its spacing (``benchmarks/planner_entropy.py``). The loops over cells are compiled
(``planning.column_kernels``) when numba is installed; the numpy versions here are the
reference. Pure array code: no I/O.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from companion.planning import column_fused, column_kernels
from companion.planning.column_likelihood import ColumnLikelihood

GRID_SPACING = 1.25  # lattice spacing / the smallest scale of f
GL_POINTS = 2  # Gauss-Legendre points per axis in each cell (interpolated log f)
EDGE_SUBSAMPLES = 3  # sub-cells per axis of a cell a footprint edge crosses
TAIL = 100.0  # log q below its largest minus this is raised to it before interpolating
EDGE_NEGLIGIBLE = -8.0  # special cells where f < exp(-8) of the column's largest: node value
CHUNK_NODES = 1 << 17  # grid nodes (padded) of the columns evaluated together
MIX_REACH = 6.0  # components within 6 sigma of a grid enter its mixture (as planning.mixture)
F32_CLIP = -28.0  # float32 kernel and weight factors below exp(-28) are 0 (no subnormals)
BACKEND = "auto"  # the regular cells' loop: "numpy" (the reference), "compiled" or "auto"
# the per-column lattice mixture: "numpy" (the reference: the float32 products of each column's
# gathered components, or of the union of the grids), "compiled" (the same choice, the per-column
# products by ``column_kernels.banded_lattice_mixture``: each component over its band of nodes)
# or "fused" (``column_fused.lattice_log_mixture``: always the bands, a parent's columns on the
# union of their grids, ``log q`` in the loop); "auto": fused when numba is installed
LATTICE = "auto"


def grid_entropies(
    cols: np.ndarray,
    r_lo: np.ndarray,
    r_hi: np.ndarray,
    comps: tuple,
    prior_lw: np.ndarray,
    parent: np.ndarray,
    var: float,
    likelihood: ColumnLikelihood,
) -> np.ndarray:
    """Entropies of the columns ``cols`` over their boxes ``[r_lo, r_hi]`` (U, 2): ``comps``
    the motion model's ``(means, log-weights, parent particle)``, ``prior_lw`` (N, P) the parent
    weight columns, ``parent`` (U,) each column's (equal columns given one index), ``var`` the
    motion variance; NaN where no mass is found (see the module docstring)."""
    b_lo, b_hi = likelihood.bounds()
    g = likelihood.group[cols]
    touched = np.all((r_lo[cols] <= b_hi[g]) & (r_hi[cols] >= b_lo[g]), axis=1)
    rep = np.arange(len(cols))
    free = np.flatnonzero(~touched)
    if len(free):  # the likelihood is constant over the box: the prior's entropy, per parent
        _, first, inv = np.unique(parent[cols[free]], return_index=True, return_inverse=True)
        rep[free] = free[first][inv.reshape(-1)]
    todo = np.flatnonzero(rep == np.arange(len(cols)))
    h = GRID_SPACING * float(np.min(1.0 / np.sqrt(1.0 / var + likelihood.scale(cols) ** -2.0)))
    i0 = np.floor(r_lo[cols[todo]] / h).astype(np.int64) - 1  # (a node beyond: the 3 x 3
    n = np.ceil(r_hi[cols[todo]] / h).astype(np.int64) + 1 - i0  # around a boundary cell)
    order = np.argsort(n[:, 0] * n[:, 1], kind="stable")
    vals = np.full(len(cols), np.nan)
    start = 0
    while start < len(order):  # chunks: padded to their largest grid, bounded in size
        big, stop = n[order[start]], start + 1
        while stop < len(order):
            wider = np.maximum(big, n[order[stop]])
            if (stop + 1 - start) * wider[0] * wider[1] > CHUNK_NODES:
                break
            big, stop = wider, stop + 1
        c, part = todo[order[start:stop]], order[start:stop]
        vals[c] = _grid_chunk(
            cols[c], touched[c], h, i0[part], big, r_lo, r_hi, comps, prior_lw, parent, var,
            likelihood,
        )  # fmt: skip
        start = stop
    return vals[rep]


def _lattice_mixture(
    cols: np.ndarray,
    i0: np.ndarray,
    big: np.ndarray,
    h: float,
    comps: tuple,
    prior_lw: np.ndarray,
    parent: np.ndarray,
    var: float,
) -> np.ndarray:
    """``log q`` (C, n0, n1) of each column's parent on its lattice nodes ``(i0 + i + 1/2) h``:
    the separable kernel ``q = G0 diag(w) G1^T`` in float32, kernel and weight factors below
    ``exp(F32_CLIP)`` set to 0 (a product of three is then a normal float32). One product on
    the union of the grids for every parent when the grids overlap (a compact cloud), else per
    column over the components within ``MIX_REACH`` sigma of its grid (compiled: each
    component over its band of nodes, ``column_kernels.banded_lattice_mixture``, in float64)."""
    means, clw0, cpar = comps
    used, pidx = np.unique(parent[cols], return_inverse=True)
    pidx = pidx.reshape(-1)
    if _fused_lattice():  # each parent's components over their bands, its weights in the loop
        reach = MIX_REACH * math.sqrt(var)
        return column_fused.lattice_log_mixture(
            i0, big, h, comps, prior_lw, used, pidx, var, F32_CLIP, reach
        )
    with np.errstate(invalid="ignore"):
        wl = clw0[:, None] + prior_lw[cpar][:, used]  # (K, P)
    wl = np.where(np.isnan(wl), -np.inf, wl)
    shift = np.max(wl, axis=0)
    shift = np.where(np.isfinite(shift), shift, 0.0)
    rel = wl - shift[None, :]
    keep = np.any(rel >= F32_CLIP, axis=1)
    means, rel = means[keep], rel[keep]
    w = np.where(rel >= F32_CLIP, np.exp(np.maximum(rel, F32_CLIP)), 0.0)
    first = i0.min(axis=0)
    axes = [int(i0[:, k].max() - first[k] + big[k]) for k in (0, 1)]
    n_c, k_n, p_n = len(cols), len(means), w.shape[1]
    union = axes[0] * axes[1]
    cost_union = union * k_n * (1.0 + p_n / 20.0)
    per_component = n_c * (2.0 * big.sum() + big.prod() / 20.0)  # the batched path's, per k_c
    near = None
    if cost_union >= per_component * k_n:  # (then count the components each grid needs)
        reach = MIX_REACH * math.sqrt(var)
        lo_c, hi_c = i0 * h - reach, (i0 + big) * h + reach
        near = (w.T[pidx] > 0.0) & np.all(
            (means[None] >= lo_c[:, None]) & (means[None] <= hi_c[:, None]), axis=2
        )
        k_c = max(int(near.sum(axis=1).max(initial=0)), 1)
    if near is not None and cost_union >= per_component * k_c and _compiled_lattice():
        q = column_kernels.banded_lattice_mixture(
            i0, np.asarray(big, np.int64), h, np.ascontiguousarray(means), w, pidx, var,
            F32_CLIP, MIX_REACH * math.sqrt(var),
        )  # fmt: skip
        with np.errstate(divide="ignore"):
            lq = np.log(q)
        return lq + (shift[pidx] - math.log(2.0 * math.pi * var))[:, None, None]
    g, span = [], []
    for k in (0, 1):
        axis = (first[k] + np.arange(axes[k]) + 0.5) * h
        arg = (-0.5 / var) * (axis[:, None] - means[None, :, k]) ** 2
        g.append(np.where(arg >= F32_CLIP, np.exp(np.maximum(arg, F32_CLIP)), 0.0))
        span.append((i0[:, k] - first[k])[:, None] + np.arange(big[k])[None, :])  # (C, n_k) rows
    g0, g1 = (x.astype(np.float32) for x in g)
    w = w.astype(np.float32)
    if near is None or cost_union < per_component * k_c:
        kern = (g0[:, None, :] * g1[None, :, :]).reshape(union, k_n)
        q_all = (kern @ w).reshape(len(g0), len(g1), p_n)
        q = q_all[span[0][:, :, None], span[1][:, None, :], pidx[:, None, None]]
    else:
        count = near.sum(axis=1)
        ci, kk = np.nonzero(near)
        idx = np.full((n_c, k_c), k_n)  # padded with a zero-weight component at index K
        idx[ci, np.arange(len(ci)) - (np.cumsum(count) - count)[ci]] = kk
        w = np.vstack([w, np.zeros((1, p_n), np.float32)])
        f0, f1 = (
            np.hstack([x, np.zeros((len(x), 1), np.float32)])[r[:, :, None], idx[:, None, :]]
            for x, r in ((g0, span[0]), (g1, span[1]))
        )
        q = (f0 * w[idx, pidx[:, None]][:, None, :]) @ f1.transpose(0, 2, 1)  # (C, n0, n1)
    with np.errstate(divide="ignore"):
        lq = np.log(q).astype(float)
    return lq + (shift[pidx] - math.log(2.0 * math.pi * var))[:, None, None]


def _compiled_lattice() -> bool:
    return LATTICE == "compiled"


def _fused_lattice() -> bool:
    return LATTICE == "fused" or (LATTICE == "auto" and column_fused.COMPILED)


@dataclass
class _Touched:
    """The columns of a chunk a footprint reaches (positions ``t``): each look's footprint at
    their nodes ``inside`` (L, C_t, n0, n1), the cells an edge crosses ``crossed`` (C_t, n0,
    n1), the inside parts ``ll_in`` (L, C_t, n0, n1) (valid inside and around the edges) and
    the outside constants ``ll_out`` (L, C_t), ``const`` where the inside part is constant too;
    each column's group ``gi`` in ``ug`` with the groups' windows (origins ``lo``, the columns'
    rows and columns in them ``ra``, ``rb``)."""

    t: np.ndarray
    inside: np.ndarray
    crossed: np.ndarray
    ll_in: np.ndarray
    ll_out: np.ndarray
    const: np.ndarray
    gi: np.ndarray
    ug: np.ndarray
    lo: np.ndarray
    ra: np.ndarray
    rb: np.ndarray


def _grid_chunk(
    cols: np.ndarray,
    touched: np.ndarray,
    h: float,
    i0: np.ndarray,
    big: np.ndarray,
    r_lo: np.ndarray,
    r_hi: np.ndarray,
    comps: tuple,
    prior_lw: np.ndarray,
    parent: np.ndarray,
    var: float,
    likelihood: ColumnLikelihood,
) -> np.ndarray:
    """Entropies of the columns ``cols``, each on its grid (C, n0, n1) (padded: the cells beyond
    a column's box weigh 0): the regular cells by ``_regular_sums``, the cells the box or a
    footprint edge cuts by ``_special_sums``."""
    n0, n1 = big
    x0 = (i0[:, 0, None] + np.arange(n0)[None, :] + 0.5) * h  # (C, n0)
    x1 = (i0[:, 1, None] + np.arange(n1)[None, :] + 0.5) * h
    lq = _lattice_mixture(cols, i0, big, h, comps, prior_lw, parent, var)
    wa = _share(x0, h, r_lo[cols, 0, None], r_hi[cols, 0, None])
    wb = _share(x1, h, r_lo[cols, 1, None], r_hi[cols, 1, None])
    wgt = wa[:, :, None] * wb[:, None, :]  # each cell's share inside its column's box
    val = np.zeros(wgt.shape)  # the log-likelihood at the nodes (0 where constant)
    t = np.flatnonzero(touched)
    tv = _touched_values(cols, t, i0, big, h, wgt, val, likelihood) if len(t) else None
    with np.errstate(invalid="ignore"):
        a = val + lq
    a = np.where(np.isnan(a), -np.inf, a)
    top = np.max(np.where(wgt > 0.0, a, -np.inf), axis=(1, 2))
    top = np.where(np.isfinite(top), top, 0.0)
    regular = wgt >= 1.0
    if tv is not None:
        regular[t] &= ~tv.crossed
    s0, s1 = _regular_sums(lq, tv, regular, top)
    special = (wgt > 0.0) & ~regular
    _special_sums(tv, special, (r_lo[cols], r_hi[cols], x0, x1), h, lq, a, top, s0, s1, likelihood)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s0 > 0.0, np.log(s0 * h * h) - s1 / s0, np.nan)


def _touched_values(cols, t, i0, big, h, wgt, val, likelihood) -> _Touched:
    """The log-likelihood at the nodes (into ``val``) of the columns ``t`` whose box a footprint
    reaches. The sensor is asked once per pose group, on a window of the lattice: its
    footprints' box (a cell beyond), within its columns' grids; the columns read their nodes
    from their group's window."""
    n0, n1 = big
    group = likelihood.group[cols[t]]
    ug, gi = np.unique(group, return_inverse=True)
    gi = gi.reshape(-1)
    b_lo, b_hi = likelihood.bounds()
    lo = np.floor(b_lo[ug] / h).astype(np.int64) - 1
    hi = np.ceil(b_hi[ug] / h).astype(np.int64) + 1
    c_lo = np.full((len(ug), 2), np.iinfo(np.int64).max)
    c_hi = np.full((len(ug), 2), np.iinfo(np.int64).min)
    np.minimum.at(c_lo, gi, i0[t])
    np.maximum.at(c_hi, gi, i0[t] + big)
    lo, hi = np.maximum(lo, c_lo), np.minimum(hi, c_hi)
    size = np.maximum(hi - lo, 0)
    r0, r1 = (max(int(v), 1) for v in size.max(axis=0))
    valid = (np.arange(r0)[None, :, None] < size[:, 0, None, None]) & (
        np.arange(r1)[None, None, :] < size[:, 1, None, None]
    )
    gg, aa, bb = np.nonzero(valid)
    pts = np.stack([(lo[gg, 0] + aa + 0.5) * h, (lo[gg, 1] + bb + 0.5) * h], axis=1)
    got = likelihood.inside(ug[gg], pts)
    looks = len(got)
    ins_w = np.zeros((looks, len(ug), r0, r1), bool)
    ins_w[:, gg, aa, bb] = got
    edge_w = _edges(ins_w.reshape(-1, r0, r1)).reshape(looks, len(ug), r0, r1).any(axis=0)
    need_w = (_dilate(edge_w) | ins_w.any(axis=0)) & valid
    ra = i0[t, 0, None] - lo[gi, 0, None] + np.arange(n0)[None, :]  # (C_t, n0) window rows
    rb = i0[t, 1, None] - lo[gi, 1, None] + np.arange(n1)[None, :]
    inw = ((ra >= 0) & (ra < size[gi, 0, None]))[:, :, None] & (
        (rb >= 0) & (rb < size[gi, 1, None])
    )[:, None, :]
    ra, rb = np.clip(ra, 0, r0 - 1), np.clip(rb, 0, r1 - 1)
    at = (gi[:, None, None], ra[:, :, None], rb[:, None, :])
    inside = ins_w[(slice(None), *at)] & inw  # (L, C_t, n0, n1)
    crossed = edge_w[at] & inw & (wgt[t] > 0.0)
    const, c_in, ll_out = likelihood.constant(cols[t])
    ll_in = np.broadcast_to(c_in[:, :, None, None], inside.shape).copy()
    vary = np.flatnonzero(~const)
    if len(vary):  # the inside part where it varies, at the nodes inside or by an edge (else 0)
        ll_out[:, vary] = likelihood.outside(cols[t[vary]])
        ll_in[:, vary] = 0.0
        gv, rav, rbv = gi[vary], ra[vary], rb[vary]
        m, a, b = np.nonzero(
            need_w[gv[:, None, None], rav[:, :, None], rbv[:, None, :]] & inw[vary]
        )
        key = (gv[m] * r0 + rav[m, a]) * r1 + rbv[m, b]  # each window node once
        mark = np.zeros(len(ug) * r0 * r1, np.int64)
        mark[key] = 1
        node = np.flatnonzero(mark)
        pt = (np.cumsum(mark) - 1)[key]
        wg, wa, wb = node // (r0 * r1), (node // r1) % r0, node % r1
        pts = np.stack([(lo[wg, 0] + wa + 0.5) * h, (lo[wg, 1] + wb + 0.5) * h], axis=1)
        ll_in[:, vary[m], a, b] = likelihood.parts_at(ug[wg], pts, pt, cols[t[vary[m]]])
    val[t] = np.where(inside, ll_in, ll_out[:, :, None, None]).sum(axis=0)
    return _Touched(t, inside, crossed, ll_in, ll_out, const, gi, ug, lo, ra, rb)


def _share(x: np.ndarray, h: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Each cell's ``[x - h/2, x + h/2]`` share inside ``[lo, hi]`` (exactly 1 when whole)."""
    a, b = np.maximum(x - 0.5 * h, lo), np.minimum(x + 0.5 * h, hi)
    whole = (x - 0.5 * h >= lo) & (x + 0.5 * h <= hi)
    return np.where(whole, 1.0, np.clip((b - a) / h, 0.0, 1.0))


def _edges(a: np.ndarray) -> np.ndarray:
    """For masks ``a`` (B, n0, n1): a node of the 3 x 3 around differs (the border repeated)."""
    n0, n1 = a.shape[1:]
    p = np.pad(a, ((0, 0), (1, 1), (1, 1)), mode="edge")
    e = np.zeros(a.shape, bool)
    for di in (0, 1, 2):
        for dj in (0, 1, 2):
            e |= p[:, di : di + n0, dj : dj + n1] != a
    return e


def _dilate(a: np.ndarray) -> np.ndarray:
    """``a`` (B, n0, n1) grown by the 3 x 3 around each node."""
    n0, n1 = a.shape[1:]
    p = np.pad(a, ((0, 0), (1, 1), (1, 1)))
    e = np.zeros(a.shape, bool)
    for di in (0, 1, 2):
        for dj in (0, 1, 2):
            e |= p[:, di : di + n0, dj : dj + n1]
    return e


@functools.lru_cache(maxsize=4)
def _leggauss(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre points and weights on [-1, 1] (read-only; numpy computes them from an
    eigenproblem on every call)."""
    t, w = np.polynomial.legendre.leggauss(n)
    t.setflags(write=False)
    w.setflags(write=False)
    return t, w


def _lagrange3(u: np.ndarray) -> np.ndarray:
    """Quadratic Lagrange weights (..., 3) on the nodes -1, 0, 1 at ``u`` (cell units)."""
    return np.stack([u * (u - 1.0) / 2.0, 1.0 - u * u, u * (u + 1.0) / 2.0], axis=-1)


def _interp_gl(v: np.ndarray, floor: np.ndarray) -> list[np.ndarray]:
    """``v`` (C, n0, n1) at the ``GL_POINTS``^2 Gauss-Legendre points of every cell (a list of
    (C, n0, n1) arrays), interpolated from the 3 x 3 nodes around: tensor quadratic, separably
    (three shifted arrays per axis); values below ``floor`` (C,) are raised to it first (no
    infinities; a far tail's interpolant stays far below the column's largest)."""
    t, _ = _leggauss(GL_POINTS)
    lag = _lagrange3(0.5 * t)  # (r, 3)
    v = np.maximum(np.where(np.isnan(v), -np.inf, v), floor[:, None, None])
    p = np.pad(v, ((0, 0), (1, 1), (0, 0)), mode="edge")
    rows = [
        lag[k, 0] * p[:, :-2] + lag[k, 1] * p[:, 1:-1] + lag[k, 2] * p[:, 2:] for k in range(len(t))
    ]
    out = []
    for r in rows:
        q = np.pad(r, ((0, 0), (0, 0), (1, 1)), mode="edge")
        out += [
            lag[k, 0] * q[:, :, :-2] + lag[k, 1] * q[:, :, 1:-1] + lag[k, 2] * q[:, :, 2:]
            for k in range(len(t))
        ]
    return out


def _regular_sums(lq, tv, regular, top) -> tuple[np.ndarray, np.ndarray]:
    """Sums (C,) of ``f`` and ``f (log f - top)`` over the whole cells no cut crosses: per cell
    the tensor Gauss-Legendre rule on ``log f`` interpolated from the 3 x 3 nodes (compiled in
    ``planning.column_kernels`` when numba is there; this is the reference)."""
    t, w = _leggauss(GL_POINTS)
    wt = (0.25 * w[:, None] * w[None, :]).ravel()  # (T,) summing to 1
    floor = top - TAIL
    if BACKEND == "compiled" or (BACKEND == "auto" and column_kernels.COMPILED):
        row = np.full(len(lq), -1)
        if tv is None:
            n0, n1 = lq.shape[1:]
            ins, lin, lout = (
                np.zeros((0, 0, n0, n1), bool),
                np.zeros((0, 0, n0, n1)),
                np.zeros((0, 0)),
            )
            vary = np.zeros(0, bool)
        else:
            row[tv.t] = np.arange(len(tv.t))
            ins, lin, lout, vary = tv.inside, tv.ll_in, tv.ll_out, ~tv.const
        return column_kernels.regular_sums(
            lq, top, floor, regular, row, ins, lin, lout, vary, _lagrange3(0.5 * t), wt, TAIL
        )
    pts = _interp_gl(lq, floor)
    if tv is not None:
        vary = np.flatnonzero(~tv.const)
        lsum = [np.zeros(lq[tv.t].shape) for _ in pts]
        for k in range(len(tv.inside)):
            lin = [np.broadcast_to(tv.ll_in[k], lsum[0].shape).copy() for _ in pts]
            if len(vary):
                got = _interp_gl(tv.ll_in[k][vary], np.full(len(vary), -TAIL))
                for m in range(len(pts)):
                    lin[m][vary] = got[m]
            for m in range(len(pts)):
                lsum[m] += np.where(tv.inside[k], lin[m], tv.ll_out[k][:, None, None])
        for m in range(len(pts)):
            pts[m][tv.t] += lsum[m]
    s0 = np.zeros(len(lq))
    s1 = np.zeros(len(lq))
    for m, a in enumerate(pts):
        a = np.where(regular, a - top[:, None, None], -np.inf)
        a = np.where(np.isnan(a), -np.inf, a)
        f = np.exp(a)
        s0 += wt[m] * f.sum(axis=(1, 2))
        with np.errstate(invalid="ignore"):
            s1 += wt[m] * np.where(f > 0.0, f * a, 0.0).sum(axis=(1, 2))
    return s0, s1


def _cell_points(x: np.ndarray, h: float, lo: np.ndarray, hi: np.ndarray, uniform: bool):
    """Per entry, along one axis: points (E, r) in cell units from the node on the part of the
    cell ``[x - h/2, x + h/2]`` inside ``[lo, hi]`` and their weights (shares of the cell):
    Gauss-Legendre on that part, or (``uniform``) the midpoints of ``EDGE_SUBSAMPLES`` equal
    sub-cells of the cell, weighed by their share inside."""
    if uniform:
        r = EDGE_SUBSAMPLES
        u = np.broadcast_to((np.arange(r) + 0.5) / r - 0.5, (len(x), r))
        sub = x[:, None] + h * u
        half = 0.5 * h / r
        a = np.maximum(sub - half, lo[:, None])
        b = np.minimum(sub + half, hi[:, None])
        return u, np.clip(b - a, 0.0, None) / h
    t, w = _leggauss(GL_POINTS)
    a = np.maximum(x - 0.5 * h, lo)
    b = np.maximum(np.minimum(x + 0.5 * h, hi), a)
    u = (0.5 * (a + b) - x)[:, None] / h + (0.5 * (b - a) / h)[:, None] * t[None, :]
    return u, (0.5 * (b - a) / h)[:, None] * w[None, :]


def _special_sums(tv, special, box, h, lq, a_node, top, s0, s1, likelihood) -> None:
    """Add to ``s0``, ``s1`` (in place) the cells the box or a footprint edge cuts: per cell the
    rule of ``_cell_points`` (Gauss-Legendre on its part inside the box; sub-points where an
    edge crosses it, each look's footprint tested there) on ``log f`` interpolated from the
    3 x 3 nodes. Cells where ``f`` is below ``exp(EDGE_NEGLIGIBLE)`` of the column's largest
    count their node value."""
    b_lo, b_hi, x0, x1 = box
    c, ii, jj = np.nonzero(special)
    if len(c) == 0:
        return
    row = np.full(len(lq), -1)
    crossed = np.zeros(len(c), bool)
    high = a_node[c, ii, jj] - top[c]
    if tv is not None:
        row[tv.t] = np.arange(len(tv.t))
        tk = np.flatnonzero(row[c] >= 0)
        ti = row[c[tk]]
        crossed[tk] = tv.crossed[ti, ii[tk], jj[tk]]
        bound = np.maximum(tv.ll_in[:, ti, ii[tk], jj[tk]], tv.ll_out[:, ti]).sum(axis=0)
        high[tk] = lq[c[tk], ii[tk], jj[tk]] + bound - top[c[tk]]
    small = high <= EDGE_NEGLIGIBLE  # (a negligible cell: its node value, times its share)
    if np.any(small):
        e = np.flatnonzero(small)
        w = _share(x0[c[e], ii[e]], h, b_lo[c[e], 0], b_hi[c[e], 0])
        w *= _share(x1[c[e], jj[e]], h, b_lo[c[e], 1], b_hi[c[e], 1])
        at = a_node[c[e], ii[e], jj[e]] - top[c[e]]
        fn = np.exp(at) * w
        s0 += np.bincount(c[e], fn, minlength=len(s0))
        with np.errstate(invalid="ignore"):
            s1 += np.bincount(c[e], np.where(fn > 0.0, fn * at, 0.0), minlength=len(s1))
    for kind in (False, True):
        e = np.flatnonzero(~small & (crossed == kind))
        if len(e):
            _cell_sums(tv, row, c[e], ii[e], jj[e], kind, box, h, lq, top, s0, s1, likelihood)


def _cell_sums(tv, row, c, ii, jj, crossed, box, h, lq, top, s0, s1, likelihood) -> None:
    """``_special_sums`` for cells of one kind (``crossed`` by a footprint edge or not)."""
    b_lo, b_hi, x0, x1 = box
    n0, n1 = lq.shape[1:]
    u0, w0 = _cell_points(x0[c, ii], h, b_lo[c, 0], b_hi[c, 0], crossed)
    u1, w1 = _cell_points(x1[c, jj], h, b_lo[c, 1], b_hi[c, 1], crossed)
    r0, r1 = u0.shape[1], u1.shape[1]
    ins = np.zeros((0, len(c), r0 * r1))
    if tv is not None:  # each look's footprint's share of the points' sub-cells (0 or 1 unless
        tk = np.flatnonzero(row[c] >= 0)  # an edge crosses the cell)
        ti = row[c[tk]]
        ins = np.zeros((len(tv.inside), len(c), r0 * r1))
        ins[:, tk] = tv.inside[:, ti, ii[tk], jj[tk]][:, :, None]
        if crossed and len(tk):
            off = np.stack([np.repeat(u0[tk], r1, axis=1), np.tile(u1[tk], (1, r0))], axis=-1)
            ins[:, tk] = _inside_points(tv, ti, ii[tk], jj[tk], h, off, likelihood)
            if len(ins) > 1:  # several looks: each sub-point inside or not
                ins = (ins >= 0.5).astype(float)
    if BACKEND == "compiled" or (BACKEND == "auto" and column_kernels.COMPILED):
        lag_t = np.stack([u0, u1], axis=0)  # (the compiled loop builds the weights itself)
        column_kernels.cell_sums(
            c, ii, jj, lag_t, w0, w1, lq, top - TAIL, top, row, *_touched_arrays(tv, lq), ins,
            TAIL, s0, s1,
        )  # fmt: skip
        return
    l0, l1 = _lagrange3(u0), _lagrange3(u1)
    lag = (l0[:, :, None, :, None] * l1[:, None, :, None, :]).reshape(len(c), r0 * r1, 9)
    wt = (w0[:, :, None] * w1[:, None, :]).reshape(len(c), r0 * r1)
    d = np.array([-1, 0, 1])
    pi = np.clip(ii[:, None, None] + d[None, :, None], 0, n0 - 1)
    pj = np.clip(jj[:, None, None] + d[None, None, :], 0, n1 - 1)
    floor = (top - TAIL)[c, None]
    a = np.einsum(
        "etk,ek->et",
        lag,
        np.maximum(_nan_low(lq[c[:, None, None], pi, pj]).reshape(len(c), 9), floor),
    )
    parts = [(np.ones(a.shape), a)]  # (share, log f) of each sub-cell's parts
    if tv is not None:
        for k in range(len(ins)):
            lin = tv.ll_in[k][ti[:, None, None], pi[tk], pj[tk]].reshape(len(tk), 9)
            vary = ~tv.const[ti]
            got = np.einsum("etk,ek->et", lag[tk], np.maximum(_nan_low(lin), -TAIL))
            lin = np.where(vary[:, None], got, lin[:, 4:5])
            share = ins[k, tk]
            if len(ins) == 1:  # one look: the sub-cell in two parts, in and out
                a_in, a_out = a.copy(), a.copy()
                a_in[tk] += lin
                a_out[tk] += tv.ll_out[k, ti][:, None]
                w_in = np.zeros(a.shape)
                w_in[tk] = share
                parts = [(w_in, a_in), (1.0 - w_in, a_out)]
            else:
                parts[0][1][tk] += np.where(share >= 0.5, lin, tv.ll_out[k, ti][:, None])
    for share, part in parts:
        part = np.where(np.isnan(part), -np.inf, part) - top[c][:, None]
        f = wt * share * np.exp(part)
        s0 += np.bincount(c, f.sum(axis=1), minlength=len(s0))
        with np.errstate(invalid="ignore"):
            s1 += np.bincount(c, np.where(f > 0.0, f * part, 0.0).sum(axis=1), minlength=len(s1))


def _nan_low(v: np.ndarray) -> np.ndarray:
    return np.where(np.isnan(v), -np.inf, v)


def _touched_arrays(tv, lq) -> tuple:
    """The touched columns' footprints, inside parts, outside constants and varying flags (empty
    arrays without any), for the compiled loops."""
    if tv is None:
        n0, n1 = lq.shape[1:]
        return np.zeros((0, 0, n0, n1)), np.zeros((0, 0)), np.zeros(0, bool)
    return tv.ll_in, tv.ll_out, ~tv.const


def _inside_points(tv: _Touched, ci, ii, jj, h, off, likelihood) -> np.ndarray:
    """(L, E, T) each look's footprint's share of the sub-cells (``EDGE_SUBSAMPLES`` per axis)
    around the points ``off`` (E, T, 2) (cell units from the node; the same for every entry),
    once per pose group and lattice cell."""
    g, a, b = tv.gi[ci], tv.ra[ci, ii], tv.rb[ci, jj]
    cell = (g * (tv.ra.max() + 1) + a) * (tv.rb.max() + 1) + b
    _, first, inv = np.unique(cell, return_index=True, return_inverse=True)
    lo = tv.lo[g[first]]
    centre = np.stack([lo[:, 0] + a[first] + 0.5, lo[:, 1] + b[first] + 0.5], axis=1)
    pts = ((centre[:, None, :] + off[first]) * h).reshape(-1, 2)
    half = 0.5 * h / EDGE_SUBSAMPLES
    ins = likelihood.inside_share(np.repeat(tv.ug[g[first]], off.shape[1]), pts, half)
    return ins.reshape(len(ins), len(first), off.shape[1])[:, inv.reshape(-1)]
