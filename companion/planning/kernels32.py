"""Compiled float32 loops of the planner's dense mixture (``planning.mixture``).

The Gaussian kernel's exponents per (point, component) pair and a product that skips the zero
(truncated) kernel entries, compiled with numba when the optional ``fast`` extra is installed;
``kernel_exponents32_numpy`` is the reference they are tested against. ``COMPILED`` says whether
the compiled versions exist: ``kernel_exponents32_given_min`` and ``matmul_skip_zeros`` are
defined only then (the mixture checks ``COMPILED`` before taking those paths). Pure array code.
"""

from __future__ import annotations

import numpy as np

try:  # optional compiled kernel exponents (the ``fast`` extra); the numpy version is the reference
    import numba
except ImportError:  # pragma: no cover
    numba = None

COMPILED = numba is not None


def kernel_exponents32_numpy(
    x: np.ndarray,
    means: np.ndarray,
    scale: float,
    clip: float,
    out: np.ndarray,
    row_max: np.ndarray,
) -> None:
    """Reference for the compiled version: ``out_ij = a_ij - max_j a_ij`` (float32, ``-inf`` below
    ``clip``) and ``row_max_i = max_j a_ij`` with ``a_ij = -scale |x_i - m_j|^2`` (float64)."""
    d2 = (x[:, None, 0] - means[None, :, 0]) ** 2 + (x[:, None, 1] - means[None, :, 1]) ** 2
    d_min = d2.min(axis=1)
    row_max[:] = -scale * d_min
    a = (d_min[:, None] - d2) * scale
    a[a < clip] = -np.inf
    out[:] = a


if numba is not None:

    @numba.njit(cache=False, error_model="numpy")
    def kernel_exponents32(
        x: np.ndarray,
        means: np.ndarray,
        scale: float,
        clip: float,
        out: np.ndarray,
        row_max: np.ndarray,
    ) -> None:
        k = means.shape[0]
        m0 = means[:, 0].copy()
        m1 = means[:, 1].copy()
        for i in range(x.shape[0]):
            x0, x1 = x[i, 0], x[i, 1]
            d_min = np.inf
            for j in range(k):
                d = (x0 - m0[j]) ** 2 + (x1 - m1[j]) ** 2
                d_min = min(d_min, d)
            row_max[i] = -scale * d_min
            for j in range(k):
                a = (d_min - ((x0 - m0[j]) ** 2 + (x1 - m1[j]) ** 2)) * scale
                out[i, j] = a if a >= clip else -np.inf

    @numba.njit(cache=False, error_model="numpy")
    def kernel_exponents32_given_min(
        x: np.ndarray,
        means: np.ndarray,
        scale: float,
        clip: float,
        d_min: np.ndarray,
        out: np.ndarray,
    ) -> None:
        """``kernel_exponents32`` with each row's smallest squared distance ``d_min`` given (from
        a KD-tree): one pass over the pairs instead of two. Rounding can put a pair a hair nearer
        than ``d_min``: its exponent is clamped at 0."""
        k = means.shape[0]
        m0 = means[:, 0].copy()
        m1 = means[:, 1].copy()
        for i in range(x.shape[0]):
            x0, x1, dm = x[i, 0], x[i, 1], d_min[i]
            for j in range(k):
                a = min((dm - ((x0 - m0[j]) ** 2 + (x1 - m1[j]) ** 2)) * scale, 0.0)
                out[i, j] = a if a >= clip else -np.inf

    @numba.njit(cache=False, error_model="numpy")
    def matmul_skip_zeros(a: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:
        """``out = a @ w`` (float32), skipping the zero (truncated) kernel entries of ``a``."""
        out[:] = 0.0
        for i in range(a.shape[0]):
            for j in range(a.shape[1]):
                aij = a[i, j]
                if aij != 0.0:
                    for u in range(w.shape[1]):
                        out[i, u] += aij * w[j, u]

else:  # pragma: no cover
    kernel_exponents32 = kernel_exponents32_numpy
