"""Fused compiled stages of the batched entropy (``planning.column_entropy``, ``column_grid``).

Each function here is one pass of compiled loops doing what a chain of array stages does in the
reference (the numpy code it names, kept beside it and tested against it): at 500 particles a
plan's estimator was ~20 array stages of 5-20 % each, mostly temporaries of the shape (N, U) or
(C, n0, n1) written and read again; at 5000 the per-column lattice mixture dominated.

- ``column_stats``: ``column_entropy.reference_rule``'s per-column reductions of the posterior
  log-weights ``prior_lw[:, parent] + ll`` (largest, weighted moments, the kept particles' box)
  and ``column_entropies``' liveness flags, without forming the (N, U) posterior;
- ``same_keys``: ``column_entropy.same_columns``' keys (the normalised weights' projections);
- ``lattice_log_mixture``: ``column_grid._lattice_mixture`` as ``log q`` per column, each
  component over its band of lattice nodes only (``column_kernels.banded_lattice_mixture``'s
  sum, each parent's weighed components found once, sorted by position, not per column); the
  components in reach of all of a parent's grids summed once on their union (each grid adding
  its own others: every column sums exactly the reference's components); a grid a few bands
  wide summed as a float32 product of two band matrices (the reference's precision).

``COMPILED`` says whether numba is there (the callers fall back to their references). Pure
array code: no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from companion.planning import column_kernels

COMPILED = column_kernels.COMPILED
# a parent's columns share one sum (the components in reach of all their grids) on the union of
# their grids when it is at most this many times their nodes
UNION_SHARE = 2.0
# a region of at most this many squared bands is summed as a product (BLAS) of band matrices
DENSE_FACTOR = 8.0

if COMPILED:
    import numba

    @numba.njit(cache=False, error_model="numpy")
    def _column_stats(y, x, prior_lw, parent, ll, log_floor):  # pragma: no cover - compiled
        n, u_n = ll.shape
        m = np.full(u_n, -np.inf)
        ll_fin = np.zeros(u_n, np.bool_)
        for i in range(n):
            for u in range(u_n):
                v = ll[i, u]
                if v == v and v > -np.inf:
                    ll_fin[u] = True
                v = prior_lw[i, parent[u]] + v
                if v > m[u]:  # (NaN compares False)
                    m[u] = v
        mom = np.zeros((u_n, 6))
        lo = np.full((u_n, 2), np.inf)
        hi = np.full((u_n, 2), -np.inf)
        for i in range(n):
            y0, y1 = y[i, 0], y[i, 1]
            for u in range(u_n):
                if not m[u] > -np.inf:
                    continue
                rel = prior_lw[i, parent[u]] + ll[i, u] - m[u]
                if not rel > -np.inf:  # (-inf and NaN)
                    continue
                w = math.exp(rel)
                mom[u, 0] += w
                mom[u, 1] += w * y0
                mom[u, 2] += w * y1
                mom[u, 3] += w * (y0 * y0)
                mom[u, 4] += w * (y1 * y1)
                mom[u, 5] += w * (y0 * y1)
                if rel >= log_floor:
                    for k in range(2):
                        lo[u, k] = min(lo[u, k], x[i, k])
                        hi[u, k] = max(hi[u, k], x[i, k])
        return m, mom, lo, hi, ll_fin

    @numba.njit(cache=False, error_model="numpy")
    def _same_keys(lw, proj):  # pragma: no cover - compiled
        n, p_n = lw.shape
        top = np.full(p_n, -np.inf)
        nan = np.zeros(p_n, np.bool_)
        for i in range(n):  # (row by row: the weights are stored so)
            for p in range(p_n):
                v = lw[i, p]
                if v > top[p]:
                    top[p] = v
                elif not v == v:  # a NaN: no finite largest, as np.max
                    nan[p] = True
        for p in range(p_n):
            if nan[p] or not (top[p] > -np.inf and top[p] < np.inf):
                top[p] = 0.0
        w = np.empty((n, p_n))
        s = np.zeros(p_n)
        for i in range(n):
            for p in range(p_n):
                v = math.exp(lw[i, p] - top[p])
                v = v if v >= 1e-9 else 0.0
                w[i, p] = v
                s[p] += v
        for p in range(p_n):
            s[p] = max(s[p], 1e-300)
        keys = np.zeros((p_n, 2))
        for i in range(n):
            for p in range(p_n):
                v = w[i, p] / s[p]
                keys[p, 0] += v * proj[i, 0]
                keys[p, 1] += v * proj[i, 1]
        for p in range(p_n):
            keys[p, 0] = np.rint(keys[p, 0] * 1e8)
            keys[p, 1] = np.rint(keys[p, 1] * 1e8)
        return keys

    @numba.njit(cache=False, error_model="numpy")
    def _parent_weights(clw0, cpar, prior_lw, used, by_m0, clip):  # pragma: no cover - compiled
        """Per parent ``p`` (``used``) the components' log-weights ``clw0 + prior_lw[cpar, p]``
        (NaN as -inf) less their largest ``shift[p]`` (0 without one), and the components
        whose relative log-weight is at least ``clip``, in ``by_m0`` order, with their
        weights ``exp(rel)``: a CSR list (``start``, ``comp``, ``cw``)."""
        p_n, k_n = len(used), len(by_m0)
        top = np.full(p_n, -np.inf)
        for j in range(k_n):  # (component by component: a row of prior_lw each)
            for p in range(p_n):
                v = clw0[j] + prior_lw[cpar[j], used[p]]
                if v > top[p]:
                    top[p] = v
        shift = np.zeros(p_n)
        for p in range(p_n):
            if top[p] > -np.inf and top[p] < np.inf:
                shift[p] = top[p]
        count = np.zeros(p_n + 1, np.int64)
        for j in range(k_n):
            for p in range(p_n):
                if clw0[j] + prior_lw[cpar[j], used[p]] - shift[p] >= clip:
                    count[p + 1] += 1
        start = np.cumsum(count)
        comp = np.empty(start[p_n], np.int64)
        cw = np.empty(start[p_n])
        at = start[:p_n].copy()
        for jj in range(k_n):
            j = by_m0[jj]
            for p in range(p_n):
                rel = clw0[j] + prior_lw[cpar[j], used[p]] - shift[p]
                if rel >= clip:
                    comp[at[p]] = j
                    cw[at[p]] = math.exp(rel)
                    at[p] += 1
        return shift, start, comp, cw

    @numba.njit(cache=False, error_model="numpy")
    def _band_sum(
        q, base0, base1, h, means, cw, p, start, comp, first0, f0, first1, f1, nb, box, skip,
        dense, buf_a, buf_b,
    ):  # pragma: no cover - compiled  # fmt: skip
        """Add to ``q`` (n0, n1) (the lattice nodes from index ``base``) the components of
        parent ``p`` whose means are in ``box`` (lo0, hi0, lo1, hi1) but not in ``skip``, each
        over its band of nodes (``dense``: a region a few bands wide as the product of two
        band matrices, in the float32 buffers ``buf_a``, ``buf_b``)."""
        n0, n1 = q.shape
        b, e, a_hi = start[p], start[p + 1], start[p + 1]
        while b < e:  # the parent's components sorted by m0: the first with m0 >= lo0
            mid = (b + e) // 2
            if means[comp[mid], 0] < box[0]:
                b = mid + 1
            else:
                e = mid
        sel = np.empty(a_hi - b, np.int64)  # (positions in the parent's list)
        k = 0
        for t in range(b, a_hi):
            j = comp[t]
            m0, m1 = means[j, 0], means[j, 1]
            if m0 > box[1]:
                break
            if m1 >= box[2] and m1 <= box[3]:
                if m0 >= skip[0] and m0 <= skip[1] and m1 >= skip[2] and m1 <= skip[3]:
                    continue
                sel[k] = t
                k += 1
        if n0 * n1 <= dense * nb * nb and k > 16:  # as a product of two band matrices
            if k * n0 > len(buf_a) or k * n1 > len(buf_b):  # (a long union region)
                buf_a = np.empty(k * n0, np.float32)
                buf_b = np.empty(k * n1, np.float32)
            ta = buf_a[: k * n0].reshape((k, n0))  # (each component's row contiguous)
            tb = buf_b[: k * n1].reshape((k, n1))
            ta[:] = 0.0
            tb[:] = 0.0
            for t in range(k):
                j = comp[sel[t]]
                wj = cw[sel[t]]
                s0 = first0[j] - base0
                s1 = first1[j] - base1
                for a in range(max(s0, 0), min(s0 + nb, n0)):
                    ta[t, a] = wj * f0[j, a - s0]
                for bb in range(max(s1, 0), min(s1 + nb, n1)):
                    tb[t, bb] = f1[j, bb - s1]
            q += np.dot(ta.T, tb)
            return
        for t in range(k):
            j = comp[sel[t]]
            wj = cw[sel[t]]
            s0 = first0[j] - base0
            s1 = first1[j] - base1
            r0, r1 = max(s0, 0), min(s0 + nb, n0)
            c0, c1 = max(s1, 0), min(s1 + nb, n1)
            for a in range(r0, r1):
                fa = wj * f0[j, a - s0]
                if fa == 0.0:
                    continue
                for bb in range(c0, c1):
                    q[a, bb] += fa * f1[j, bb - s1]

    @numba.njit(cache=False, error_model="numpy")
    def _banded_log_mixture(
        i0, big, h, means, cw, pidx, start, comp, var, clip, reach, offset, union_share, dense
    ):  # pragma: no cover - compiled
        n_c, n0, n1 = i0.shape[0], big[0], big[1]
        nb = math.ceil(2.0 * math.sqrt(-2.0 * var * clip) / h) + 2
        first0, f0 = column_kernels._axis_bands(means[:, 0], h, var, clip, nb)
        first1, f1 = column_kernels._axis_bands(means[:, 1], h, var, clip, nb)
        out = np.empty((n_c, n0, n1))
        by_parent = np.argsort(pidx, kind="mergesort")
        k_max = 0
        for p in range(len(start) - 1):
            k_max = max(k_max, start[p + 1] - start[p])
        side = int(max(n0, n1) * (1.0 + union_share))  # (a union region's longest side)
        buf_a = np.empty(k_max * side, np.float32)
        buf_b = np.empty(k_max * side, np.float32)
        none = np.array([np.inf, -np.inf, np.inf, -np.inf])
        box = np.empty(4)
        core = np.empty(4)
        q = np.zeros((n0, n1))
        t = 0
        while t < n_c:  # the columns of one parent
            p = pidx[by_parent[t]]
            e = t
            u_lo0, u_lo1 = i0[by_parent[t], 0], i0[by_parent[t], 1]
            u_hi0, u_hi1 = u_lo0, u_lo1
            core[0], core[2] = -np.inf, -np.inf
            core[1], core[3] = np.inf, np.inf
            while e < n_c and pidx[by_parent[e]] == p:
                c = by_parent[e]
                u_lo0, u_lo1 = min(u_lo0, i0[c, 0]), min(u_lo1, i0[c, 1])
                u_hi0, u_hi1 = max(u_hi0, i0[c, 0] + n0), max(u_hi1, i0[c, 1] + n1)
                core[0] = max(core[0], i0[c, 0] * h - reach)  # in reach of every grid
                core[1] = min(core[1], (i0[c, 0] + n0) * h + reach)
                core[2] = max(core[2], i0[c, 1] * h - reach)
                core[3] = min(core[3], (i0[c, 1] + n1) * h + reach)
                e += 1
            m0, m1 = u_hi0 - u_lo0, u_hi1 - u_lo1
            shared = e - t > 1 and m0 * m1 <= union_share * (e - t) * n0 * n1
            shared = shared and core[0] <= core[1] and core[2] <= core[3]
            if shared:  # the components in reach of every grid summed once on the union
                qu = np.zeros((m0, m1))
                _band_sum(qu, u_lo0, u_lo1, h, means, cw, p, start, comp, first0, f0, first1,
                          f1, nb, core, none, dense, buf_a, buf_b)  # fmt: skip
            for k in range(t, e):  # each grid: its components (the others, when shared)
                c = by_parent[k]
                if shared:
                    d0, d1 = i0[c, 0] - u_lo0, i0[c, 1] - u_lo1
                    q[:] = qu[d0 : d0 + n0, d1 : d1 + n1]
                else:
                    q[:] = 0.0
                box[0], box[1] = i0[c, 0] * h - reach, (i0[c, 0] + n0) * h + reach
                box[2], box[3] = i0[c, 1] * h - reach, (i0[c, 1] + n1) * h + reach
                _band_sum(q, i0[c, 0], i0[c, 1], h, means, cw, p, start, comp, first0, f0,
                          first1, f1, nb, box, core if shared else none, dense, buf_a,
                          buf_b)  # fmt: skip
                off = offset[c]
                for a in range(n0):
                    for bb in range(n1):
                        v = q[a, bb]
                        out[c, a, bb] = math.log(v) + off if v > 0.0 else -np.inf
            t = e
        return out


def column_stats(
    x: np.ndarray, prior_lw: np.ndarray, parent: np.ndarray, ll: np.ndarray, log_floor: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per column ``u`` of ``lpost = prior_lw[:, parent] + ll`` (NaN as -inf): its largest
    ``m`` (U,), the moments (U, 6) of ``exp(lpost - m)`` (mass, ``y``, ``y^2``, ``y0 y1`` with
    ``y`` the particles about their mean), the box (U, 2), (U, 2) of the particles whose
    ``lpost - m >= log_floor`` (inf, -inf without any) and whether ``ll`` is finite anywhere."""
    x = np.ascontiguousarray(x, float)
    y = x - x.mean(axis=0)
    return _column_stats(
        y, x, np.ascontiguousarray(prior_lw, float), np.ascontiguousarray(parent, np.int64),
        np.ascontiguousarray(ll, float), float(log_floor),
    )  # fmt: skip


def same_keys(lw: np.ndarray) -> np.ndarray:
    """``column_entropy.same_columns``' keys (P, 2): each weight column normalised (weights below
    1e-9 of its largest dropped) projected on the two fixed patterns, times 1e8, rounded."""
    i = np.arange(len(lw))
    proj = np.stack([np.cos(2.399963 * i) + 2.0, np.sin(1.618034 * i) + 2.0], axis=1)
    return _same_keys(np.ascontiguousarray(lw, float), proj)


def lattice_log_mixture(
    i0: np.ndarray,
    big: np.ndarray,
    h: float,
    comps: tuple,
    prior_lw: np.ndarray,
    used: np.ndarray,
    pidx: np.ndarray,
    var: float,
    clip: float,
    reach: float,
) -> np.ndarray:
    """``column_grid._lattice_mixture``: ``log q`` (C, n0, n1) of column ``c``'s parent
    ``used[pidx[c]]`` on its lattice nodes ``(i0[c] + i + 1/2) h``, ``q`` the sum over the
    components (``comps``: means, log-weights, parent particle) within ``reach`` of its cells of
    ``w g0 g1 / (2 pi var)`` (``g = exp(-d^2 / 2 var)``, factors and weights relative to the
    parent's largest below ``exp(clip)`` 0), as ``column_kernels.banded_lattice_mixture`` sums
    them: each parent's weighed components listed once, sorted by their first coordinate, a
    column visiting those in its reach; a parent's columns share one sum on their grids' union
    when it is small (``UNION_SHARE``), and a region a few bands wide is a product of two band
    matrices (``DENSE_FACTOR``)."""
    means, clw0, cpar = comps
    means = np.ascontiguousarray(means, float)
    by_m0 = np.argsort(means[:, 0], kind="stable").astype(np.int64)
    shift, start, comp, cw = _parent_weights(
        np.ascontiguousarray(clw0, float), np.ascontiguousarray(cpar, np.int64),
        np.ascontiguousarray(prior_lw, float), np.ascontiguousarray(used, np.int64), by_m0,
        float(clip),
    )  # fmt: skip
    offset = shift[pidx] - math.log(2.0 * math.pi * var)
    return _banded_log_mixture(
        np.ascontiguousarray(i0, np.int64), np.asarray(big, np.int64), float(h), means, cw,
        np.ascontiguousarray(pidx, np.int64), start, comp, float(var), float(clip),
        float(reach), offset, UNION_SHARE, DENSE_FACTOR,
    )  # fmt: skip


def warm_up() -> None:
    """Compile the fused kernels now, on tiny inputs (numba compiles on first use); and free one
    16 MB block: glibc serves allocations above its mmap threshold (128 KiB at first) with fresh
    pages that fault on every first touch, and raises the threshold to the size of a freed such
    block, so that the remaining array stages' temporaries (~1 MB per chunk at 500 particles)
    come from the heap (the reference's own (N, U) temporaries did this as a side effect)."""
    block = np.empty(1 << 21)
    del block
    if not COMPILED:
        return
    pts = np.array([[0.0, 0.0], [1.0, 0.5]])
    lw = np.zeros((2, 1))
    column_stats(pts, lw, np.zeros(1, np.int64), lw, -18.0)
    same_keys(lw)
    comps = (pts, np.zeros(2), np.zeros(2, np.int64))
    one = np.zeros(1, np.int64)
    i0 = np.zeros((1, 2), np.int64)
    lattice_log_mixture(i0, np.array([2, 2]), 1.0, comps, lw, one, one, 1.0, -28.0, 6.0)
