"""A weighted particle set as arrays: positions ``(N, d)`` and unnormalised log-weights ``(N,)``.

Log-domain weights keep a filter alive through likelihoods far below the float range; every derived
quantity (normalised weights, ESS, moments) uses a max-shift so it never under/overflows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def normalize_log_weights(log_weights: np.ndarray) -> np.ndarray:
    """Log-weights shifted so that ``sum(exp(.)) == 1``; all ``-inf`` gives uniform weights."""
    lw = np.asarray(log_weights, float)
    m = np.max(lw) if lw.size else 0.0
    if not np.isfinite(m):
        return np.full(lw.shape, -np.log(max(lw.size, 1)))
    return lw - (m + np.log(np.sum(np.exp(lw - m))))


def log_sum_exp(log_values: np.ndarray) -> float:
    """``log(sum(exp(v)))`` without overflow; ``-inf`` for an empty or all ``-inf`` input."""
    v = np.asarray(log_values, float)
    if v.size == 0:
        return -np.inf
    m = float(np.max(v))
    if not np.isfinite(m):
        return m
    return m + float(np.log(np.sum(np.exp(v - m))))


@dataclass(frozen=True)
class ParticleSet:
    """Particles ``positions (N, d)`` with unnormalised ``log_weights (N,)`` (immutable by use)."""

    positions: np.ndarray
    log_weights: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions, float)
        if pos.ndim == 1:
            pos = pos[:, None]
        if pos.ndim != 2:
            raise ValueError(f"positions must be (N, d), got shape {pos.shape}")
        lw = (
            np.full(len(pos), -np.log(max(len(pos), 1)))
            if self.log_weights is None
            else np.asarray(self.log_weights, float).reshape(-1)
        )
        if lw.shape != (len(pos),):
            raise ValueError(f"log_weights must be ({len(pos)},), got shape {lw.shape}")
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "log_weights", lw)

    @property
    def n(self) -> int:
        return len(self.positions)

    @property
    def dim(self) -> int:
        return self.positions.shape[1]

    def weights(self) -> np.ndarray:
        """Normalised weights ``(N,)`` summing to 1."""
        return np.exp(normalize_log_weights(self.log_weights))

    def normalized(self) -> ParticleSet:
        """The same set with log-weights normalised (``logsumexp == 0``)."""
        return ParticleSet(self.positions, normalize_log_weights(self.log_weights))

    def ess(self) -> float:
        """Effective sample size ``1 / sum(w^2)`` in [1, N]."""
        w = self.weights()
        return float(1.0 / np.sum(w * w))

    def mean(self) -> np.ndarray:
        """Weighted mean ``(d,)``."""
        return self.weights() @ self.positions

    def cov(self) -> np.ndarray:
        """Weighted covariance ``(d, d)`` (the maximum-likelihood form, normalised by sum w = 1)."""
        w = self.weights()
        c = self.positions - w @ self.positions
        return (c * w[:, None]).T @ c
