"""The filter's fast paths against their references: the same draws, the same bits.

Each fast path keeps the random stream of the general code it replaces, so a seeded run gives
byte-identical results (the lockstep experiments' published figures depend on it).
"""

import math

import numpy as np
import pytest

from companion.tracking import resampling
from companion.tracking.filter import ParticleFilter
from companion.tracking.motion import RandomWalk, RoadMotion, skip_uniforms
from companion.tracking.particles import (
    ParticleSet,
    normalize_log_weights,
    normalized_with_weights,
)
from companion.tracking.resampling import EssPolicy, systematic, systematic_reference
from companion.tracking.sensors import LinearGaussian
from infotrack.roads import Road, RoadNetwork

BIT_GENERATORS = [np.random.PCG64, np.random.PCG64DXSM, np.random.MT19937, np.random.SFC64]


def _reference_normalize(lw: np.ndarray) -> np.ndarray:
    """The normalisation as first written (np.max, np.sum): the fast one must give its bits."""
    m = np.max(lw)
    if not np.isfinite(m):
        return np.full(lw.shape, -np.log(lw.size))
    return lw - (m + np.log(np.sum(np.exp(lw - m))))


@pytest.mark.parametrize("bitgen", BIT_GENERATORS)
def test_skipping_uniforms_moves_the_generator_as_drawing_them(bitgen):
    a, b = np.random.Generator(bitgen(3)), np.random.Generator(bitgen(3))
    a.standard_normal(5)  # a generator part-way through its stream
    b.standard_normal(5)
    a.random(777)
    skip_uniforms(b, 777)
    np.testing.assert_array_equal(a.standard_normal(50), b.standard_normal(50))
    np.testing.assert_array_equal(a.random(9), b.random(9))


@pytest.mark.parametrize("bitgen", BIT_GENERATORS)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_random_walk_fast_sample_is_the_general_sampler_bit_for_bit(bitgen, dim):
    motion = RandomWalk(var_per_s=2.5, dim=dim)
    x = np.random.default_rng(1).normal(0.0, 30.0, (1001, dim))
    a, b = np.random.Generator(bitgen(8)), np.random.Generator(bitgen(8))
    fast = motion.sample(x, 0.7, a)
    ref = motion.sample_reference(x, 0.7, b)
    np.testing.assert_array_equal(fast, ref)
    np.testing.assert_array_equal(a.random(4), b.random(4))  # the stream left where it was


@pytest.mark.parametrize("direction", ["forward", "backward", "both"])
def test_road_motion_sample_is_the_general_sampler_bit_for_bit(direction):
    road = RoadNetwork([Road(np.array([[-200.0, -150.0], [0.0, 0.0], [180.0, 90.0]]), direction)])
    motion = RoadMotion(road, 15.0, 5.0)
    rng = np.random.default_rng(2)
    x = np.vstack([rng.normal(0.0, 5.0, (400, 2)), rng.uniform(-300, 300, (400, 2))])
    a, b = np.random.default_rng(6), np.random.default_rng(6)
    np.testing.assert_array_equal(motion.sample(x, 1.0, a), motion.sample_reference(x, 1.0, b))
    np.testing.assert_array_equal(a.random(4), b.random(4))


def test_a_walk_with_its_own_means_samples_around_them():
    class Drifting(RandomWalk):
        def components(self, x_old, dt):
            x, lw, parent = super().components(x_old, dt)
            return x + np.array([10.0, 0.0]) * dt, lw, parent

    motion = Drifting(var_per_s=1.0)
    x = np.zeros((20000, 2))
    got = motion.sample(x, 2.0, np.random.default_rng(4))
    np.testing.assert_array_equal(got, motion.sample_reference(x, 2.0, np.random.default_rng(4)))
    assert np.allclose(got.mean(axis=0), [20.0, 0.0], atol=0.1)
    assert np.allclose(got.std(axis=0), math.sqrt(2.0), rtol=0.03)


def _weight_cases():
    rng = np.random.default_rng(11)
    for n in (1, 2, 3, 17, 500, 4099):
        yield np.exp(3.0 * rng.standard_normal(n))
        yield np.ones(n)
        sparse = np.zeros(n)
        sparse[rng.integers(0, n, max(1, n // 7))] = rng.random(max(1, n // 7)) + 1e-12
        yield sparse
        yield np.exp(-700.0 * rng.random(n))  # spanning the float range
        yield rng.integers(0, 4, n).astype(float) + np.eye(1, n).ravel()  # ties, exact steps


@pytest.mark.parametrize("k", range(30))
def test_systematic_without_the_search_picks_the_same_particles(k, monkeypatch):
    monkeypatch.setattr(resampling, "SEARCH_BELOW", 0)  # the search-free path at every size
    rng = np.random.default_rng(k)
    for w in _weight_cases():
        w = w / w.sum()
        seed = int(rng.integers(1 << 30))
        a = systematic(w, np.random.default_rng(seed))
        b = systematic_reference(w, np.random.default_rng(seed))
        np.testing.assert_array_equal(a, b)


def test_systematic_on_weights_it_cannot_order_falls_back_to_the_search(monkeypatch):
    monkeypatch.setattr(resampling, "SEARCH_BELOW", 0)
    for w in (np.zeros(8), np.array([0.5, np.inf, 0.5])):
        with np.errstate(invalid="ignore"):
            a = systematic(w, np.random.default_rng(1))
            b = systematic_reference(w, np.random.default_rng(1))
        np.testing.assert_array_equal(a, b)


def test_normalisation_and_the_cached_weights_keep_their_bits():
    rng = np.random.default_rng(5)
    for lw in (rng.normal(0.0, 30.0, 999), np.array([-np.inf, 0.0, -3.0]), np.full(4, -np.inf)):
        np.testing.assert_array_equal(normalize_log_weights(lw), _reference_normalize(lw))
        ps = ParticleSet(np.zeros((len(lw), 2)), lw)
        w = ps.weights()
        np.testing.assert_array_equal(w, np.exp(_reference_normalize(lw)))
        assert ps.weights() is w and not w.flags.writeable  # computed once, never changed
        assert ps.ess() == float(1.0 / np.sum(w * w))
    for n in (1, 3, 500, 65537):  # equal weights are their own normalisation, exactly
        eq = ParticleSet.equally_weighted(np.zeros((n, 2)))
        np.testing.assert_array_equal(
            eq.normalized_log_weights(), _reference_normalize(eq.log_weights)
        )
        np.testing.assert_array_equal(eq.log_weights, np.full(n, -np.log(n)))


def test_the_direct_position_likelihood_keeps_its_bits():
    x = np.random.default_rng(3).normal(0.0, 40.0, (2001, 2))
    z = np.array([3.0, -7.5])
    sensor = LinearGaussian(4.0)
    ref = -0.5 * np.sum((x - z) ** 2, axis=1) / 4.0 - 0.5 * 2 * math.log(2.0 * math.pi * 4.0)
    np.testing.assert_array_equal(sensor.log_likelihood(z, x), ref)
    s3 = LinearGaussian(2.0, dim=3)
    x3 = np.random.default_rng(4).normal(0.0, 5.0, (50, 3))
    ref3 = -0.5 * np.sum((x3 - 1.0) ** 2, axis=1) / 2.0 - 1.5 * math.log(2.0 * math.pi * 2.0)
    np.testing.assert_array_equal(s3.log_likelihood(np.ones(3), x3), ref3)


def test_the_filter_steps_as_the_reference_algorithm_bit_for_bit():
    """predict (ESS test, systematic resampling, the general sampler, normalising) and update,
    written out with the reference pieces, against the filter's fast paths with reference
    arithmetic: same numbers; with one normalisation per step (the default): the same draws
    and resampling, weights apart by roundings."""
    n, q, r = 3000, 1.0, 4.0  # above SEARCH_BELOW: the search-free resampling
    truth = np.random.default_rng(0)
    prior = truth.normal(0.0, 10.0, (n, 2))
    zs = np.cumsum(truth.normal(0.0, 1.0, (60, 2)), axis=0) + truth.normal(0.0, 2.0, (60, 2))
    motion, sensor = RandomWalk(var_per_s=q), LinearGaussian(r)
    pf = ParticleFilter.from_prior(
        motion, prior, np.random.default_rng(7), EssPolicy(0.5), reference_arithmetic=True
    )
    fast = ParticleFilter.from_prior(motion, prior, np.random.default_rng(7), EssPolicy(0.5))
    rng = np.random.default_rng(7)
    x, lw = prior.copy(), np.full(n, -np.log(n))
    for z in zs:
        pf.predict(1.0)
        pf.update(sensor, z)
        mean = pf.mean()
        fast.predict(1.0)
        fast.update(sensor, z)
        # one normalisation per step: the same particles, weights and mean up to roundings
        np.testing.assert_array_equal(fast.particles.positions, pf.particles.positions)
        np.testing.assert_allclose(fast.particles.log_weights, pf.particles.log_weights, rtol=1e-13)
        np.testing.assert_allclose(fast.mean(), mean, rtol=1e-13, atol=1e-12)
        w = np.exp(_reference_normalize(lw))
        if 1.0 / np.sum(w * w) < 0.5 * n * (1.0 + 1e-9):
            x, lw = x[systematic_reference(w, rng)], np.full(n, -np.log(n))
        x = motion.sample_reference(x, 1.0, rng)
        lw = _reference_normalize(lw)
        lw = _reference_normalize(lw + sensor.log_likelihood(z, x))
        np.testing.assert_array_equal(pf.particles.positions, x)
        np.testing.assert_array_equal(pf.particles.log_weights, lw)
        np.testing.assert_array_equal(mean, np.exp(_reference_normalize(lw)) @ x)
    assert 5 < pf.resample_count < len(zs) and fast.resample_count == pf.resample_count


def test_one_normalisation_gives_the_log_weights_and_their_exponentials_together():
    rng = np.random.default_rng(9)
    for lw in (rng.normal(0.0, 40.0, 5000), np.array([-np.inf, 2.0, 1.0]), np.full(3, -np.inf)):
        got_lw, got_w = normalized_with_weights(lw)
        np.testing.assert_array_equal(got_lw, normalize_log_weights(lw))
        # apart by the rounding of a log-weight (its ulp, relative in exp): 1e-12 at |lw| ~ 200
        np.testing.assert_allclose(got_w, np.exp(got_lw), rtol=1e-12, atol=1e-300)
        assert abs(got_w.sum() - 1.0) < 1e-12
