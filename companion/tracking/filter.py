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

from dataclasses import dataclass, field

import numpy as np

from companion.tracking.entropy import DEFAULT_ESTIMATOR, EntropyEstimator, get_estimator
from companion.tracking.motion import ComponentsMemo, MotionModel
from companion.tracking.particles import ParticleSet, normalize_log_weights
from companion.tracking.resampling import EssPolicy
from companion.tracking.sensors import Observation, SensorModel


@dataclass
class ParticleFilter:
    """SIR filter state: the current set plus what eq. (13) needs from the last step."""

    motion: MotionModel
    rng: np.random.Generator
    particles: ParticleSet
    policy: EssPolicy = field(default_factory=EssPolicy)
    prev: ParticleSet | None = None
    predicted: ParticleSet | None = None
    last_loglik: np.ndarray | None = None
    last_dt: float | None = None
    last_sensor: SensorModel | None = None
    last_z: Observation = None
    last_rejected: bool = False
    resample_count: int = 0
    recoveries: dict[str, int] = field(
        default_factory=lambda: {"nan_likelihood": 0, "all_weights_zero": 0, "nan_position": 0}
    )
    _memo: tuple = field(default=(None, None), init=False, repr=False, compare=False)

    def _motion(self) -> MotionModel:
        """``motion`` with its components remembered: predict computes them for the particles and
        the entropy asks for the same ones again (when the step did not resample)."""
        if self._memo[0] is not self.motion:
            self._memo = (self.motion, ComponentsMemo.wrap(self.motion))
        return self._memo[1]

    @classmethod
    def from_prior(
        cls,
        motion: MotionModel,
        rng: np.random.Generator,
        positions: np.ndarray,
        policy: EssPolicy | None = None,
    ) -> ParticleFilter:
        """A filter whose initial set is ``positions`` with equal weights."""
        return cls(motion, rng, ParticleSet(positions), policy or EssPolicy())

    def predict(self, dt: float) -> ParticleSet:
        """Resample if the policy says so, then move every particle by ``motion.sample``."""
        self.prev = self.particles
        current, resampled = self.policy.apply(self.particles, self.rng)
        self.resample_count += int(resampled)
        moved = self._motion().sample(current.positions, dt, self.rng)
        bad = ~np.all(np.isfinite(moved), axis=1)
        if np.any(bad):
            moved[bad] = current.positions[bad]
            self.recoveries["nan_position"] += 1
        self.particles = ParticleSet(moved, normalize_log_weights(current.log_weights))
        self.predicted = self.particles
        self.last_dt = float(dt)
        self.last_loglik = None
        self.last_rejected = False
        return self.particles

    def update(self, sensor: SensorModel, z: Observation) -> ParticleSet:
        """Weight by ``p(z | x)``; ``z=None`` is the empty observation (recovery rules above)."""
        ll = np.asarray(sensor.log_likelihood(z, self.particles.positions), float)
        bad = np.isnan(ll) | (ll == np.inf)
        if np.any(bad):
            ll = np.where(bad, -np.inf, ll)
            self.recoveries["nan_likelihood"] += 1
        new = self.particles.log_weights + ll
        self.last_rejected = not np.any(np.isfinite(new))
        if self.last_rejected:
            self.recoveries["all_weights_zero"] += 1
            ll = np.zeros_like(ll)
            new = self.particles.log_weights.copy()
        self.particles = ParticleSet(self.particles.positions, normalize_log_weights(new))
        self.last_loglik = ll
        self.last_sensor = sensor
        self.last_z = z
        return self.particles

    def entropy(self, estimator: str | EntropyEstimator = DEFAULT_ESTIMATOR) -> float:
        """Entropy (nats) of eq. (13) for the last predict + update (NaN before the first one)."""
        if self.prev is None or self.predicted is None or self.last_dt is None:
            return float("nan")
        est = get_estimator(estimator) if isinstance(estimator, str) else estimator
        ll = self.last_loglik
        sensor, z = self.last_sensor, self.last_z
        if ll is None or sensor is None or self.last_rejected:
            # predicted only, or the observation was rejected: no information from z
            ll = np.zeros(self.predicted.n)

            def fn(x: np.ndarray) -> np.ndarray:
                return np.zeros(len(x))
        else:

            def fn(x: np.ndarray) -> np.ndarray:
                return sensor.log_likelihood(z, x)

        return float(est(self.prev, self.predicted, ll, self._motion(), self.last_dt, fn))

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Weighted mean ``(d,)`` and covariance ``(d, d)``; always finite."""
        return self.particles.mean(), self.particles.cov()
