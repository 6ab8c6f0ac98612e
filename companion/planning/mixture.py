"""The mixture sums of the fast planner: ``log sum_j w_j p(x_i | x_old_j)`` for many weight columns.

One matrix product over the motion model's Gaussian components per horizon step, for every weight
column of the batched evaluation (``planning.scoring``): sparse (KD-tree pairs within
``TRUNCATE_SIGMAS``) for spread clouds; for compact ones dense, either in float64
(``mixture="exact"``, the reference) or in float32 (``dense_mixture32``: the step entropies agree
with the exact path to ~1e-7 nats; on large clouds its blocks of (points, components) that are all
beyond the clip are skipped), or, with ``binned=True``, the grid sum of ``planning.grid_mixture``
for a large compact cloud when ``binned_is_cheaper`` says so (absolute error <= 1.1e-5 of the
column weight). The compiled float32 loops are in ``planning.kernels32``, the compiled sparse sum
in ``planning.column_kernels``. Kept apart from the planner because it is the numerical core:
pure functions on arrays, no planner state.
"""

from __future__ import annotations

import math
from itertools import pairwise
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree

from companion.planning import column_kernels, kernels32
from companion.planning.grid_mixture import grid_cost, grid_mixture

TRUNCATE_SIGMAS = 6.0  # mixture terms beyond 6 sigma (< 2e-8 of the peak) are dropped
EXP_FLOOR = -80.0  # weight terms below exp(-80) relative to the largest are 0
KERNEL_EXP_CLIP = -700.0  # as tracking.motion.EXP_CLIP
DENSE_BLOCK = 1 << 20  # kernel entries per row block of the dense mixture
DENSE32_BLOCK = 1 << 23  # float32 kernel entries per row block (32 MB): few BLAS calls, as each
#   threaded call waits for its slowest thread (2-4x slower plans on a loaded 2-core machine)
SMALL_PRODUCT = 1 << 26  # float32 products with fewer multiply-adds are compiled loops, not BLAS:
#   a threaded BLAS call leaves its worker threads spinning, which halves a loaded machine's speed
F32_EXP_CLIP = -43.0  # float32 kernel terms below exp(-43) of their row's largest are 0 ...
F32_WEIGHT_FLOOR = -43.0  # ... and weights below exp(-43) of their column's largest: products stay
#   above exp(-86) > 1.2e-38, the smallest normal float32 (subnormals make the product ~100x slower)
NEAREST_BY_TREE = 256  # components from which each row's nearest is found by KD-tree (one pass)
PRUNE_BLOCK = 256  # points / components per block of the pruned float32 product
PRUNE_MIN_PAIRS = 1 << 20  # pruned product from this many (point, component) pairs
BINNED_PAIR_COST = 70.0  # binned_is_cheaper's cost model (multiply-add equivalents)
BINNED_MAC_COST = 6.0
BINNED_MIN_PAIRS = 1 << 22  # (point, component) pairs from which the binned sum may be chosen
SPARSE_PAIR_SHARE = 0.1  # sparse mixture when fewer than this share of pairs are in reach
SPARSE_BACKEND = "auto"  # the sparse sum: "numpy" (KD-tree pairs, a sparse matrix: the
#   reference) or "auto" (``column_kernels.sums_in_reach`` when numba is installed)


def log_mixture(
    x: np.ndarray,
    x_old: np.ndarray,
    log_w: np.ndarray,
    dt: float,
    motion: Any,
    mixture: str = "float32",
    binned: bool = True,
) -> np.ndarray:
    """log sum_j w_j p(x_i | x_old_j) for every column of log-weights (N_old, U) -> (N, U),
    one matrix product over the motion model's Gaussian components: dense for compact
    clouds, truncated at ``TRUNCATE_SIGMAS`` (sparse, KD-tree pairs) for spread ones, with
    rows that have no component within reach done exactly. ``mixture``: "float32" or "exact"
    (float64) for the dense sum; ``binned``: with "float32", the grid sum where it is cheaper."""
    means, clw, parent = motion.components(x_old, dt)
    var = motion.variance(dt)
    shift = np.max(log_w, axis=0)
    arg = log_w[parent] - shift[None, :] + clw[:, None]
    wcomp = np.where(arg < EXP_FLOOR, 0.0, np.exp(np.maximum(arg, EXP_FLOOR)))  # (K, U)
    reach = TRUNCATE_SIGMAS * math.sqrt(var)
    sparse = pairs_within_reach(x, means, reach) < SPARSE_PAIR_SHARE * len(x) * len(means)
    if sparse:
        if SPARSE_BACKEND == "numpy" or not column_kernels.COMPILED:
            pairs = cKDTree(x).sparse_distance_matrix(cKDTree(means), reach, output_type="ndarray")
            kern = coo_matrix(
                (np.exp((-0.5 / var) * pairs["v"] ** 2), (pairs["i"], pairs["j"])),
                shape=(len(x), len(means)),
            ).tocsr()
            mix = kern @ wcomp
            empty = np.flatnonzero(np.diff(kern.indptr) == 0)
        else:  # the same sum, compiled, without the sparse matrix
            mix, hits = column_kernels.sums_in_reach(x, np.zeros((1, 2)), means, var, reach, wcomp)
            empty = np.flatnonzero(hits == 0)
        if len(empty):
            mix[empty] = dense_kernel(x[empty], means, var) @ wcomp
    elif mixture == "float32":
        if binned and binned_is_cheaper(x, means, var, wcomp.shape[1]):
            out = binned_log_mixture(x, means, var, wcomp)
        else:
            out = dense_mixture32(x, means, var, wcomp)
        out += shift[None, :]
        return out
    else:
        mix = np.empty((len(x), wcomp.shape[1]))
        rows = max(1, DENSE_BLOCK // max(len(means), 1))
        for r0 in range(0, len(x), rows):  # row blocks bound the (N, K) kernel's memory
            blk = slice(r0, r0 + rows)
            mix[blk] = dense_kernel(x[blk], means, var) @ wcomp
    with np.errstate(divide="ignore"):
        out = np.log(mix)
    return out + shift[None, :] - math.log(2.0 * math.pi * var)


def dense_kernel(x: np.ndarray, means: np.ndarray, var: float) -> np.ndarray:
    """exp(-d^2 / 2 var) with the exponent clipped at -700 as the tracking reference does
    (no subnormal numbers, which make exp and the matrix product many times slower)."""
    centre = means.mean(axis=0)
    a, b = x - centre, means - centre
    arg = a @ (2.0 * b.T)
    arg -= np.sum(a * a, axis=1)[:, None]
    arg -= np.sum(b * b, axis=1)[None, :]
    np.minimum(arg, 0.0, out=arg)
    arg *= 0.5 / var
    np.maximum(arg, KERNEL_EXP_CLIP, out=arg)
    return np.exp(arg, out=arg)


def dense_mixture32(
    x: np.ndarray, means: np.ndarray, var: float, wcomp: np.ndarray, prune: bool = True
) -> np.ndarray:
    """``log(K @ wcomp) - log(2 pi var)`` for the Gaussian kernel ``K_ij = exp(-|x_i - m_j|^2 / 2
    var)`` in float32: exp and the matrix product (about 10x and 2x faster than in float64).

    Each kernel row is scaled by its largest entry ``exp(a_i)`` (the nearest component) and each
    weight column (already scaled to a largest entry of 1) keeps its entries down to
    ``exp(F32_WEIGHT_FLOOR)``; kernel terms below ``exp(F32_EXP_CLIP)`` of their row's largest and
    weights below the floor are exactly 0. The two exponents sum to more than -87.3 (the smallest
    normal float32), so no product is subnormal (subnormal arithmetic makes the product ~100x
    slower on x86). Error against the exact float64 kernel: kept terms are within ~1e-6 relative
    (float32 rounding of exponent, exp and sum); the dropped ones sum to at most
    ``K (exp(F32_EXP_CLIP) + exp(F32_WEIGHT_FLOOR))`` in units of (row scale) x (column's largest
    weight), ~1e-14 for K = 5000: values that far below a column's peak weigh nothing in the
    entropy (``tests/planning/test_rhc.py`` checks the entropies against the exact path). A column
    with no kept term at all is recomputed with the exact kernel.
    """
    n, k = len(x), len(means)
    scale = 0.5 / var
    w32 = np.where(wcomp >= math.exp(F32_WEIGHT_FLOOR), wcomp, 0.0).astype(np.float32)
    out32 = np.empty((n, wcomp.shape[1]), np.float32)
    rows = max(1, DENSE32_BLOCK // max(k, 1))
    row_max = np.empty(n)
    small = kernels32.COMPILED and float(n) * k * wcomp.shape[1] <= SMALL_PRODUCT
    d_min = None
    if kernels32.COMPILED and k >= NEAREST_BY_TREE:  # the nearest components by KD-tree: one pass
        d_min = cKDTree(means).query(x, k=1)[0] ** 2
    if d_min is not None and prune and float(n) * k >= PRUNE_MIN_PAIRS:
        _pruned_products32(x, means, scale, d_min, w32, out32)
        row_max[:] = -scale * d_min
    else:
        arg = np.empty((min(rows, n), k), np.float32)
        for r0 in range(0, n, rows):
            r1 = min(n, r0 + rows)
            a = arg[: r1 - r0]
            if d_min is None:
                kernels32.kernel_exponents32(
                    x[r0:r1], means, scale, F32_EXP_CLIP, a, row_max[r0:r1]
                )
            else:
                kernels32.kernel_exponents32_given_min(
                    x[r0:r1], means, scale, F32_EXP_CLIP, d_min[r0:r1], a
                )
                row_max[r0:r1] = -scale * d_min[r0:r1]
            np.exp(a, out=a)
            if small:
                kernels32.matmul_skip_zeros(a, w32, out32[r0:r1])
            else:
                np.matmul(a, w32, out=out32[r0:r1])
    dead = np.flatnonzero(~np.any(out32 > 0.0, axis=0))
    with np.errstate(divide="ignore"):
        np.log(out32, out=out32)  # in float32 (vectorised): adds ~1e-7 to the float32 value's error
    out = out32.astype(np.float64)
    out += row_max[:, None]
    if len(dead):  # pragma: no cover - needs every point beyond 9 sigma of the column's mass
        with np.errstate(divide="ignore"):
            exact = dense_kernel(x, means, var) @ wcomp[:, dead]
            out[:, dead] = np.log(exact)
    out -= math.log(2.0 * math.pi * var)
    return out


def _spatial_blocks(p: np.ndarray, size: int) -> list[np.ndarray]:
    """Indices of ``p (M, 2)`` split at the median of the longer side until blocks have at most
    ``size`` points (compact blocks for the pruned product)."""
    out, todo = [], [np.arange(len(p))]
    while todo:
        idx = todo.pop()
        if len(idx) <= size:
            out.append(idx)
            continue
        q = p[idx]
        ax = int(np.argmax(q.max(axis=0) - q.min(axis=0)))
        half = len(idx) // 2
        part = np.argpartition(q[:, ax], half)
        todo += [idx[part[:half]], idx[part[half:]]]
    return out


def _pruned_products32(
    x: np.ndarray,
    means: np.ndarray,
    scale: float,
    d_min: np.ndarray,
    w32: np.ndarray,
    out32: np.ndarray,
) -> None:
    """``out32 = exp(A) @ w32`` for the clipped float32 exponents ``A`` of
    ``kernels32.kernel_exponents32_given_min``, skipping the pairs of (point block, component
    block) whose every entry is clipped (exactly 0): with spatially compact blocks, the smallest
    box-to-box squared distance ``D2`` and the block's largest row minimum ``M``, every exponent is
    at most ``(M - D2) scale``; below ``F32_EXP_CLIP`` the block is skipped. Same values as the
    unpruned loop up to the float32 summation order."""
    comp_blocks = _spatial_blocks(means, PRUNE_BLOCK)
    c_lo = np.array([means[b].min(axis=0) for b in comp_blocks])
    c_hi = np.array([means[b].max(axis=0) for b in comp_blocks])
    order = np.concatenate(comp_blocks)
    m_sorted = np.ascontiguousarray(means[order])
    w_sorted = np.ascontiguousarray(w32[order])
    starts = np.cumsum([0] + [len(b) for b in comp_blocks])
    small = float(len(x)) * len(means) * w32.shape[1] <= SMALL_PRODUCT  # as the unpruned loop
    if not small:  # per component block: only the weight columns with a nonzero entry there
        active = [np.flatnonzero(np.any(w_sorted[a:b] != 0.0, axis=0)) for a, b in pairwise(starts)]
        w_active = [
            np.ascontiguousarray(w_sorted[a:b][:, act])
            for (a, b), act in zip(pairwise(starts), active, strict=True)
        ]
    for rows in _spatial_blocks(x, PRUNE_BLOCK):
        xr = x[rows]
        lo, hi = xr.min(axis=0), xr.max(axis=0)
        gap = np.maximum(0.0, np.maximum(c_lo - hi[None, :], lo[None, :] - c_hi))
        keep = (float(d_min[rows].max()) - np.sum(gap * gap, axis=1)) * scale >= F32_EXP_CLIP
        if small:
            idx = np.concatenate(
                [np.arange(starts[b], starts[b + 1]) for b in np.flatnonzero(keep)]
            )
            a = np.empty((len(rows), len(idx)), np.float32)
            kernels32.kernel_exponents32_given_min(
                xr, m_sorted[idx], scale, F32_EXP_CLIP, d_min[rows], a
            )
            np.exp(a, out=a)
            res = np.empty((len(rows), w32.shape[1]), np.float32)
            kernels32.matmul_skip_zeros(a, w_sorted[idx], res)
            out32[rows] = res
            continue
        res = np.zeros((len(rows), w32.shape[1]), np.float32)
        for b in np.flatnonzero(keep):
            act = active[b]
            if len(act) == 0:
                continue
            m_b = m_sorted[starts[b] : starts[b + 1]]
            a = np.empty((len(rows), len(m_b)), np.float32)
            kernels32.kernel_exponents32_given_min(xr, m_b, scale, F32_EXP_CLIP, d_min[rows], a)
            np.exp(a, out=a)
            if len(act) == w32.shape[1]:
                res += a @ w_active[b]
            else:
                res[:, act] += a @ w_active[b]
        out32[rows] = res


def binned_is_cheaper(x: np.ndarray, means: np.ndarray, var: float, n_cols: int) -> bool:
    """Only for large clouds (``BINNED_MIN_PAIRS``): the binned sum's error is absolute, at most
    ``grid_mixture.error_bound()`` (1.1e-5) of the column's weight, so far-tail values (which
    carry no entropy) lose the relative accuracy the dense float32 sum keeps. Cost model: a dense
    float32 pair costs about as much as ``BINNED_PAIR_COST`` multiply-adds
    (exponent and exp) plus one per column; a grid multiply-add ``BINNED_MAC_COST`` of them
    (scattered access, float64). Measured on the planner benchmark's clouds."""
    dense = float(len(x)) * len(means) * (BINNED_PAIR_COST + n_cols)
    if float(len(x)) * len(means) < BINNED_MIN_PAIRS:
        return False
    return BINNED_MAC_COST * grid_cost(x, means, var, n_cols) < dense


def binned_log_mixture(
    x: np.ndarray, means: np.ndarray, var: float, wcomp: np.ndarray
) -> np.ndarray:
    """``log(grid_mixture) - log(2 pi var)``: the binned counterpart of ``dense_mixture32``."""
    q = grid_mixture(x, means, var, wcomp)
    with np.errstate(divide="ignore"):
        return np.log(q) - math.log(2.0 * math.pi * var)


def pairs_within_reach(x: np.ndarray, means: np.ndarray, reach: float) -> float:
    """Upper estimate of the (point, component) pairs closer than ``reach``: counts on a grid of
    ``reach`` cells, each point paired with the components of its 3 x 3 cell neighbourhood."""
    lo = np.minimum(x.min(axis=0), means.min(axis=0))
    ix = np.floor((x - lo) / reach).astype(np.int64)
    im = np.floor((means - lo) / reach).astype(np.int64)
    shape = np.maximum(ix.max(axis=0), im.max(axis=0)) + 3
    if float(np.prod(shape)) > 4.0 * (len(x) + len(means)):  # sparse enough to need no count
        return 0.0
    grid = np.zeros(tuple(shape))
    np.add.at(grid, (im[:, 0] + 1, im[:, 1] + 1), 1.0)
    pad = np.pad(grid, 1)  # 3 x 3 neighbourhood sums by shifted slices (the border cells are 0)
    h, w = grid.shape
    near = sum(
        pad[1 + di : 1 + di + h, 1 + dj : 1 + dj + w] for di in (-1, 0, 1) for dj in (-1, 0, 1)
    )
    return float(near[ix[:, 0] + 1, ix[:, 1] + 1].sum())
