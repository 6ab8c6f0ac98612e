"""Particle sets, resamplers, motion models (density vs sampler), sensors, the filter's recovery."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from companion.tracking.filter import ParticleFilter
from companion.tracking.motion import RandomWalk, RoadMotion
from companion.tracking.particles import ParticleSet
from companion.tracking.resampling import SCHEMES, EssPolicy, resample
from companion.tracking.sensors import FootprintSensor, LinearGaussian
from infotrack.roads import Road, RoadNetwork

# --------------------------------------------------------------------------- particle set


def test_particle_set_moments_and_ess() -> None:
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 4.0]])
    ps = ParticleSet(pos, np.log([1.0, 1.0, 2.0]) + 1000.0)  # unnormalised, huge offset
    assert np.allclose(ps.weights(), [0.25, 0.25, 0.5])
    assert ps.ess() == pytest.approx(1.0 / (0.0625 + 0.0625 + 0.25))
    assert np.allclose(ps.mean(), [0.5, 2.0])
    c = pos - ps.mean()
    assert np.allclose(ps.cov(), (c * ps.weights()[:, None]).T @ c)
    assert ps.n == 3 and ps.dim == 2
    assert np.isclose(np.sum(np.exp(ps.normalized().log_weights)), 1.0)


# --------------------------------------------------------------------------- resampling


@pytest.mark.parametrize("scheme", list(SCHEMES))
def test_resampler_is_unbiased(scheme: str) -> None:
    """Mean offspring count = N w_i, within 5 standard errors over 4000 repetitions."""
    w = np.array([0.31, 0.005, 0.2, 0.0, 0.125, 0.06, 0.3])
    w = w / w.sum()
    n, reps = len(w), 4000
    rng = np.random.default_rng(3)
    counts = np.array([np.bincount(SCHEMES[scheme](w, rng), minlength=n) for _ in range(reps)])
    mean = counts.mean(axis=0)
    se = counts.std(axis=0, ddof=1) / math.sqrt(reps) + 1e-12
    assert np.all(np.abs(mean - n * w) <= 5 * se + 1e-9), (mean, n * w)
    assert np.all(counts[:, 3] == 0)  # zero weight never survives


@pytest.mark.parametrize("scheme", ["systematic", "residual"])
def test_low_variance_schemes_keep_floor_of_n_w(scheme: str) -> None:
    rng = np.random.default_rng(0)
    w = rng.dirichlet(np.ones(50))
    for _ in range(50):
        c = np.bincount(SCHEMES[scheme](w, rng), minlength=50)
        assert np.all(c >= np.floor(50 * w) - (1 if scheme == "systematic" else 0))


def test_ess_policy() -> None:
    rng = np.random.default_rng(0)
    even = ParticleSet(np.zeros((10, 1)))
    skew = ParticleSet(np.arange(10.0)[:, None], np.log(np.r_[100.0, np.ones(9)]))
    pol = EssPolicy(0.5)
    assert pol.apply(even, rng)[1] is False
    out, did = pol.apply(skew, rng)
    assert did and out.ess() == pytest.approx(10.0)
    assert resample(skew, rng, "stratified").n == 10
    with pytest.raises(ValueError):
        EssPolicy(1.5)


@pytest.mark.parametrize("n", [3, 10, 500, 5000, 50000])
def test_ess_policy_ends_resample_every_step_or_never_whatever_the_rounding(n) -> None:
    rng = np.random.default_rng(n)
    even = ParticleSet(np.zeros((n, 1)), np.full(n, -math.log(n)))  # ESS = n to rounding
    skew = ParticleSet(np.zeros((n, 1)), np.log(np.r_[1e6, np.ones(n - 1)]))  # ESS near 1
    noisy = ParticleSet(np.zeros((n, 1)), rng.normal(0.0, 1e-12, n))  # nearly even
    for ps in (even, skew, noisy):
        assert EssPolicy(1.0).should_resample(ps)
        assert not EssPolicy(0.0).should_resample(ps)


def test_filter_api_mean_last_step_and_reseed() -> None:
    rng = np.random.default_rng(4)
    pf = ParticleFilter.from_prior(RandomWalk(1.0), rng.normal(0, 1, (200, 2)), rng)
    assert pf.last_step is None and math.isnan(pf.entropy())
    before = pf.particles
    pf.predict(1.0)
    step = pf.last_step
    assert step.prev is before and step.predicted is pf.particles and step.loglik is None
    sensor = LinearGaussian(1.0)
    pf.update(sensor, np.array([0.5, 0.0]))
    step = pf.last_step
    assert step.sensor is sensor and step.loglik.shape == (200,) and not step.rejected
    assert np.array_equal(pf.mean(), pf.estimate()[0])
    assert np.isfinite(pf.entropy())
    pf.reseed(ParticleSet(np.zeros((200, 2))))
    assert pf.last_step is None and math.isnan(pf.entropy())
    pf.predict(1.0)
    assert np.isfinite(pf.entropy()) and np.all(pf.last_step.prev.positions == 0.0)


# --------------------------------------------------------------------------- motion models


def _network() -> RoadNetwork:
    return RoadNetwork(
        [
            Road(np.array([[0.0, 0.0], [200.0, 0.0]]), direction="both"),
            Road(np.array([[0.0, 100.0], [0.0, 300.0]]), direction="forward"),
        ],
        capture_m=10.0,
    )


def _grid_integral(m, x_old: np.ndarray, lo, hi, h: float = 0.25) -> float:
    g0, g1 = np.meshgrid(np.arange(lo[0], hi[0], h), np.arange(lo[1], hi[1], h), indexing="ij")
    nodes = np.stack([g0.ravel(), g1.ravel()], axis=1)
    return float(np.sum(np.exp(m.log_density(nodes, x_old[None, :], 1.0)[:, 0])) * h * h)


def test_random_walk_density_integrates_to_one_and_scales_with_dt() -> None:
    m = RandomWalk(var_per_s=5.0, dim=1)
    t = np.linspace(-40, 40, 40001)[:, None]
    for dt in (0.5, 1.0, 2.0):
        p = np.exp(m.log_density(t, np.array([[1.0]]), dt)[:, 0])
        assert np.trapezoid(p, t[:, 0]) == pytest.approx(1.0, abs=1e-9)
        assert m.variance(dt) == pytest.approx(5.0 * dt)
    assert RandomWalk(3.0, step_s=1.0).variance(2.0) == pytest.approx(6.0)
    assert m.radius(1.0) == pytest.approx(3 * math.sqrt(5.0))


@pytest.mark.parametrize("x_old", [[50.0, 2.0], [50.0, 40.0], [3.0, 150.0], [199.0, -3.0]], ids=str)
def test_road_density_integrates_to_one(x_old: list[float]) -> None:
    m = RoadMotion(_network(), 15.0, 5.0)
    x = np.asarray(x_old)
    assert _grid_integral(m, x, x - 40, x + 40) == pytest.approx(1.0, abs=1e-6)


def test_road_means_follow_eq16() -> None:
    net = _network()
    m = RoadMotion(net, 15.0, 5.0)
    means, lw, parent = m.components(np.array([[50.0, 2.0], [50.0, 40.0], [3.0, 150.0]]), 1.0)
    got = {
        (int(p), tuple(np.round(mu, 6)), round(float(np.exp(w)), 6))
        for mu, w, p in zip(means, lw, parent, strict=True)
    }
    assert got == {
        (0, (65.0, 0.0), 0.5),  # both directions: +/- 15 m along the centreline
        (0, (35.0, 0.0), 0.5),
        (1, (50.0, 40.0), 1.0),  # off road: mean is x
        (2, (0.0, 165.0), 1.0),  # forward-only road
    }


@pytest.mark.parametrize(
    "x_old", [[50.0, 2.0], [50.0, 40.0], [3.0, 150.0]], ids=["both", "off", "forward"]
)
def test_road_sampler_matches_density(x_old: list[float]) -> None:
    """Chi-square of 40000 samples in 2 m cells against the density integrated over each cell."""
    m = RoadMotion(_network(), 15.0, 5.0)
    rng = np.random.default_rng(5)
    x = np.asarray(x_old)
    s = m.sample(np.repeat(x[None, :], 40000, axis=0), 1.0, rng)
    lo = x - 30
    edges = [np.arange(lo[k], lo[k] + 60.01, 2.0) for k in range(2)]
    obs, _, _ = np.histogram2d(s[:, 0], s[:, 1], bins=edges)
    # expected: density on a 0.25 m sub-grid summed per cell
    h = 0.25
    c0 = np.arange(lo[0], lo[0] + 60, h) + h / 2
    c1 = np.arange(lo[1], lo[1] + 60, h) + h / 2
    g0, g1 = np.meshgrid(c0, c1, indexing="ij")
    p = np.exp(m.log_density(np.stack([g0.ravel(), g1.ravel()], 1), x[None], 1.0)[:, 0])
    cell = p.reshape(len(c0), len(c1)) * h * h
    exp = cell.reshape(30, 8, 30, 8).sum(axis=(1, 3)) * len(s)
    use = exp > 5
    chi2 = float(np.sum((obs[use] - exp[use]) ** 2 / exp[use]))
    assert stats.chi2.sf(chi2, int(use.sum()) - 1) > 1e-3
    assert obs[~use].sum() < 0.01 * len(s)


def test_random_walk_sampler_matches_density() -> None:
    m = RandomWalk(3.0, dim=2)
    rng = np.random.default_rng(1)
    s = m.sample(np.zeros((20000, 2)), 2.0, rng)
    for k in range(2):
        assert stats.kstest(s[:, k], stats.norm(0, math.sqrt(6.0)).cdf).pvalue > 1e-3


def test_motion_same_seed_same_result() -> None:
    m = RoadMotion(_network(), 15.0, 5.0)
    x = np.array([[50.0, 2.0], [3.0, 150.0]] * 50)
    a = m.sample(x, 1.0, np.random.default_rng(9))
    b = m.sample(x, 1.0, np.random.default_rng(9))
    assert np.array_equal(a, b)


# --------------------------------------------------------------------------- sensors


def _disc(centre, r):
    c = np.asarray(centre, float)
    return lambda x: np.sum((np.asarray(x) - c) ** 2, axis=1) <= r * r


def test_no_detection_scales_inside_mass_by_p_miss() -> None:
    rng = np.random.default_rng(0)
    pos = rng.uniform(-50, 50, (4000, 2))
    inside = _disc([10.0, 0.0], 20.0)
    sensor = FootprintSensor(LinearGaussian(4.0), inside, 0.1)
    pf = ParticleFilter.from_prior(RandomWalk(1.0, dim=2), pos, rng)
    before = pf.particles.weights()
    after = pf.update(sensor, None).weights()
    mask = inside(pos)
    ratio_before = before[mask].sum() / before[~mask].sum()
    ratio_after = after[mask].sum() / after[~mask].sum()
    assert ratio_after / ratio_before == pytest.approx(0.1, rel=1e-12)


def test_detection_likelihood_and_sampler() -> None:
    sensor = FootprintSensor(LinearGaussian(1.0), _disc([0.0, 0.0], 5.0), 0.25)
    x = np.array([[0.0, 0.0], [10.0, 0.0]])
    ll = sensor.log_likelihood(np.array([0.5, 0.0]), x)
    assert ll[0] == pytest.approx(math.log(0.75) - 0.125 - math.log(2 * math.pi))
    assert ll[1] == -np.inf
    # eq. (11): P(z = None) = sum_i w_i p(None | x_i) = 0.5 * 0.25 + 0.5 * 1
    rng = np.random.default_rng(4)
    draws = [sensor.sample(x, np.array([0.5, 0.5]), rng) for _ in range(8000)]
    frac = np.mean([d is None for d in draws])
    assert frac == pytest.approx(0.625, abs=4 * math.sqrt(0.625 * 0.375 / 8000))
    hits = np.array([d for d in draws if d is not None])
    assert np.allclose(hits.mean(axis=0), 0.0, atol=0.06)  # only the inside particle is seen


def test_linear_gaussian_predictive_sample_is_the_mixture() -> None:
    """Draws from eq. (12): mean = weighted particle mean, variance = spread + sensor var."""
    sensor = LinearGaussian(2.0, dim=1)
    x = np.array([[-3.0], [4.0]])
    w = np.array([0.25, 0.75])
    rng = np.random.default_rng(2)
    z = np.array([sensor.sample(x, w, rng)[0] for _ in range(20000)])
    m = float(w @ x[:, 0])
    v = float(w @ (x[:, 0] - m) ** 2) + 2.0
    assert z.mean() == pytest.approx(m, abs=4 * math.sqrt(v / 20000))
    assert z.var() == pytest.approx(v, rel=0.05)
    assert np.all(sensor.log_likelihood(None, x) == -np.inf)


# --------------------------------------------------------------------------- filter


def test_filter_recovers_when_all_weights_vanish() -> None:
    rng = np.random.default_rng(1)
    pf = ParticleFilter.from_prior(RandomWalk(1.0, dim=2), rng.normal(0, 1, (300, 2)), rng)
    pf.predict(1.0)
    before = pf.particles.log_weights.copy()
    far = FootprintSensor(LinearGaussian(1.0), _disc([1000.0, 0.0], 5.0), 0.1)
    pf.update(far, np.array([1000.0, 0.0]))  # impossible under every particle
    assert pf.recoveries["all_weights_zero"] == 1
    assert np.array_equal(pf.particles.log_weights, before)
    mean, cov = pf.estimate()
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))
    assert math.isfinite(pf.entropy())


def test_filter_recovers_from_nan_likelihood() -> None:
    class Broken:
        def log_likelihood(self, z, positions):
            out = np.zeros(len(positions))
            out[::2] = np.nan
            return out

        def sample(self, positions, weights, rng):
            return None

    rng = np.random.default_rng(1)
    pf = ParticleFilter.from_prior(RandomWalk(1.0, dim=1), rng.normal(0, 1, (100, 1)), rng)
    pf.predict(1.0)
    pf.update(Broken(), np.zeros(1))
    assert pf.recoveries["nan_likelihood"] == 1
    w = pf.particles.weights()
    assert np.all(w[::2] == 0) and np.isclose(w.sum(), 1) and np.all(np.isfinite(pf.estimate()[0]))

    # every entry NaN: both rules apply, still finite
    class AllNan(Broken):
        def log_likelihood(self, z, positions):
            return np.full(len(positions), np.nan)

    pf.predict(1.0)
    pf.update(AllNan(), np.zeros(1))
    assert pf.recoveries["all_weights_zero"] == 1 and np.all(np.isfinite(pf.estimate()[0]))


def test_filter_tracks_and_is_reproducible() -> None:
    def run(seed: int) -> tuple[np.ndarray, float]:
        rng = np.random.default_rng(seed)
        truth_rng = np.random.default_rng(100)
        pf = ParticleFilter.from_prior(RandomWalk(3.0, dim=1), rng.normal(0, 4, (500, 1)), rng)
        s = LinearGaussian(1.0, dim=1)
        x = np.zeros(1)
        for _ in range(30):
            x = x + math.sqrt(3) * truth_rng.standard_normal(1)
            pf.predict(1.0)
            pf.update(s, x + truth_rng.standard_normal(1))
        return pf.estimate()[0], pf.entropy()

    (m1, h1), (m2, h2) = run(3), run(3)
    assert np.array_equal(m1, m2) and h1 == h2
    _, h3 = run(4)
    assert h3 != h1
    assert h1 == pytest.approx(1.3019, abs=0.1)  # Kalman steady state 0.5 log(2 pi e 0.79)


def test_filter_computes_road_components_once_per_step_and_its_entropy_is_unchanged() -> None:
    """Predict and the entropy share the road projections of a step that did not resample; the
    entropy equals the estimator's on the bare motion model."""
    from companion.tracking.entropy import DEFAULT_ESTIMATOR, get_estimator

    road = RoadNetwork([Road(np.array([[-200.0, 0.0], [200.0, 0.0]]), direction="both")])
    calls: list[int] = []

    class Counting(RoadMotion):
        def components(self, x_old, dt):
            calls.append(len(x_old))
            return super().components(x_old, dt)

    motion = Counting(road, 12.0, 2.0)
    rng = np.random.default_rng(5)
    pf = ParticleFilter.from_prior(motion, rng.uniform([-5.0, -100.0], [5.0, 100.0], (400, 2)), rng)
    sensor = FootprintSensor(
        LinearGaussian(4.0), lambda x: np.all(np.abs(x - [0.0, 20.0]) < 30.0, axis=1), 0.1
    )
    for k in range(3):
        calls.clear()
        resampled = pf.resample_count
        pf.predict(1.0)
        pf.update(sensor, None)
        h = pf.entropy()
        if pf.resample_count == resampled:
            assert len(calls) == 1, (k, calls)
        bare = get_estimator(DEFAULT_ESTIMATOR)(
            pf.last_step.prev,
            pf.last_step.predicted,
            pf.last_step.loglik,
            RoadMotion(road, 12.0, 2.0),
            1.0,
            lambda x: sensor.log_likelihood(None, x),
        )
        assert h == bare
