"""Compiled loops of the batched grid entropy (``planning.column_grid``) and its neighbours.

``regular_sums`` is ``column_grid``'s rule for the cells no cut crosses (a tensor Gauss-Legendre
rule per cell on ``log f`` interpolated from the 3 x 3 nodes around), compiled with numba when
the optional ``fast`` extra is installed; the numpy version in ``column_grid`` is the reference
it is tested against; ``banded_lattice_mixture`` is ``column_grid``'s per-column mixture on its
lattice, each component summed over its band of nodes only (the reference: the float32 products
of the gathered components); ``inside_linear`` and ``inside_share`` are ``column_likelihood``'s
footprint tests (numpy references in ``CameraColumns``); ``sums_in_reach`` is the Gaussian sum
truncated at a radius that ``column_entropy``'s cubature nodes and ``planning.mixture``'s sparse
mixture need, without building their sparse kernels (the references). ``COMPILED`` says
whether the compiled versions exist. Pure array code.
"""

from __future__ import annotations

import math

import numpy as np

try:  # optional (the ``fast`` extra); column_grid falls back to its numpy loops
    import numba
except ImportError:  # pragma: no cover
    numba = None

COMPILED = numba is not None

if numba is not None:

    @numba.njit(cache=False, error_model="numpy")
    def _patch(v, c, i, j, floor, out):  # pragma: no cover - compiled
        n0, n1 = v.shape[1], v.shape[2]
        for a in range(3):
            ii = min(max(i + a - 1, 0), n0 - 1)
            for b in range(3):
                jj = min(max(j + b - 1, 0), n1 - 1)
                x = v[c, ii, jj]
                if not x >= floor:  # NaN and values below the floor
                    x = floor
                out[3 * a + b] = x

    @numba.njit(cache=False, error_model="numpy")
    def _at(p, lag, a, b):  # pragma: no cover - compiled
        s = 0.0
        for da in range(3):
            la = lag[a, da]
            for db in range(3):
                s += la * lag[b, db] * p[3 * da + db]
        return s

    @numba.njit(cache=False, error_model="numpy")
    def regular_sums(
        lq, top, floor, regular, row, inside, ll_in, ll_out, vary, lag, wt, tail
    ):  # pragma: no cover - compiled
        """See ``column_grid._regular_sums`` (the numpy reference)."""
        n_c, n0, n1 = lq.shape
        r = lag.shape[0]
        looks = inside.shape[0]
        s0 = np.zeros(n_c)
        s1 = np.zeros(n_c)
        p = np.empty(9)
        q = np.empty(9)
        val = np.empty(r * r)
        for c in range(n_c):
            tc = row[c]
            for i in range(n0):
                for j in range(n1):
                    if not regular[c, i, j]:
                        continue
                    _patch(lq, c, i, j, floor[c], p)
                    for a in range(r):
                        for b in range(r):
                            val[a * r + b] = _at(p, lag, a, b)
                    if tc >= 0:
                        for k in range(looks):
                            if inside[k, tc, i, j]:
                                if vary[tc]:
                                    _patch(ll_in[k], tc, i, j, -tail, q)
                                    for a in range(r):
                                        for b in range(r):
                                            val[a * r + b] += _at(q, lag, a, b)
                                else:
                                    for m in range(r * r):
                                        val[m] += ll_in[k, tc, i, j]
                            else:
                                for m in range(r * r):
                                    val[m] += ll_out[k, tc]
                    for m in range(r * r):
                        rel = val[m] - top[c]
                        if rel > -745.0:
                            f = wt[m] * math.exp(rel)
                            s0[c] += f
                            s1[c] += f * rel
        return s0, s1

    @numba.njit(cache=False, error_model="numpy")
    def _lag3(u, out):  # pragma: no cover - compiled
        out[0] = u * (u - 1.0) / 2.0
        out[1] = 1.0 - u * u
        out[2] = u * (u + 1.0) / 2.0

    @numba.njit(cache=False, error_model="numpy")
    def cell_sums(
        c, ii, jj, u, w0, w1, lq, floor, top, row, ll_in, ll_out, vary, ins, tail, s0, s1
    ):  # pragma: no cover - compiled
        """See ``column_grid._cell_sums`` (the numpy reference): per entry the points ``u``
        (2, E, r) (cell units) with their weights ``w0``, ``w1`` (E, r), ``ins`` (L, E, r r)
        each look's footprint's share there (touched columns)."""
        r = u.shape[2]
        looks = ll_out.shape[0]
        p = np.empty(9)
        q = np.empty(9)
        la = np.empty(3)
        lb = np.empty(3)
        for e in range(len(c)):
            ce, i, j = c[e], ii[e], jj[e]
            tc = row[ce]
            _patch(lq, ce, i, j, floor[ce], p)
            for a in range(r):
                _lag3(u[0, e, a], la)
                for b in range(r):
                    _lag3(u[1, e, b], lb)
                    val = 0.0
                    for da in range(3):
                        for db in range(3):
                            val += la[da] * lb[db] * p[3 * da + db]
                    w = w0[e, a] * w1[e, b]
                    share = 1.0
                    out = -np.inf  # (one look: the sub-cell's part outside the footprint)
                    if tc >= 0:
                        for k in range(looks):
                            lin = ll_in[k, tc, i, j]
                            if vary[tc]:
                                _patch(ll_in[k], tc, i, j, -tail, q)
                                lin = 0.0
                                for da in range(3):
                                    for db in range(3):
                                        lin += la[da] * lb[db] * q[3 * da + db]
                            sk = ins[k, e, a * r + b]
                            if looks == 1:
                                share = sk
                                out = val + ll_out[k, tc]
                                val += lin
                            elif sk >= 0.5:
                                val += lin
                            else:
                                val += ll_out[k, tc]
                    for rel, part in ((val - top[ce], share), (out - top[ce], 1.0 - share)):
                        if part > 0.0 and rel > -745.0:
                            f = w * part * math.exp(rel)
                            s0[ce] += f
                            s1[ce] += f * rel

    @numba.njit(cache=False, error_model="numpy")
    def inside_linear(
        groups, points, rot, tr, pos, alive, k_cam, width, height, r2max
    ):  # pragma: no cover - compiled
        """See ``column_likelihood.CameraColumns.inside`` (the numpy reference): each look's
        undistorted pinhole test and range, operation for operation."""
        fx, fy, cx, cy = k_cam[0, 0], k_cam[1, 1], k_cam[0, 2], k_cam[1, 2]
        looks = rot.shape[1]
        out = np.zeros((looks, len(groups)), np.bool_)
        for k in range(looks):
            for m in range(len(groups)):
                g = groups[m]
                if not alive[g, k]:
                    continue
                n, e = points[m, 0], points[m, 1]
                x = rot[g, k, 0, 0] * n + rot[g, k, 0, 1] * e + tr[g, k, 0]
                y = rot[g, k, 1, 0] * n + rot[g, k, 1, 1] * e + tr[g, k, 1]
                z = rot[g, k, 2, 0] * n + rot[g, k, 2, 1] * e + tr[g, k, 2]
                u, v = fx * x, fy * y
                dn, de = n - pos[g, k, 0], e - pos[g, k, 1]
                out[k, m] = (
                    z > 1e-9
                    and u >= -(cx + 0.5) * z
                    and u <= (width - 0.5 - cx) * z
                    and v >= -(cy + 0.5) * z
                    and v <= (height - 0.5 - cy) * z
                    and dn * dn + de * de <= r2max
                )
        return out

    @numba.njit(cache=False, error_model="numpy")
    def inside_share(groups, points, normal, offset, half):  # pragma: no cover - compiled
        """See ``column_likelihood.CameraColumns.inside_share`` (the numpy reference): per look
        the product over the polygon's edges of the square's share on the inner side."""
        looks, n_e = normal.shape[1], normal.shape[2]
        out = np.ones((looks, len(groups)))
        for m in range(len(groups)):
            g = groups[m]
            for k in range(looks):
                prod = 1.0
                for j in range(n_e):
                    nx, ny = normal[g, k, j, 0], normal[g, k, j, 1]
                    t = -(nx * points[m, 0] + ny * points[m, 1] - offset[g, k, j])
                    a, b = half * abs(nx), half * abs(ny)
                    if b > a:
                        a, b = b, a
                    if t == np.inf:
                        f = 1.0
                    elif t == -np.inf:
                        f = 0.0
                    elif b <= 1e-9 * a:
                        f = min(max((t + a) / (2.0 * a), 0.0), 1.0)
                    elif t <= -a + b:
                        f = min(max(t + a + b, 0.0), 2.0 * b) ** 2 / (8.0 * a * b)
                    elif t <= a - b:
                        f = (t + a) / (2.0 * a)
                    else:
                        f = 1.0 - max(a + b - t, 0.0) ** 2 / (8.0 * a * b)
                    if not f == f:  # NaN: as the reference's clip, then 1 - f
                        f = 0.0
                    prod *= 1.0 - min(max(f, 0.0), 1.0)
                out[k, m] = prod
        return out

    @numba.njit(cache=False, error_model="numpy")
    def _sums_in_cells(
        centres, offs, sources, var, r2, w, start, order, lo, n_cells, cell
    ):  # pragma: no cover - compiled
        """``sums_in_reach``'s loop: the candidate sources of each centre from the 3 x 3 cells
        around its own (side ``cell`` >= the radius + the largest offset; ``order`` the sources
        sorted by cell, ``start`` each cell's first)."""
        m_n, n_s, p_n = centres.shape[0], offs.shape[0], w.shape[1]
        q = np.zeros((n_s * m_n, p_n))
        hits = np.zeros(m_n, np.int64)
        for j in range(m_n):
            c0 = math.floor((centres[j, 0] - lo[0]) / cell)
            c1 = math.floor((centres[j, 1] - lo[1]) / cell)
            for a in range(max(c0 - 1, 0), min(c0 + 2, n_cells[0])):
                for b in range(max(c1 - 1, 0), min(c1 + 2, n_cells[1])):
                    c = a * n_cells[1] + b
                    for t in range(start[c], start[c + 1]):
                        i = order[t]
                        e0 = centres[j, 0] - sources[i, 0]
                        e1 = centres[j, 1] - sources[i, 1]
                        for s in range(n_s):
                            d0 = e0 + offs[s, 0]
                            d1 = e1 + offs[s, 1]
                            d2 = d0 * d0 + d1 * d1
                            if d2 <= r2:
                                hits[j] += 1
                                kv = math.exp((-0.5 / var) * d2)
                                row = s * m_n + j
                                for p in range(p_n):
                                    q[row, p] += kv * w[i, p]
        return q, hits

    @numba.njit(cache=False, error_model="numpy")
    def _axis_bands(m, h, var, clip, nb):  # pragma: no cover - compiled
        """Per component the first lattice index (K,) of its band of ``nb`` nodes ``(L + 1/2) h``
        along one axis and its kernel factors there (K, nb), below ``exp(clip)`` 0."""
        first = np.empty(len(m), np.int64)
        f = np.zeros((len(m), nb))
        dmax = math.sqrt(-2.0 * var * clip)
        for j in range(len(m)):
            first[j] = math.floor((m[j] - dmax) / h - 0.5)
            for t in range(nb):
                arg = (-0.5 / var) * ((first[j] + t + 0.5) * h - m[j]) ** 2
                if arg >= clip:
                    f[j, t] = math.exp(arg)
        return first, f

    @numba.njit(cache=False, error_model="numpy")
    def banded_lattice_mixture(i0, big, h, means, w, pidx, var, clip, reach):  # pragma: no cover
        """See ``column_grid._lattice_mixture`` (the numpy reference, in float32): per column
        ``c`` the sum over the components ``j`` (within ``reach`` of its grid's cells, weight
        > 0) of ``w[j, pidx[c]] g0 g1`` with ``g = exp(-d^2 / 2 var)`` at its nodes
        ``(i0[c] + i + 1/2) h``, factors below ``exp(clip)`` 0: each component only over the
        band of lattice nodes where its factors are not (``|d| <= sqrt(-2 var clip)``), the
        factors computed once per component."""
        n_c, n0, n1 = i0.shape[0], big[0], big[1]
        nb = math.ceil(2.0 * math.sqrt(-2.0 * var * clip) / h) + 2
        first0, f0 = _axis_bands(means[:, 0], h, var, clip, nb)
        first1, f1 = _axis_bands(means[:, 1], h, var, clip, nb)
        q = np.zeros((n_c, n0, n1))
        for c in range(n_c):
            p = pidx[c]
            lo0, hi0 = i0[c, 0] * h - reach, (i0[c, 0] + n0) * h + reach
            lo1, hi1 = i0[c, 1] * h - reach, (i0[c, 1] + n1) * h + reach
            for j in range(means.shape[0]):
                wj = w[j, p]
                m0, m1 = means[j, 0], means[j, 1]
                if not (wj > 0.0 and m0 >= lo0 and m0 <= hi0 and m1 >= lo1 and m1 <= hi1):
                    continue
                s0 = first0[j] - i0[c, 0]  # the band's first node, in the grid's rows
                s1 = first1[j] - i0[c, 1]
                a0, a1 = max(s0, 0), min(s0 + nb, n0)
                b0, b1 = max(s1, 0), min(s1 + nb, n1)
                for a in range(a0, a1):
                    fa = wj * f0[j, a - s0]
                    if fa == 0.0:
                        continue
                    row = q[c, a]
                    for b in range(b0, b1):
                        row[b] += fa * f1[j, b - s1]
        return q


def sums_in_reach(
    centres: np.ndarray,
    offs: np.ndarray,
    sources: np.ndarray,
    var: float,
    radius: float,
    w: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian sums truncated at ``radius``, compiled (numba required: the callers keep their
    sparse-matrix references): ``q[(s, j), :] = sum_i exp(-d^2 / 2 var) w[i, :]`` over the
    sources ``i`` (K, 2) with ``d = |centres[j] + offs[s] - sources[i]| <= radius`` (rows
    offset-major, (S M, P)), and each centre's count of such (source, offset) pairs (M,)."""
    sources = np.ascontiguousarray(sources, float)
    cell = (radius + float(np.max(np.linalg.norm(offs, axis=1)))) * (1.0 + 1e-9)
    lo = sources.min(axis=0)
    n_cells = np.floor((sources.max(axis=0) - lo) / cell).astype(np.int64) + 1
    ids = np.floor((sources - lo) / cell).astype(np.int64)
    cid = ids[:, 0] * n_cells[1] + ids[:, 1]
    order = np.argsort(cid, kind="stable")
    start = np.searchsorted(cid[order], np.arange(n_cells[0] * n_cells[1] + 1))
    return _sums_in_cells(
        np.ascontiguousarray(centres, float), np.ascontiguousarray(offs, float), sources,
        float(var), radius * radius, np.ascontiguousarray(w, float), start, order, lo, n_cells,
        cell,
    )  # fmt: skip


def warm_up() -> None:
    """Compile ``sums_in_reach`` and ``banded_lattice_mixture`` now, on tiny inputs (numba
    compiles on first use: ~1 s each, else inside the first plan that needs them)."""
    if not COMPILED:
        return
    pts, w = np.zeros((2, 2)), np.ones((2, 1))
    sums_in_reach(pts, np.zeros((1, 2)), pts, 1.0, 1.0, w)
    i0 = np.zeros((1, 2), np.int64)
    banded_lattice_mixture(i0, np.array([2, 2], np.int64), 1.0, pts, w, np.zeros(1, np.int64),
                           1.0, -28.0, 6.0)  # fmt: skip
