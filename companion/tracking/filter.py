"""Sequential importance resampling particle filter with log-domain weights.

``predict(dt)`` resamples first when the policy asks (so that after ``update`` the weighted
posterior stays index-aligned with its predicted particles, which the entropy estimators need), then
moves the particles with the motion model; ``update(sensor, z)`` adds ``log p(z | x)`` to the
log-weights.

Recovery (never a crash, never a NaN estimate), counted in ``recoveries``:
- a NaN or +inf log-likelihood entry is treated as impossible (``-inf``) for that particle
  (``recoveries["nan_likelihood"]`` counts updates where it happened);
- if every posterior weight vanishes (all ``-inf``: the observation is impossible under every
  particle) the observation is rejected and the predicted weights are kept
  (``recoveries["all_weights_zero"]``);
- a NaN position after prediction (a broken motion model) is replaced by its pre-move position
  (``recoveries["nan_position"]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.tracking.entropy import DEFAULT_ESTIMATOR, EntropyEstimator, get_estimator
from companion.tracking.motion import ComponentsMemo, MotionModel
from companion.tracking.particles import (
    ParticleSet,
    normalize_log_weights,
    normalized_with_weights,
)
from companion.tracking.resampling import EssPolicy
from companion.tracking.sensors import Observation, SensorModel


@dataclass(frozen=True)
class FilterStep:
    """What eq. (13) needs from the last predict + update: the set before the move (``prev``),
    the moved set (``predicted``), the step length, and the observation with its per-particle
    log-likelihood (``loglik`` None after a predict alone; ``rejected`` when it was impossible)."""

    prev: ParticleSet
    predicted: ParticleSet
    dt: float
    loglik: np.ndarray | None = None
    sensor: SensorModel | None = None
    z: Observation = None
    rejected: bool = False


class ParticleFilter:
    """SIR filter: ``predict(dt)``, ``update(sensor, z)``, ``entropy()``, ``mean()``.

    Public state: ``motion``, ``rng``, ``policy``, the current ``particles``, ``resample_count``
    and ``recoveries``; ``last_step`` is the read-only record of the last step.

    The weights are normalised once per step, in ``update``; the mean, the ESS test and the next
    predict use them as they are. ``reference_arithmetic=True`` normalises them again wherever
    they are used, as the filter was first written: the same draws either way, the weights apart
    by a rounding at most, but a seeded run is then bit for bit the reference's (the lockstep
    experiments use it, so their published figures stay reproducible).
    """

    def __init__(
        self,
        motion: MotionModel,
        particles: ParticleSet,
        rng: np.random.Generator,
        policy: EssPolicy | None = None,
        *,
        reference_arithmetic: bool = False,
    ) -> None:
        self.motion = motion
        self.reference_arithmetic = bool(reference_arithmetic)
        self.particles = particles
        self.rng = rng
        self.policy = policy or EssPolicy()
        self.resample_count = 0
        self.recoveries = {"nan_likelihood": 0, "all_weights_zero": 0, "nan_position": 0}
        self._step: FilterStep | None = None
        self._memo: tuple = (None, None)

    @classmethod
    def from_prior(
        cls,
        motion: MotionModel,
        positions: np.ndarray,
        rng: np.random.Generator,
        policy: EssPolicy | None = None,
        *,
        reference_arithmetic: bool = False,
    ) -> ParticleFilter:
        """A filter whose initial set is ``positions`` ``(N, d)`` with equal weights."""
        return cls(
            motion, ParticleSet(positions), rng, policy, reference_arithmetic=reference_arithmetic
        )

    @property
    def last_step(self) -> FilterStep | None:
        """The last predict (+ update); None before the first predict or after ``reseed``."""
        return self._step

    def _motion(self) -> MotionModel:
        """``motion`` with its components remembered: predict computes them for the particles and
        the entropy asks for the same ones again (when the step did not resample)."""
        if self._memo[0] is not self.motion:
            self._memo = (self.motion, ComponentsMemo.wrap(self.motion))
        return self._memo[1]

    def reseed(self, particles: ParticleSet) -> None:
        """Replace the current set (a recovery); the entropy of the next step starts from it."""
        self.particles = particles
        self._step = None

    def predict(self, dt: float) -> ParticleSet:
        """Resample if the policy says so, then move every particle by ``motion.sample``."""
        prev = self.particles
        current, resampled = self.policy.apply(self.particles, self.rng)
        self.resample_count += int(resampled)
        moved = self._motion().sample(current.positions, dt, self.rng)
        if not np.isfinite(np.add.reduce(moved, axis=None)):  # a NaN or inf makes the sum so
            bad = ~np.all(np.isfinite(moved), axis=1)
            if np.any(bad):
                moved[bad] = current.positions[bad]
                self.recoveries["nan_position"] += 1
        # no normalisation here: update's (or, with reference arithmetic, the ESS test's) serves
        self.particles = ParticleSet(moved, current.normalized_log_weights())
        self._step = FilterStep(prev, self.particles, float(dt))
        return self.particles

    def update(self, sensor: SensorModel, z: Observation) -> ParticleSet:
        """Weight by ``p(z | x)``; ``z=None`` is the empty observation (recovery rules above)."""
        positions = self.particles.positions
        ll = np.asarray(sensor.log_likelihood(z, positions), float).reshape(-1)
        if len(ll) != len(positions):
            raise ValueError(f"log-likelihood must be ({len(positions)},), got {len(ll)} values")
        if not np.add.reduce(ll, axis=None) < np.inf:  # a NaN or +inf entry makes it NaN or +inf
            bad = np.isnan(ll) | (ll == np.inf)
            if np.any(bad):
                ll = np.where(bad, -np.inf, ll)
                self.recoveries["nan_likelihood"] += 1
        new = self.particles.log_weights + ll
        rejected = not np.isfinite(new).any()
        if rejected:
            self.recoveries["all_weights_zero"] += 1
            ll = np.zeros_like(ll)
            new = self.particles.log_weights.copy()
        if self.reference_arithmetic:
            self.particles = ParticleSet.from_arrays(positions, normalize_log_weights(new))
        else:  # the step's one normalisation, its exponentials the weights
            lw, w = normalized_with_weights(new)
            self.particles = ParticleSet.from_arrays(positions, lw, lw, w)
        if self._step is not None:
            self._step = FilterStep(
                self._step.prev, self._step.predicted, self._step.dt, ll, sensor, z, rejected
            )
        return self.particles

    def entropy(self, estimator: str | EntropyEstimator = DEFAULT_ESTIMATOR) -> float:
        """Entropy (nats) of eq. (13) for the last predict + update (NaN before the first one)."""
        step = self._step
        if step is None:
            return float("nan")
        est = get_estimator(estimator) if isinstance(estimator, str) else estimator
        ll, sensor, z = step.loglik, step.sensor, step.z
        if ll is None or sensor is None or step.rejected:
            # predicted only, or the observation was rejected: no information from z
            ll = np.zeros(step.predicted.n)

            def fn(x: np.ndarray) -> np.ndarray:
                return np.zeros(len(x))
        else:

            def fn(x: np.ndarray) -> np.ndarray:
                return sensor.log_likelihood(z, x)

        return float(est(step.prev, step.predicted, ll, self._motion(), step.dt, fn))

    def mean(self) -> np.ndarray:
        """Weighted mean ``(d,)`` of the current set; always finite."""
        return self.particles.mean()

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Weighted mean ``(d,)`` and covariance ``(d, d)``; always finite."""
        return self.particles.mean(), self.particles.cov()
