"""Binned (grid) Gaussian mixture for compact clouds: ``q_u(x_i) = sum_j w_ju g(x_i - m_j)`` with
the isotropic kernel ``g(d) = exp(-|d|^2 / 2 var)``, for many weight columns ``u`` at once.

The dense sum costs ``N K`` kernel values and ``N K U`` multiply-adds. Here, on a grid of spacing
``h`` covering the points and the components:

1. each component's weight is spread onto the ``p x p`` grid nodes around it with the Lagrange
   interpolation weights of its position (``p``-point, per axis): ``g(y - m) ~ sum_c L_c(m)
   g(y - c)`` as a function of ``m``;
2. the grid of weights is convolved with the sampled kernel, separably (one matrix product per
   axis: the kernel factorises, ``g(d) = g1(d_1) g1(d_2)``): the binned mixture at every node;
3. the node values are interpolated at the points with the same ``p``-point Lagrange weights.

Error bound (absolute, per weight column): the ``p``-point Lagrange interpolant of ``g1(t)`` at
spacing ``h`` errs by at most ``e = W_p (h / sigma)^p max|He_p|`` with ``W_p = max |prod (s - k)| /
p!`` over the middle interval, and ``max |d^p/ds^p exp(-s^2 / 2)|`` bounded by
``HERMITE_BOUND[p]``. Step 1 then errs by at most ``e (2 + e)`` per unit weight (two factors),
step 3 by ``Lambda^2 e (2 + e)`` with ``Lambda`` the Lebesgue constant of the weights (the binned
mixture is a combination of kernels with coefficients summing in absolute value to at most
``Lambda^2`` per unit weight). So ``|q~ - q| <= error_bound(p, h/sigma) * sum_j w_ju``;
``tests/planning/test_grid_mixture.py`` checks it, and the planner's entropies against the dense
float64 reference. Values that come out <= 0 (only possible below the bound) are returned as 0
(``log = -inf``: no mass there, an absolute error within the bound).
"""

from __future__ import annotations

import math

import numpy as np

try:  # the compiled scatter / gather loops (the ``fast`` extra); numpy fallback below
    import numba
except ImportError:  # pragma: no cover
    numba = None

ORDER = 8  # Lagrange points per axis
H_RATIO = 0.25  # grid spacing / kernel sigma
KERNEL_FLOOR = -60.0  # sampled kernel factors below exp(-60) are 0 (no subnormal products)
HERMITE_BOUND = {4: 3.0, 6: 15.0, 8: 105.0}  # max |d^p/ds^p exp(-s^2/2)| (attained at s = 0)


def lagrange_weights(t: np.ndarray, p: int = ORDER) -> tuple[np.ndarray, np.ndarray]:
    """For grid coordinates ``t`` (M,) (node ``k`` at ``t = k``): the first of the ``p`` nodes
    around each ``t`` (M,) int and their Lagrange weights (M, p) (the middle interval: ``t`` lies
    between nodes ``p/2 - 1`` and ``p/2`` of its stencil)."""
    t = np.asarray(t, float)
    base = np.floor(t).astype(np.int64) - (p // 2 - 1)
    s = t - base
    w = np.ones((len(t), p))
    for k in range(p):
        for m in range(p):
            if m != k:
                w[:, k] *= (s - m) / (k - m)
    return base, w


def _node_polynomial_max(p: int) -> float:
    s = np.linspace(p // 2 - 1, p // 2, 2001)
    return float(np.max(np.abs(np.prod([s - k for k in range(p)], axis=0))))


def lebesgue_constant(p: int = ORDER) -> float:
    """max over the middle interval of sum_k |L_k(s)|."""
    s = np.linspace(0.0, 1.0, 2001) + (p // 2 - 1)
    _, w = lagrange_weights(s, p)
    return float(np.max(np.abs(w).sum(axis=1)))


def error_bound(p: int = ORDER, h_ratio: float = H_RATIO) -> float:
    """Bound on ``|q~ - q|`` per unit of column weight ``sum_j w_ju`` (see the module docstring)."""
    e = _node_polynomial_max(p) / math.factorial(p) * h_ratio**p * HERMITE_BOUND[p]
    lam = lebesgue_constant(p)
    return (1.0 + lam * lam) * e * (2.0 + e)


def grid_shape(
    x: np.ndarray, means: np.ndarray, var: float, h_ratio: float = H_RATIO, p: int = ORDER
):
    """Grid origin (2,), spacing and node counts (2,) covering ``x`` and ``means`` with stencils."""
    h = h_ratio * math.sqrt(var)
    lo = np.minimum(x.min(axis=0), means.min(axis=0)) - p * h
    hi = np.maximum(x.max(axis=0), means.max(axis=0)) + p * h
    return lo, h, (np.ceil((hi - lo) / h).astype(np.int64) + 1)


def grid_cost(x: np.ndarray, means: np.ndarray, var: float, n_cols: int) -> float:
    """Multiply-adds of ``grid_mixture`` (for choosing it over the dense sum)."""
    _, _, (g0, g1) = grid_shape(x, means, var)
    p2 = ORDER * ORDER
    return float(n_cols) * (g0 * g0 * g1 + g1 * g1 * g0 + p2 * (len(x) + len(means)))


def _axis_kernel(n: int, h: float, var: float) -> np.ndarray:
    d = h * np.arange(n)
    arg = (-0.5 / var) * (d[:, None] - d[None, :]) ** 2
    return np.where(arg >= KERNEL_FLOOR, np.exp(np.maximum(arg, KERNEL_FLOOR)), 0.0)


def grid_mixture(
    x: np.ndarray,
    means: np.ndarray,
    var: float,
    w: np.ndarray,
    h_ratio: float = H_RATIO,
    p: int = ORDER,
) -> np.ndarray:
    """``q (N, U)``: the binned approximation of ``sum_j w_ju exp(-|x_i - m_j|^2 / 2 var)`` for
    weights ``w (K, U) >= 0``, clamped at 0 (see the module docstring for the error bound)."""
    x = np.asarray(x, float)
    means = np.asarray(means, float)
    w = np.ascontiguousarray(w, float)
    u = w.shape[1]
    lo, h, (g0, g1) = grid_shape(x, means, var, h_ratio, p)
    # visiting components and points in grid order keeps the touched node rows in cache
    order = np.lexsort(((means[:, 1] - lo[1]) // h, (means[:, 0] - lo[0]) // h))
    mb0, ml0 = lagrange_weights((means[order, 0] - lo[0]) / h, p)
    mb1, ml1 = lagrange_weights((means[order, 1] - lo[1]) / h, p)
    grid = np.zeros((g0, g1, u))
    _scatter(mb0, ml0, mb1, ml1, w[order], grid)
    a0 = _axis_kernel(g0, h, var)
    a1 = _axis_kernel(g1, h, var)
    grid = (a0 @ grid.reshape(g0, g1 * u)).reshape(g0, g1, u)  # along axis 0
    # along axis 1 as one 2-D product (a batched matmul is pathological with threaded BLAS)
    grid = (a1 @ grid.transpose(1, 0, 2).reshape(g1, g0 * u)).reshape(g1, g0, u)  # (G1, G0, U)
    xo = np.lexsort(((x[:, 1] - lo[1]) // h, (x[:, 0] - lo[0]) // h))
    xb0, xl0 = lagrange_weights((x[xo, 0] - lo[0]) / h, p)
    xb1, xl1 = lagrange_weights((x[xo, 1] - lo[1]) / h, p)
    got = np.zeros((len(x), u))
    _gather(xb1, xl1, xb0, xl0, grid, got)
    out = np.empty_like(got)
    out[xo] = got
    np.maximum(out, 0.0, out=out)
    return out


def _scatter_numpy(b0, l0, b1, l1, w, grid) -> None:
    p = l0.shape[1]
    for a in range(p):
        for b in range(p):
            np.add.at(grid, (b0 + a, b1 + b), (l0[:, a] * l1[:, b])[:, None] * w)


def _gather_numpy(b0, l0, b1, l1, grid, out) -> None:
    p = l0.shape[1]
    for a in range(p):
        for b in range(p):
            out += (l0[:, a] * l1[:, b])[:, None] * grid[b0 + a, b1 + b]


if numba is not None:

    @numba.njit(cache=False)
    def _scatter(b0, l0, b1, l1, w, grid) -> None:  # pragma: no cover - compiled
        p = l0.shape[1]
        u = w.shape[1]
        for j in range(w.shape[0]):
            for a in range(p):
                for b in range(p):
                    c = l0[j, a] * l1[j, b]
                    row = grid[b0[j] + a, b1[j] + b]
                    for k in range(u):
                        row[k] += c * w[j, k]

    @numba.njit(cache=False)
    def _gather(b0, l0, b1, l1, grid, out) -> None:  # pragma: no cover - compiled
        p = l0.shape[1]
        u = out.shape[1]
        for i in range(out.shape[0]):
            o = out[i]
            for a in range(p):
                for b in range(p):
                    c = l0[i, a] * l1[i, b]
                    row = grid[b0[i] + a, b1[i] + b]
                    for k in range(u):
                        o[k] += c * row[k]

else:  # pragma: no cover
    _scatter, _gather = _scatter_numpy, _gather_numpy
