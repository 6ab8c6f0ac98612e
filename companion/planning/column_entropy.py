"""The default entropy estimator (``tracking.entropy.GridQuadrature``) batched over weight columns.

The fast planner (``planning.scoring``) needs the entropy of eq. (13),

    p_u(x) = L_u(x) q_u(x) / C_u,    q_u(x) = sum_j w_ju N(x; m_j, s^2 I),

for many columns ``u`` (candidate x observation sample) sharing one particle set per horizon step:
``q_u`` the mixture of the column's parent weights over the motion model's components
(``motion.components``), ``L_u`` the column's likelihood. ``column_entropies`` gives every column
the value ``GridQuadrature()`` (the filter's default estimator) computes for it alone, so that
the planner predicts the entropy the filter will report:

1. **Which rule** (``reference_rule``): the estimator's own choice, from the particles: the box of
   the particles whose posterior weight exceeds ``weight_floor`` of the largest, padded by
   ``pad_sigmas`` motion sigmas, the local scale (the posterior's smallest standard deviation,
   clamped to [``min_scale``, 1] motion sigma), and a grid when one fits its node budget.
2. **Grid columns** (compact posteriors: a tracked target, a detection in a search):
   ``planning.column_grid``, the integral over the reference's box (its truncation of the tails
   kept) on a lattice shared by the columns, a Gauss-Legendre rule in every cell, the cells the
   box or a footprint edge cuts integrated on their parts. Converged to the reference's own
   integral where the reference is not (it samples the footprint's edge at its nodes: ~0.005 nat
   RMS, up to ~0.1 nat on a posterior a few sigma wide the edge cuts).
3. **Cubature columns** (spread posteriors: a search, road corridors): the reference's
   ``component_cubature`` (tensor Gauss-Hermite nodes on each component, the mixture summed over
   the components within ``nsigma``), nodes and kernel shared by all columns (one sparse matrix
   times the parents' weights, or its compiled sum ``column_kernels.sums_in_reach``); outside the
   footprint the likelihood is a constant, so a column visits only the nodes inside it (the rest
   are per-parent sums). The reference's values; the parents whose terms exceed the reference's
   budget (it gives up on them) are left out before their nodes are summed.
4. Columns neither fits, and columns without a finite likelihood: ``boers`` at the particles.

Columns equal up to scale share their mixture (``same_columns``). The rule's per-column
reductions and the equal columns' keys run as compiled passes (``planning.column_fused``) when
numba is installed (``FUSED``); the array code here is the reference they are tested against.
The likelihood comes from a ``planning.column_likelihood.ColumnLikelihood``; ``CameraColumns``
is the camera sensor's (each column's pose group and what it saw). Pure: no I/O.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from companion.planning import column_fused, column_kernels
from companion.planning.column_grid import grid_entropies
from companion.planning.column_likelihood import ColumnLikelihood
from companion.planning.mixture import log_mixture

CUBATURE_ORDER = 3  # as GridQuadrature's component_cubature
CUBATURE_NSIGMA = 4.0
CUBATURE_MAX_TERMS = 400_000
WEIGHT_DROP = -40.0  # component weights below exp(-40) of a column's largest are dropped
CUBATURE_BACKEND = "auto"  # the nodes' mixture: "numpy" (the sparse kernel, the reference), "auto"
# the rule's reductions and the equal columns' keys: "numpy" (the reference), "fused"
# (``planning.column_fused``, one compiled pass) or "auto" (fused when numba is installed)
FUSED = "auto"


@dataclass(frozen=True)
class ReferenceRule:
    """``GridQuadrature``'s parameters (the defaults are the default estimator's)."""

    spacing: float = 0.5
    pad_sigmas: float = 3.0
    weight_floor: float = 1e-8
    min_scale: float = 0.25
    max_nodes: int = 4096


def column_entropies(
    x_prev: np.ndarray,
    x: np.ndarray,
    prior_lw: np.ndarray,
    parent: np.ndarray,
    ll: np.ndarray,
    motion: Any,
    dt: float,
    likelihood: ColumnLikelihood,
    log_mix: np.ndarray | Callable[[np.ndarray], np.ndarray] | None = None,
    rule: ReferenceRule = ReferenceRule(),
) -> np.ndarray:
    """Entropy (nats) of eq. (13) for each of U columns (see the module docstring).

    ``x_prev`` (N, 2) the previous particles, ``x`` (N, 2) the predicted ones (``x[i]`` drawn from
    ``x_prev[i]``'s components), ``prior_lw`` (N, P) the parent weight columns (log, any scale per
    column), ``parent`` (U,) each column's parent, ``ll`` (N, U) each column's log-likelihood at
    ``x``, ``likelihood`` the columns' likelihood anywhere (``CameraColumns``), ``log_mix`` (N, P)
    optionally ``log_mixture(x, x_prev, prior_lw, dt, motion)``, or a function of the parent
    columns ``used`` giving its columns ``used`` (only the ``boers`` fallback uses it; computed
    when needed). NaN for a column without mass."""
    x_prev = np.asarray(x_prev, float)
    x = np.asarray(x, float)
    prior_lw = np.asarray(prior_lw, float).reshape(len(x), -1)
    parent = np.asarray(parent, int).reshape(-1)
    ll = np.asarray(ll, float).reshape(len(x), -1)
    out = np.full(len(parent), np.nan)
    if len(parent) == 0:
        return out
    if _fused():  # the rule's reductions in one compiled pass, without the (N, U) posterior
        stats = column_fused.column_stats(x, prior_lw, parent, ll, math.log(rule.weight_floor))
        massive, ll_finite = np.isfinite(stats[0]), stats[4]
        grid, _, r_lo, r_hi = _rule_from_stats(*stats[:4], motion.sigma(dt), rule)
    else:
        ll = np.where(np.isnan(ll), -np.inf, ll)
        with np.errstate(invalid="ignore"):
            lpost = prior_lw[:, parent] + ll
        lpost = np.where(np.isnan(lpost), -np.inf, lpost)
        massive, ll_finite = np.any(np.isfinite(lpost), axis=0), np.any(np.isfinite(ll), axis=0)
        grid, _, r_lo, r_hi = reference_rule(x, lpost, motion.sigma(dt), rule)
    alive = ll_finite & massive
    same = same_columns(prior_lw)[parent]  # (U,) each column's parent, equivalent ones merged
    comps = motion.components(x_prev, dt)
    var = motion.variance(dt)
    cub = np.flatnonzero(alive & ~grid)
    if len(cub):
        out[cub] = _cubature_columns(cub, comps, prior_lw, same, var, likelihood)
    on_grid = np.flatnonzero(alive & grid)
    if len(on_grid):
        out[on_grid] = grid_entropies(on_grid, r_lo, r_hi, comps, prior_lw, same, var, likelihood)
    rest = np.flatnonzero(np.isnan(out) & massive)
    if len(rest):
        ll = np.where(np.isnan(ll), -np.inf, ll)
        used, inv = np.unique(parent[rest], return_inverse=True)
        if log_mix is None:
            lm = log_mixture(x, x_prev, prior_lw[:, used], dt, motion)
        elif callable(log_mix):
            lm = np.asarray(log_mix(used), float)
        else:
            lm = np.asarray(log_mix, float)[:, used]
        out[rest] = boers_columns(prior_lw[:, used], inv.reshape(-1), ll[:, rest], lm)
    return out


def _fused() -> bool:
    return FUSED == "fused" or (FUSED == "auto" and column_fused.COMPILED)


def warm_up(motion: Any, dt: float) -> None:
    """Compile the numba kernels this estimator may need now (numba compiles each on first
    use, ~1 s, else inside the first plan that needs it: the mixture at the particles is asked
    for only by the ``boers`` fallback, so perhaps many plans in): ``column_kernels``' own and
    ``log_mixture``'s, on a compact and a spread cloud of 300 particles about the origin."""
    if not column_kernels.COMPILED:
        return
    column_kernels.warm_up()
    column_fused.warm_up()
    ring = np.arange(300) * 2.399963
    unit = np.stack([np.cos(ring), np.sin(ring)], axis=1) * np.sqrt(np.arange(300) + 0.5)[:, None]
    sigma = motion.sigma(dt)
    for scale in (0.1 * sigma, 5.0 * sigma):  # the dense float32 path, then the sparse one
        x = scale * unit
        log_mixture(x, x, np.zeros((300, 2)), dt, motion)


def same_columns(lw: np.ndarray) -> np.ndarray:
    """(P,) for each weight column (N, P) (log, any scale) the first one equal to it up to scale
    (weights below 1e-9 of a column's largest ignored): two fixed projections of the normalised
    weights, rounded. Such columns have the same mixture."""
    if _fused():
        keys = column_fused.same_keys(lw)
    else:
        top = np.max(lw, axis=0)
        w = np.exp(lw - np.where(np.isfinite(top), top, 0.0)[None, :])
        w = np.where(w >= 1e-9, w, 0.0)
        w /= np.maximum(w.sum(axis=0), 1e-300)[None, :]
        i = np.arange(len(lw))
        proj = np.stack([np.cos(2.399963 * i) + 2.0, np.sin(1.618034 * i) + 2.0], axis=1)
        keys = np.round((w.T @ proj) * 1e8)
    _, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return first[inv.reshape(-1)]


def _log_normalise(lw: np.ndarray) -> np.ndarray:
    """Columns of log-weights normalised (log-sum-exp 0; a column without mass stays -inf)."""
    top = np.max(lw, axis=0)
    top = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        return lw - (top + np.log(np.sum(np.exp(lw - top[None, :]), axis=0)))[None, :]


def boers_columns(
    prior_lw: np.ndarray, parent: np.ndarray, ll: np.ndarray, log_mix: np.ndarray
) -> np.ndarray:
    """``tracking.entropy.boers`` for every column: ``prior_lw`` (N, P) parent columns (the
    predicted weights, any scale), ``parent`` (U,), ``ll`` (N, U), ``log_mix`` (N, P) the mixture
    at the particles with the same (unnormalised) parent weights. NaN without mass."""
    lw = np.asarray(prior_lw, float)
    lwn = _log_normalise(lw)
    with np.errstate(invalid="ignore"):
        lpost = lwn[:, parent] + ll
        lf = ll + (np.asarray(log_mix, float) + (lwn - lw))[:, parent]
    lpost = np.where(np.isnan(lpost), -np.inf, lpost)
    m = np.max(lpost, axis=0)
    ok = np.isfinite(m)
    e = np.exp(lpost - np.where(ok, m, 0.0)[None, :])
    z = np.sum(e, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.sum(np.where(e > 0.0, e * np.where(e > 0.0, lf, 0.0), 0.0), axis=0) / z
        return np.where(ok, m + np.log(z) - cross, np.nan)


def reference_rule(
    x: np.ndarray, lpost: np.ndarray, sigma: float, rule: ReferenceRule = ReferenceRule()
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``GridQuadrature.axes`` for every column of posterior log-weights ``lpost`` (N, U) at the
    particles ``x`` (N, 2): whether a grid fits (U,), the local scale ``s`` (U,), and the box its
    grid integrates over (the nodes' cells), lower and upper corners (U, 2)."""
    m = np.max(lpost, axis=0)
    ok = np.isfinite(m)
    rel = lpost - np.where(ok, m, 0.0)[None, :]
    w = np.exp(rel)
    y = x - x.mean(axis=0)  # (moments about the cloud's middle: no cancellation)
    mom = w.T @ np.column_stack([np.ones(len(y)), y, y * y, y[:, 0] * y[:, 1]])  # (U, 6)
    keep = rel >= math.log(rule.weight_floor)
    lo, hi = np.empty((len(m), 2)), np.empty((len(m), 2))
    for k in (0, 1):  # the extreme kept particles: the first kept in each sorted order
        order = np.argsort(x[:, k], kind="stable")
        kept = keep[order]
        lo[:, k] = x[order[np.argmax(kept, axis=0)], k]
        hi[:, k] = x[order[len(x) - 1 - np.argmax(kept[::-1], axis=0)], k]
    return _rule_from_stats(m, mom, lo, hi, sigma, rule)


def _rule_from_stats(
    m: np.ndarray,
    mom: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    sigma: float,
    rule: ReferenceRule,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``reference_rule`` from the columns' largest log-weights ``m``, their weights' moments
    ``mom`` (U, 6) (mass, ``y``, ``y^2``, ``y0 y1``) and the kept particles' box ``lo``, ``hi``."""
    ok = np.isfinite(m)
    mom = mom[:, 1:] / np.where(ok, mom[:, 0], 1.0)[:, None]
    cxx = mom[:, 2] - mom[:, 0] ** 2
    cyy = mom[:, 3] - mom[:, 1] ** 2
    cxy = mom[:, 4] - mom[:, 0] * mom[:, 1]
    eig0 = 0.5 * (cxx + cyy) - np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy * cxy)
    s = np.minimum(sigma, np.maximum(np.sqrt(np.maximum(eig0, 0.0)), rule.min_scale * sigma))
    pad = rule.pad_sigmas * sigma
    lo = np.where(ok[:, None], lo - pad, 0.0)
    ext = np.where(ok[:, None], hi + pad - lo, 1.0)
    h = rule.spacing * s
    nodes = np.prod(np.ceil(ext / h[:, None]) + 1.0, axis=1)
    h = np.where(nodes > rule.max_nodes, 1.05 * np.sqrt(np.prod(ext, axis=1) / rule.max_nodes), h)
    grid = ok & (h <= s) & (s > 0.0)
    last = lo + h[:, None] * np.ceil(ext / h[:, None])  # each axis's last node
    return grid, s, lo - 0.5 * h[:, None], last + 0.5 * h[:, None]


# -- cubature columns -----------------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def hermite_nodes(order: int = CUBATURE_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """Tensor Gauss-Hermite nodes for N(0, I_2) ``(order^2, 2)`` and their log-weights, exactly
    antisymmetric (node ``S-1-s`` is minus node ``s``), as ``component_cubature``'s."""
    g, gw = np.polynomial.hermite_e.hermegauss(order)
    g = 0.5 * (g - g[::-1])
    mesh = np.meshgrid(g, g, indexing="ij")
    wmesh = np.meshgrid(gw / gw.sum(), gw / gw.sum(), indexing="ij")
    nodes = np.stack([m.ravel() for m in mesh], axis=1)
    log_w = np.log(wmesh[0].ravel() * wmesh[1].ravel())
    nodes.setflags(write=False)
    log_w.setflags(write=False)
    return nodes, log_w


def _cubature_kernel(
    means: np.ndarray, offs: np.ndarray, var: float, pairs: np.ndarray
) -> csr_matrix:
    """``A[(s, j), i] = exp(-|m_j + o_s - m_i|^2 / 2 var)`` (rows node-major) within
    ``CUBATURE_NSIGMA`` sigma, for each component itself and the pairs both ways (the kernel of
    a pair at node ``s`` of one end is that at node ``S-1-s`` of the other), built in CSR order:
    every row ``(s, j)`` of one destination ``j`` has the same sources."""
    k, n_s = len(means), len(offs)
    r2 = CUBATURE_NSIGMA**2 * var
    i, j = (pairs[:, 0], pairs[:, 1]) if len(pairs) else (np.zeros(0, int), np.zeros(0, int))
    delta = means[j] - means[i]
    d2 = (delta[:, 0, None] + offs[None, :, 0]) ** 2 + (delta[:, 1, None] + offs[None, :, 1]) ** 2
    d2 = np.vstack([np.sum(offs * offs, axis=1)[None, :], d2])  # row 0: a component's own nodes
    ker = np.where(d2 <= r2, np.exp((-0.5 / var) * d2), 0.0)
    src = np.concatenate([np.arange(k), i, j])
    dst = np.concatenate([np.arange(k), j, i])
    row = np.concatenate([np.zeros(k, int), 1 + np.arange(len(i)), 1 + np.arange(len(i))])
    flip = np.concatenate([np.zeros(k + len(i), bool), np.ones(len(i), bool)])
    order = np.argsort(dst, kind="stable")
    src, dst, row, flip = src[order], dst[order], row[order], flip[order]
    vals = ker[row]  # (E, S) the kernel from src to node s of dst
    vals[flip] = vals[flip, ::-1]
    start = np.searchsorted(dst, np.arange(k + 1))
    indptr = (len(dst) * np.arange(n_s)[:, None] + start[None, :-1]).ravel()
    indptr = np.append(indptr, n_s * len(dst))
    return csr_matrix((vals.T.ravel(), np.tile(src, n_s), indptr), shape=(n_s * k, k))


def cubature_mixture(
    means: np.ndarray, offs: np.ndarray, var: float, w: np.ndarray, pairs: np.ndarray
) -> np.ndarray:
    """``q (S K, P)``: the components' mixture (weights ``w`` (K, P)) at their cubature nodes
    ``m_j + o_s`` (node-major), each component within ``CUBATURE_NSIGMA`` sigma of the node
    (``pairs`` the components' pairs within that plus a node's offset): compiled
    (``column_kernels.sums_in_reach``, the components found by cells) when numba is installed
    and ``CUBATURE_BACKEND`` allows, else the sparse kernel (the reference)."""
    if CUBATURE_BACKEND == "numpy" or not column_kernels.COMPILED:
        return _cubature_kernel(means, offs, var, pairs) @ w
    radius = CUBATURE_NSIGMA * math.sqrt(var)
    return column_kernels.sums_in_reach(means, offs, means, var, radius, w)[0]


def _in_boxes(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (box, point), sorted by box, of ``points`` (M, 2) inside the boxes (B, 2)."""
    order = np.argsort(points[:, 0], kind="stable")
    xs = points[order, 0]
    a = np.searchsorted(xs, lo[:, 0], "left")
    n = np.searchsorted(xs, hi[:, 0], "right") - a
    box = np.repeat(np.arange(len(lo)), n)
    pt = order[np.repeat(a, n) + np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)]
    y = points[pt, 1]
    keep = (y >= lo[box, 1]) & (y <= hi[box, 1])
    return box[keep], pt[keep]


def _cubature_columns(
    cols: np.ndarray,
    comps: tuple,
    prior_lw: np.ndarray,
    parent: np.ndarray,
    var: float,
    likelihood: ColumnLikelihood,
) -> np.ndarray:
    """``component_cubature`` of the columns ``cols`` (NaN where the reference gives up): with
    ``e_js = w_j o_s`` and the likelihood ``L_out`` outside the footprint,
    ``C = L_out (T0 - I0) + sum_in e L`` and ``sum e L log(L q) = L_out (log L_out (T0 - I0)
    + T1 - I1) + sum_in e L (log L + log q)``, ``T`` per-parent sums over all nodes, ``I`` over
    the nodes inside."""
    means, clw0, cpar = comps
    used, pidx = np.unique(parent[cols], return_inverse=True)
    pidx = pidx.reshape(-1)
    with np.errstate(invalid="ignore"):
        clw = clw0[:, None] + _log_normalise(prior_lw[:, used])[cpar]  # (K, P)
    clw = np.where(np.isnan(clw), -np.inf, clw)
    cmax = np.max(clw, axis=0)
    cmax = np.where(np.isfinite(cmax), cmax, 0.0)
    kept = clw > cmax[None, :] + WEIGHT_DROP
    any_k = np.any(kept, axis=1)
    means, clw, kept = means[any_k], clw[any_k], kept[any_k]
    sigma = math.sqrt(var)
    unit, log_om = hermite_nodes()
    offs = sigma * unit
    n_s = len(offs)
    reach = CUBATURE_NSIGMA * sigma + float(np.max(np.linalg.norm(offs, axis=1)))
    pairs = cKDTree(means).query_pairs(reach, output_type="ndarray")
    terms = kept.sum(axis=0).astype(float)
    if len(pairs):
        terms += 2.0 * np.sum(kept[pairs[:, 0]] & kept[pairs[:, 1]], axis=0)
    fits = terms * n_s <= CUBATURE_MAX_TERMS  # (P,) as the reference decides per column
    if not np.all(fits):  # the reference gives up on the others: not worth their nodes' sums
        out = np.full(len(cols), np.nan)
        sub = np.flatnonzero(fits[pidx])
        if len(sub):
            out[sub] = _cubature_columns(cols[sub], comps, prior_lw, parent, var, likelihood)
        return out
    w = np.where(kept, np.exp(np.where(kept, clw - cmax[None, :], 0.0)), 0.0)
    q = cubature_mixture(means, offs, var, w, pairs)  # (S K, P)
    with np.errstate(divide="ignore"):
        log_q = np.log(q) + (cmax - math.log(2.0 * math.pi * var))[None, :]
    e = (np.exp(log_om)[:, None, None] * w[None, :, :]).reshape(-1, len(used))  # (S K, P)
    lq_e = np.where(e > 0.0, log_q, 0.0)
    t0 = np.sum(e, axis=0)
    t1 = np.sum(e * lq_e, axis=0)
    nodes = (offs[:, None, :] + means[None, :, :]).reshape(-1, 2)  # node-major
    group = likelihood.group[cols]
    tg, gcol = np.unique(group, return_inverse=True)
    gcol = gcol.reshape(-1)
    member = np.zeros((len(used), len(tg)), np.float32)
    member[pidx, gcol] = 1.0
    b_lo, b_hi = likelihood.bounds()
    live = ((e > 0.0).astype(np.float32) @ member).T > 0.0  # (G, K S): a column of g weighs it
    gi, mi = _in_boxes(nodes, b_lo[tg], b_hi[tg])
    keep = live[gi, mi]
    gi, mi = gi[keep], mi[keep]
    got = likelihood.inside(tg[gi], nodes[mi])
    hit = np.any(got, axis=0)
    gi, mi, got = gi[hit], mi[hit], got[:, hit]
    # entries (inside node, column of its group): pairs repeated over their group's columns
    order = np.argsort(gcol, kind="stable")
    count = np.bincount(gcol, minlength=len(tg))
    first = np.cumsum(count) - count
    rep = count[gi]
    pair = np.repeat(np.arange(len(gi)), rep)
    col = order[first[gi[pair]] + np.arange(len(pair)) - np.repeat(np.cumsum(rep) - rep, rep)]
    node = mi[pair]
    const, c_in, c_out = likelihood.constant(cols)
    lin = c_in[:, col]  # (L, E) the inside part at each entry
    vary = np.flatnonzero(~const)
    if len(vary):  # where it varies: each (group, node) pair once
        c_out[:, vary] = likelihood.outside(cols[vary])
        at = np.flatnonzero(~const[col])
        lin[:, at] = likelihood.parts_at(tg[gi], nodes[mi], pair[at], cols[col[at]])
    val = np.where(got[:, pair], lin, c_out[:, col]).sum(axis=0)
    val = np.where(np.isnan(val), -np.inf, val)
    l_out = c_out.sum(axis=0)
    ps = pidx[col]
    e_in, lq_in = e[node, ps], lq_e[node, ps]
    val = np.where(e_in > 0.0, val, -np.inf)
    m = l_out.copy()
    if len(col):
        np.maximum.at(m, col, val)
    fin = np.isfinite(m)
    m = np.where(fin, m, 0.0)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        g_in = e_in * np.exp(val - m[col])
        n_in = np.where(g_in > 0.0, g_in * (val + lq_in), 0.0)
        k = len(cols)
        rest0 = np.maximum(t0[pidx] - np.bincount(col, e_in, k), 0.0)
        rest1 = t1[pidx] - np.bincount(col, e_in * lq_in, k)
        o = np.exp(l_out - m)
        c = o * rest0 + np.bincount(col, g_in, k)
        n_out = np.where(o > 0.0, o * (np.where(o > 0.0, l_out, 0.0) * rest0 + rest1), 0.0)
        h = cmax[pidx] + m + np.log(c) - (np.bincount(col, n_in, k) + n_out) / c
    return np.where(fin & (c > 0.0), h, np.nan)
