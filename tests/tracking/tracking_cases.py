"""Entropy test cases with a known answer: inputs in the estimator signature plus the truth."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.tracking.motion import RandomWalk
from companion.tracking.particles import ParticleSet
from companion.tracking.resampling import systematic


@dataclass
class Case:
    prev: ParticleSet
    predicted: ParticleSet
    loglik: np.ndarray
    motion: Any
    dt: float
    loglik_fn: Any
    truth: float

    def run(self, estimator: Any) -> float:
        return float(
            estimator(self.prev, self.predicted, self.loglik, self.motion, self.dt, self.loglik_fn)
        )


def gaussian_case(dim: int, n: int, seed: int) -> Case:
    """One old particle at 0, motion var 4, sensor var 1 at z = 0.5: posterior var 0.8 per axis."""
    rng = np.random.default_rng(seed)
    motion = RandomWalk(4.0, dim=dim)
    prev = ParticleSet(np.zeros((1, dim)))
    x = motion.sample(np.zeros((n, dim)), 1.0, rng)
    z = np.full(dim, 0.5)

    def fn(p: np.ndarray) -> np.ndarray:
        return -0.5 * np.sum((p - z) ** 2, axis=1) - 0.5 * dim * math.log(2 * math.pi)

    truth = 0.5 * dim * math.log(2 * math.pi * math.e * 0.8)
    return Case(prev, ParticleSet(x), fn(x), motion, 1.0, fn, truth)


def uniform_rect_case(seed: int, size: tuple[float, float] = (10.0, 20.0)) -> Case:
    """Likelihood = indicator of a w x h rectangle; old particles on a 0.25 m grid over the
    rectangle plus a 2 m margin, motion sd 0.5 m, so the prior mixture is flat over the rectangle
    (grid ripple ~exp(-2 pi^2 (0.5/0.25)^2) = 1e-34): p is uniform there, entropy log(w h)."""
    rng = np.random.default_rng(seed)
    w, h = size
    motion = RandomWalk(0.25, dim=2)
    gx, gy = np.meshgrid(np.arange(-2.0, w + 2.0001, 0.25), np.arange(-2.0, h + 2.0001, 0.25))
    prev = ParticleSet(np.stack([gx.ravel(), gy.ravel()], axis=1))
    x = motion.sample(prev.positions, 1.0, rng)

    def fn(p: np.ndarray) -> np.ndarray:
        inside = np.all((p >= 0.0) & (p <= [w, h]), axis=1)
        return np.where(inside, 0.0, -np.inf)

    return Case(prev, ParticleSet(x), fn(x), motion, 1.0, fn, math.log(w * h))


def two_mode_case(dim: int, n: int, seed: int) -> Case:
    """Two old particles 12 m apart (weights 0.3, 0.7), motion var 1, no information in z:
    p is a two-Gaussian mixture; the truth comes from fine quadrature."""
    rng = np.random.default_rng(seed)
    motion = RandomWalk(1.0, dim=dim)
    centres = np.zeros((2, dim))
    centres[1, 0] = 12.0
    prev = ParticleSet(centres, np.log([0.3, 0.7]))
    anc = systematic(prev.weights(), rng) if n == 2 else rng.choice(2, n, p=[0.3, 0.7])
    x = motion.sample(centres[anc], 1.0, rng)

    def fn(p: np.ndarray) -> np.ndarray:
        return np.zeros(len(p))

    # fine quadrature: the x-axis carries the mixture, other axes are an independent N(0, 1)
    t = np.linspace(-10.0, 22.0, 200_001)
    pdf = (0.3 * np.exp(-0.5 * t**2) + 0.7 * np.exp(-0.5 * (t - 12.0) ** 2)) / math.sqrt(
        2 * math.pi
    )
    integrand = np.where(pdf > 0, -pdf * np.log(np.where(pdf > 0, pdf, 1.0)), 0.0)
    h1 = float(np.trapezoid(integrand, t))
    truth = h1 + (dim - 1) * 0.5 * math.log(2 * math.pi * math.e)
    return Case(prev, ParticleSet(x), fn(x), motion, 1.0, fn, truth)


def spread_case(n: int, seed: int) -> Any:
    """Search: uniform prior over 120 m x 120 m, 10 no-detection steps of a 20 m footprint
    (P_miss 0.1) sweeping across, motion 5 m^2/s. Returns the filter and the entropy of (13) by
    brute-force quadrature (0.4 m grid over the area + 15 m, exact separable mixture)."""
    from companion.tracking.filter import ParticleFilter
    from companion.tracking.motion import isotropic_mixture_log_density_grid
    from companion.tracking.particles import normalize_log_weights
    from companion.tracking.sensors import FootprintSensor, LinearGaussian

    rng = np.random.default_rng(seed)
    pf = ParticleFilter.from_prior(
        RandomWalk(var_per_s=5.0, dim=2), rng.uniform(0.0, 120.0, (n, 2)), rng
    )
    for k in range(10):
        c = np.array([10.0 + 10.0 * k, 60.0])

        def inside(x: np.ndarray, c: np.ndarray = c) -> np.ndarray:
            return np.sum((x - c) ** 2, axis=1) <= 400.0

        pf.predict(1.0)
        pf.update(FootprintSensor(LinearGaussian(4.0), inside, 0.1), None)
    h = 0.4
    t = np.arange(-15.0, 135.0, h)
    means, clw, parent = pf.motion.components(pf.last_step.prev.positions, 1.0)
    clw = clw + normalize_log_weights(pf.last_step.prev.log_weights)[parent]
    prior = isotropic_mixture_log_density_grid([t, t], means, clw, 5.0).ravel()
    g0, g1 = np.meshgrid(t, t, indexing="ij")
    nodes = np.stack([g0.ravel(), g1.ravel()], axis=1)
    lf = pf.last_step.sensor.log_likelihood(None, nodes) + prior
    rel = np.maximum(lf - lf.max(), -700.0)
    f = np.exp(rel)
    truth = float(-np.sum(f * rel) / f.sum() + math.log(f.sum() * h * h))
    return pf, truth
