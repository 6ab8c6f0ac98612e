"""Sensor models: ``log p(z | x)`` at particle positions and draws of ``z`` from eq. (11)-(12).

An observation is an array, or ``None``: the empty observation "looked, saw nothing". A sensor
with a field of view (eq. 18) never sees a target outside its footprint and misses one inside with
probability ``P_miss``; ``FootprintSensor`` adds that to any detection model, so the camera's
bearing model (a later issue) slots in as another ``base`` with the same two methods.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

Observation = np.ndarray | None


@runtime_checkable
class SensorModel(Protocol):
    """``log_likelihood(z, positions (N, d)) -> (N,)``; ``sample(positions, weights, rng) -> z``."""

    def log_likelihood(self, z: Observation, positions: np.ndarray) -> np.ndarray: ...

    def sample(
        self, positions: np.ndarray, weights: np.ndarray, rng: np.random.Generator
    ) -> Observation: ...


def _pick(weights: np.ndarray, rng: np.random.Generator) -> int:
    """One index drawn with probability ``weights / sum(weights)``."""
    c = np.cumsum(np.asarray(weights, float))
    return int(min(np.searchsorted(c, rng.random() * c[-1], side="right"), len(c) - 1))


class LinearGaussian:
    """``z = x + v``, ``v ~ N(0, var I)``: always detects (``p(z = None | x) = 0``)."""

    def __init__(self, var: float, *, dim: int = 2) -> None:
        if not (var > 0.0 and math.isfinite(var)):
            raise ValueError(f"sensor variance must be > 0, got {var}")
        self.var = float(var)
        self.dim = int(dim)
        self._log_norm = 0.5 * self.dim * math.log(2.0 * math.pi * self.var)

    def log_likelihood(self, z: Observation, positions: np.ndarray) -> np.ndarray:
        x = np.asarray(positions, float).reshape(-1, self.dim)
        if z is None:
            return np.full(len(x), -np.inf)
        sq = x - np.asarray(z, float).reshape(1, self.dim)
        sq *= sq
        # the row sum written out in 2-D: the same additions as np.sum(axis=1), without its cost
        d2 = sq[:, 0] + sq[:, 1] if self.dim == 2 else np.add.reduce(sq, axis=1)
        d2 *= -0.5
        d2 /= self.var
        d2 -= self._log_norm
        return d2

    def draw(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One measurement of a target at ``x (d,)``."""
        return np.asarray(x, float).reshape(self.dim) + math.sqrt(self.var) * rng.standard_normal(
            self.dim
        )

    def sample(
        self, positions: np.ndarray, weights: np.ndarray, rng: np.random.Generator
    ) -> Observation:
        """A draw from the predictive observation density (12): a particle, then its measurement."""
        x = np.asarray(positions, float).reshape(-1, self.dim)
        return self.draw(x[_pick(weights, rng)], rng)


class FootprintSensor:
    """Eq. (18) around any detection model ``base`` (with ``log_likelihood`` and ``draw``).

    ``contains(positions (N, d)) -> bool (N,)`` is the footprint. Inside: ``p(None | x) = P_miss``
    and ``p(z | x) = (1 - P_miss) p_base(z | x)``; outside: ``p(None | x) = 1``, ``p(z | x) = 0``.
    """

    def __init__(
        self, base: Any, contains: Callable[[np.ndarray], np.ndarray], p_miss: float
    ) -> None:
        if not 0.0 <= p_miss <= 1.0:
            raise ValueError(f"p_miss must be in [0, 1], got {p_miss}")
        self.base = base
        self.contains = contains
        self.p_miss = float(p_miss)
        self.dim = base.dim

    def log_likelihood(self, z: Observation, positions: np.ndarray) -> np.ndarray:
        x = np.asarray(positions, float).reshape(-1, self.dim)
        inside = np.asarray(self.contains(x), bool)
        with np.errstate(divide="ignore"):
            if z is None:
                return np.where(inside, math.log(self.p_miss) if self.p_miss > 0 else -np.inf, 0.0)
            hit = math.log1p(-self.p_miss) if self.p_miss < 1 else -np.inf
        out = np.full(len(x), -np.inf)
        if np.any(inside):
            out[inside] = hit + self.base.log_likelihood(z, x[inside])
        return out

    def sample(
        self, positions: np.ndarray, weights: np.ndarray, rng: np.random.Generator
    ) -> Observation:
        """A draw from eq. (11): a particle; outside the footprint, or missed, gives ``None``."""
        x = np.asarray(positions, float).reshape(-1, self.dim)
        xi = x[_pick(weights, rng)]
        detected = bool(np.asarray(self.contains(xi[None, :]), bool)[0])
        if not detected or rng.random() < self.p_miss:
            return None
        return self.base.draw(xi, rng)
