"""Resampling schemes: plain functions from normalised weights ``(N,)`` to ancestor indices.

All four are unbiased: the expected number of offspring of particle ``i`` is ``N w_i``. Systematic
has the lowest variance for its cost and is the default. ``EssPolicy`` decides when.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.tracking.particles import ParticleSet


def _inverse_cdf(weights: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Indices ``i`` with ``cumsum(w)[i-1] <= u < cumsum(w)[i]`` for sorted ``u`` in [0, 1)."""
    c = np.cumsum(weights)
    c /= c[-1]
    return np.minimum(np.searchsorted(c, u, side="right"), len(weights) - 1)


def _inverse_cdf_evenly_spaced(weights: np.ndarray, offset: float) -> np.ndarray:
    """``_inverse_cdf(weights, u)`` for ``u_k = (k + offset) / N`` without its binary search.

    Particle ``i`` is picked for the ``u_k < c_i`` not below ``c_{i-1}``, so the index of draw
    ``k`` is the number of ``i`` whose count ``M_i = #{k : u_k < c_i}`` is <= k. ``M_i`` is about
    ``ceil(N c_i - offset)``; the guess is corrected against the very ``u_k`` (each
    ``u_{M-1} < c_i <= u_M``), so the indices are exactly the search's (the reference: tested).
    Weights the search would not take (all zero, non-finite) go to the search itself. Arrays are
    reused where they can be: a fresh large array costs page faults."""
    n = len(weights)
    padded = np.empty(n + 2)  # padded[j] = u_{j-1}, with -inf before and +inf after
    u = padded[1:-1]
    np.add(np.arange(n), offset, out=u)
    u /= n
    padded[0], padded[-1] = -np.inf, np.inf
    c = np.cumsum(weights)
    c /= c[-1]
    if not c[-1] == 1.0:
        return _inverse_cdf(weights, u)
    near = np.multiply(c, n)
    near -= offset
    np.ceil(near, out=near)
    np.clip(near, 0, n, out=near)
    m = near.astype(np.intp)
    wrong = np.empty(n, bool)
    for _ in range(4):  # rounding moves the guess by one at most; more means unsorted weights
        np.take(padded, m, out=near)  # u_{M-1}
        np.greater_equal(near, c, out=wrong)
        too_many = bool(wrong.any())
        if too_many:
            m -= wrong
        np.take(padded[1:], m, out=near)  # u_M
        np.less(near, c, out=wrong)
        too_few = bool(wrong.any())
        if too_few:
            m += wrong
        if not (too_many or too_few):
            m[-1] = n  # draws at or past the last c go to the last particle (the search's clip)
            counts = np.bincount(m[:-1], minlength=n + 1)
            return np.cumsum(counts, out=counts)[:n]
    return _inverse_cdf(weights, u)


SEARCH_BELOW = 2048  # fewer particles: the binary search is the cheaper inverse CDF


def systematic(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniform offset, N evenly spaced points: ``u_k = (k + U) / N``."""
    n = len(weights)
    offset = rng.random()
    if n < SEARCH_BELOW:
        return _inverse_cdf(np.asarray(weights, float), (np.arange(n) + offset) / n)
    return _inverse_cdf_evenly_spaced(np.asarray(weights, float), offset)


def systematic_reference(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``systematic`` by binary search of the cumulative weights (its reference)."""
    n = len(weights)
    return _inverse_cdf(np.asarray(weights, float), (np.arange(n) + rng.random()) / n)


def stratified(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniform per stratum: ``u_k = (k + U_k) / N``."""
    n = len(weights)
    return _inverse_cdf(np.asarray(weights, float), (np.arange(n) + rng.random(n)) / n)


def multinomial(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """N independent draws from the categorical distribution (sorted uniforms)."""
    n = len(weights)
    return _inverse_cdf(np.asarray(weights, float), np.sort(rng.random(n)))


def residual(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``floor(N w_i)`` deterministic copies, the rest drawn multinomially from the residuals."""
    w = np.asarray(weights, float)
    w = w / w.sum()
    n = len(w)
    counts = np.floor(n * w).astype(int)
    idx = np.repeat(np.arange(n), counts)
    rest = n - len(idx)
    if rest > 0:
        resid = n * w - counts
        u = np.sort(rng.random(rest))
        idx = np.concatenate([idx, _inverse_cdf(resid, u)])
    return idx


SCHEMES: dict[str, Callable[[np.ndarray, np.random.Generator], np.ndarray]] = {
    "systematic": systematic,
    "stratified": stratified,
    "residual": residual,
    "multinomial": multinomial,
}


def resample(ps: ParticleSet, rng: np.random.Generator, scheme: str = "systematic") -> ParticleSet:
    """A new equally weighted set drawn from ``ps`` with the named scheme."""
    try:
        fn = SCHEMES[scheme]
    except KeyError:
        raise ValueError(
            f"unknown resampling scheme {scheme!r} (known: {', '.join(SCHEMES)})"
        ) from None
    idx = fn(ps.weights(), rng)
    return ParticleSet.equally_weighted(np.take(ps.positions, idx, axis=0))  # rows: faster than []


ESS_ROUNDING = 1e-9  # relative rounding allowed in ESS = 1 / sum(w^2) (N up to 10^6 terms)


@dataclass(frozen=True)
class EssPolicy:
    """Resample when ``ESS < threshold * N`` (threshold 1 = every step, 0 = never)."""

    threshold: float = 0.5
    scheme: str = "systematic"

    def __post_init__(self) -> None:
        if not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"ESS threshold must be in [0, 1], got {self.threshold}")
        if self.scheme not in SCHEMES:
            raise ValueError(f"unknown resampling scheme {self.scheme!r}")

    def should_resample(self, ps: ParticleSet) -> bool:
        """``ESS < threshold * N``, up to the rounding of ESS (equal weights give N only to a few
        ulps, so threshold 1 resamples every step; ESS >= 1, so threshold 0 never does)."""
        return ps.ess() < self.threshold * ps.n * (1.0 + ESS_ROUNDING)

    def apply(self, ps: ParticleSet, rng: np.random.Generator) -> tuple[ParticleSet, bool]:
        """``(set, resampled?)``: the set resampled if the policy says so, else unchanged."""
        if self.should_resample(ps):
            return resample(ps, rng, self.scheme), True
        return ps, False
