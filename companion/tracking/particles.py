"""A weighted particle set as arrays: positions ``(N, d)`` and unnormalised log-weights ``(N,)``.

Log-domain weights keep a filter alive through likelihoods far below the float range; every derived
quantity (normalised weights, ESS, moments) uses a max-shift so it never under/overflows.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np


def normalize_log_weights(log_weights: np.ndarray) -> np.ndarray:
    """Log-weights shifted so that ``sum(exp(.)) == 1``; all ``-inf`` gives uniform weights."""
    lw = np.asarray(log_weights, float)
    m = np.maximum.reduce(lw, axis=None) if lw.size else 0.0  # np.max without its wrapper
    if not -np.inf < m < np.inf:
        return np.full(lw.shape, -np.log(max(lw.size, 1)))
    e = lw - m
    return lw - (m + np.log(np.add.reduce(np.exp(e, out=e), axis=None)))


def normalized_with_weights(log_weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``normalize_log_weights`` and the weights with it from the same exponentials
    (``exp(lw - max) / sum``: one exp over the particles, not two; the weights differ from
    ``exp`` of the normalised log-weights by a rounding at most)."""
    lw = np.asarray(log_weights, float)
    m = np.maximum.reduce(lw, axis=None) if lw.size else 0.0
    if not -np.inf < m < np.inf:
        out = np.full(lw.shape, -np.log(max(lw.size, 1)))
        return out, np.exp(out)
    e = lw - m
    np.exp(e, out=e)
    total = np.add.reduce(e, axis=None)
    e /= total
    return lw - (m + np.log(total)), e


def log_sum_exp(log_values: np.ndarray) -> float:
    """``log(sum(exp(v)))`` without overflow; ``-inf`` for an empty or all ``-inf`` input."""
    v = np.asarray(log_values, float)
    if v.size == 0:
        return -np.inf
    m = float(np.max(v))
    if not np.isfinite(m):
        return m
    return m + float(np.log(np.sum(np.exp(v - m))))


@functools.lru_cache(maxsize=8)
def _equal_log_weights(n: int) -> np.ndarray:
    """``np.full(n, -log n)``, read-only, shared by the equally weighted sets of that size."""
    lw = np.full(n, -np.log(max(n, 1)))
    lw.flags.writeable = False
    return lw


@dataclass(frozen=True)
class ParticleSet:
    """Particles ``positions (N, d)`` with unnormalised ``log_weights (N,)`` (immutable by use).

    The normalised log-weights and the weights are computed once, on first use, and kept (read-only
    arrays): a filter step asks for them several times (ESS, resampling, mean, the next predict).
    """

    positions: np.ndarray
    log_weights: np.ndarray = field(default=None)  # type: ignore[assignment]
    _normalized: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _weights: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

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

    @classmethod
    def from_arrays(
        cls,
        positions: np.ndarray,
        log_weights: np.ndarray,
        normalized: np.ndarray | None = None,
        weights: np.ndarray | None = None,
    ) -> ParticleSet:
        """A set from arrays already in shape (``positions`` float ``(N, d)``, ``log_weights``
        ``(N,)``), unchecked, with its normalised log-weights and weights when already known:
        the filter makes a few sets a step, and the checks of the constructor are its cost at
        small N."""
        ps = object.__new__(cls)
        for name, value in (
            ("positions", positions),
            ("log_weights", log_weights),
            ("_normalized", normalized),
            ("_weights", weights),
        ):
            if value is not None and name != "positions":
                value.flags.writeable = False
            object.__setattr__(ps, name, value)
        return ps

    @classmethod
    def normalized_as_given(
        cls, positions: np.ndarray, log_weights: np.ndarray, weights: np.ndarray | None = None
    ) -> ParticleSet:
        """A set whose ``log_weights`` were just normalised (and, if given, whose ``weights``
        are their exponentials): taken as they are, not normalised again (which would move some
        by a rounding, no more)."""
        ps = cls(positions, log_weights)
        w = None if weights is None else np.asarray(weights, float).reshape(ps.log_weights.shape)
        return cls.from_arrays(ps.positions, ps.log_weights, ps.log_weights, w)

    @classmethod
    def equally_weighted(cls, positions: np.ndarray) -> ParticleSet:
        """Weights ``1 / N``; normalising them changes no bit (``-log N - (-log N + log N)``
        is exactly ``-log N``), so the normalised log-weights are the log-weights."""
        pos = np.asarray(positions, float)
        if pos.ndim != 2:
            return cls.normalized_as_given(positions, cls(positions).log_weights)
        lw = _equal_log_weights(len(pos))
        return cls.from_arrays(pos, lw, lw)

    @property
    def n(self) -> int:
        return len(self.positions)

    @property
    def dim(self) -> int:
        return self.positions.shape[1]

    def normalized_log_weights(self) -> np.ndarray:
        """``normalize_log_weights(log_weights)`` (read-only, computed once)."""
        if self._normalized is None:
            lw = normalize_log_weights(self.log_weights)
            lw.flags.writeable = False
            object.__setattr__(self, "_normalized", lw)
        return self._normalized

    def weights(self) -> np.ndarray:
        """Normalised weights ``(N,)`` summing to 1 (read-only, computed once)."""
        if self._weights is None:
            w = np.exp(self.normalized_log_weights())
            w.flags.writeable = False
            object.__setattr__(self, "_weights", w)
        return self._weights

    def normalized(self) -> ParticleSet:
        """The same set with log-weights normalised (``logsumexp == 0``)."""
        return ParticleSet(self.positions, self.normalized_log_weights())

    def ess(self) -> float:
        """Effective sample size ``1 / sum(w^2)`` in [1, N]."""
        w = self.weights()
        return float(1.0 / np.add.reduce(w * w, axis=None))

    def mean(self) -> np.ndarray:
        """Weighted mean ``(d,)``."""
        return self.weights() @ self.positions

    def cov(self) -> np.ndarray:
        """Weighted covariance ``(d, d)`` (the maximum-likelihood form, normalised by sum w = 1)."""
        w = self.weights()
        c = self.positions - w @ self.positions
        return (c * w[:, None]).T @ c
