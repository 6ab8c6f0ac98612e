"""Entropy estimators against known entropies; exact vs truncated mixture; the piecewise-linear
element integrals; the estimator registry.

Each estimator has its own tolerance per case, set from its measured accuracy (five seeds) with
margin, and the reason is stated: piecewise-linear is biased up by linear interpolation with few
nodes per standard deviation and by the zero-valued virtual ramps; kde by its smoothing; boers is
unbiased but carries Monte-Carlo noise ~ 1/sqrt(N); quadrature is exact up to the grid, except at
the rectangle's discontinuous edges (O(h) node-counting error).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree
from tracking_cases import gaussian_case, spread_case, two_mode_case, uniform_rect_case

from companion.tracking import entropy as E
from companion.tracking.motion import RandomWalk
from companion.tracking.particles import ParticleSet

TOL = {
    # case: {estimator: tolerance in nats}
    "gauss1": {"quadrature": 1e-5, "piecewise-linear": 2e-3, "boers": 0.03, "kde": 0.04},
    "gauss2": {"quadrature": 1e-5, "piecewise-linear": 0.02, "boers": 0.07, "kde": 0.08},
    "rect": {"quadrature": 0.03, "piecewise-linear": 0.05, "boers": 0.03, "kde": 0.25},
    "two1": {"quadrature": 1e-5, "piecewise-linear": 0.15, "boers": 0.05, "kde": 0.3},
    "two2": {"quadrature": 1e-5, "piecewise-linear": 0.4, "boers": 0.07, "kde": 0.4},
}
CASES = {
    "gauss1": lambda seed: gaussian_case(1, 2000, seed),
    "gauss2": lambda seed: gaussian_case(2, 2000, seed),
    "rect": lambda seed: uniform_rect_case(seed),
    "two1": lambda seed: two_mode_case(1, 2000, seed),
    "two2": lambda seed: two_mode_case(2, 2000, seed),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("name", list(E.ESTIMATORS))
def test_estimator_matches_known_entropy(case: str, name: str) -> None:
    c = CASES[case](11)
    h = c.run(E.get_estimator(name))
    assert abs(h - c.truth) <= TOL[case][name], (case, name, h, c.truth)


def test_quadrature_beats_the_others_on_smooth_cases() -> None:
    """The default is the most accurate estimator on every smooth case."""
    for case in ("gauss1", "gauss2", "two1", "two2"):
        c = CASES[case](3)
        err = {n: abs(c.run(e) - c.truth) for n, e in E.ESTIMATORS.items()}
        assert min(err, key=err.get) == E.DEFAULT_ESTIMATOR, (case, err)


def test_quadrature_without_likelihood_function_is_boers() -> None:
    c = gaussian_case(2, 500, 5)
    a = E.get_estimator("quadrature")(c.prev, c.predicted, c.loglik, c.motion, c.dt, None)
    b = E.boers(c.prev, c.predicted, c.loglik, c.motion, c.dt)
    assert a == b


def test_exact_and_truncated_mixture_agree() -> None:
    """Truncation at 4 sigma, at points drawn from the mixture: median |d log q| < 1e-3, max < 0.1,
    and the resubstitution entropy -mean(log q) within 1e-3 nat; at 3 sigma the entropy is off by
    more than 5e-3 nat (the issue's ~0.01 nat), so the tolerance discriminates."""
    rng = np.random.default_rng(2)
    m = RandomWalk(2.0, dim=2)
    old = np.vstack([rng.normal(0, 3, (600, 2)), rng.normal([40, 0], 1, (400, 2))])
    lw = np.log(rng.uniform(0.2, 1.0, len(old)))
    lw -= np.log(np.sum(np.exp(lw)))
    x = m.sample(old, 1.0, rng)
    exact = m.mixture_log_density(x, old, lw, 1.0, "exact")
    trunc = m.mixture_log_density(x, old, lw, 1.0, "truncated")
    d = np.abs(exact - trunc)
    assert np.median(d) < 1e-3 and np.max(d) < 0.1
    assert abs(np.mean(trunc) - np.mean(exact)) < 1e-3
    three = E.isotropic_mixture_log_density(x, old, lw, 2.0, "truncated", nsigma=3.0)
    assert abs(np.mean(three) - np.mean(exact)) > 5e-3
    # far points (no component within reach) fall back to the exact sum
    far = np.array([[200.0, 200.0], [-90.0, 10.0]])
    assert np.allclose(
        m.mixture_log_density(far, old, lw, 1.0, "truncated"),
        m.mixture_log_density(far, old, lw, 1.0, "exact"),
    )
    # and the dense sum agrees with the reference (M, N) transition density
    ref = np.log(np.sum(np.exp(m.log_density(x[:200], old, 1.0) + lw[None, :]), axis=1))
    assert np.allclose(exact[:200], ref, rtol=0, atol=1e-9)


def test_entropy_with_truncated_mixture_matches_exact(monkeypatch: pytest.MonkeyPatch) -> None:
    c = two_mode_case(2, 3000, 4)
    vals = {}
    for method in ("exact", "truncated"):
        orig = RandomWalk.mixture_log_density

        def forced(self, x_new, x_old, log_w_old, dt, _method="auto", _use=method, _o=orig):
            return _o(self, x_new, x_old, log_w_old, dt, _use)  # ignores the caller's method

        monkeypatch.setattr(RandomWalk, "mixture_log_density", forced)
        vals[method] = (
            E.boers(c.prev, c.predicted, c.loglik, c.motion, 1.0),
            E.piecewise_linear(c.prev, c.predicted, c.loglik, c.motion, 1.0),
        )
        monkeypatch.setattr(RandomWalk, "mixture_log_density", orig)
    assert np.allclose(vals["exact"], vals["truncated"], rtol=0, atol=1e-4)


def test_grid_mixture_is_the_exact_mixture() -> None:
    rng = np.random.default_rng(8)
    means = rng.normal(0, 2, (300, 2))
    lw = np.log(rng.uniform(0.1, 1, 300))
    axes = [np.linspace(-6, 6, 31), np.linspace(-5, 7, 17)]
    grid = E.isotropic_mixture_log_density_grid(axes, means, lw, 1.5)
    g0, g1 = np.meshgrid(*axes, indexing="ij")
    nodes = np.stack([g0.ravel(), g1.ravel()], axis=1)
    dense = E.isotropic_mixture_log_density(nodes, means, lw, 1.5, "exact")
    assert np.allclose(grid.ravel(), dense, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "vals", [(0.2, 0.2, 0.2), (0.0, 0.0, 1.0), (0.3, 0.30000001, 0.9), (0.0, 0.5, 1.0)]
)
def test_triangle_integral_of_minus_f_log_f(vals: tuple[float, float, float]) -> None:
    """Closed form (divided differences) against a fine barycentric quadrature."""
    tri = np.array([[[0.0, 0.0], [2.0, 0.0], [0.5, 1.5]]])
    f = np.array([vals])
    z = E._entropy_linear_2d(tri, f)
    n = 1500
    u, v = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n)
    keep = u + v < 1
    lam = np.stack([1 - u[keep] - v[keep], u[keep], v[keep]], axis=1)
    fx = lam @ f[0]
    area = 1.5
    mass = area * fx.mean()
    j = area * np.mean(np.where(fx > 0, -fx * np.log(np.where(fx > 0, fx, 1)), 0.0))
    assert z == pytest.approx(j / mass + math.log(mass), abs=2e-5)


def test_interval_integral_close_values() -> None:
    x = np.array([0.0, 1.0, 2.5])
    for f in (np.array([0.4, 0.4 + 1e-9, 0.0]), np.array([0.0, 1.0, 0.5])):
        t = np.linspace(0, 2.5, 250_001)
        ft = np.interp(t, x, f)
        mass = np.trapezoid(ft, t)
        j = np.trapezoid(np.where(ft > 0, -ft * np.log(np.where(ft > 0, ft, 1)), 0), t)
        assert E._entropy_linear_1d(x, f) == pytest.approx(j / mass + math.log(mass), abs=1e-7)


def test_virtual_particles_lie_on_the_radius_and_outside_it() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(0, 1, (200, 2))
    v = E.virtual_particles(x, 2.0)
    d = np.min(np.linalg.norm(v[:, None, :] - x[None, :, :], axis=2), axis=1)
    assert len(v) > 0 and np.all(d >= 2.0 - 1e-9) and np.all(d <= 2.0 + 1e-9)


def test_registry() -> None:
    assert set(E.ESTIMATORS) == {"quadrature", "piecewise-linear", "boers", "kde"}
    assert E.get_estimator() is E.ESTIMATORS[E.DEFAULT_ESTIMATOR]
    with pytest.raises(ValueError, match="unknown entropy estimator 'nope'"):
        E.get_estimator("nope")


def test_all_zero_likelihood_gives_nan_not_crash() -> None:
    c = gaussian_case(1, 100, 0)
    ll = np.full(100, -np.inf)
    for name, est in E.ESTIMATORS.items():
        h = est(c.prev, c.predicted, ll, c.motion, 1.0, lambda p: np.full(len(p), -np.inf))
        assert math.isnan(h), name


def test_weights_of_prev_are_used() -> None:
    """Moving weight between the modes changes the entropy as the closed form says."""
    c = two_mode_case(1, 2000, 2)
    even = ParticleSet(c.prev.positions, np.log([0.5, 0.5]))
    h_even = E.get_estimator()(even, c.predicted, c.loglik, c.motion, 1.0, c.loglik_fn)
    # 12 sigma apart: H = H(N(0,1)) + H(Bernoulli(p))
    expect = 0.5 * math.log(2 * math.pi * math.e) + math.log(2)
    assert h_even == pytest.approx(expect, abs=1e-6)


def test_quadrature_on_a_degenerate_set_is_still_eq13() -> None:
    """Prior sample, observation in its tail (ESS ~ 2): the grid still covers (13) and matches a
    brute-force 300 x 300 quadrature of (13) within 1e-4 nat (no fallback to boers)."""
    rng = np.random.default_rng(19)
    m = RandomWalk(3.0, dim=2)
    prev = ParticleSet(math.sqrt(15.0) * rng.standard_normal((250, 2)))
    x = m.sample(prev.positions, 1.0, rng)
    z = np.array([9.5, -8.0])

    def fn(p: np.ndarray) -> np.ndarray:
        return -0.5 * np.sum((p - z) ** 2, axis=1) - math.log(2 * math.pi)

    post = ParticleSet(x, fn(x))
    assert post.ess() < 5
    h = E.get_estimator("quadrature")(prev, ParticleSet(x), fn(x), m, 1.0, fn)
    t = np.linspace(-5.0, 25.0, 300), np.linspace(-23.0, 7.0, 300)
    g0, g1 = np.meshgrid(*t, indexing="ij")
    nodes = np.stack([g0.ravel(), g1.ravel()], axis=1)
    lf = fn(nodes) + m.mixture_log_density(nodes, prev.positions, prev.log_weights, 1.0, "exact")
    f = np.exp(lf - lf.max())
    cell = (t[0][1] - t[0][0]) * (t[1][1] - t[1][0])
    ref = -np.sum(f * (lf - lf.max())) / f.sum() + math.log(f.sum() * cell)
    assert h == pytest.approx(ref, abs=1e-4)
    assert abs(h - E.boers(prev, ParticleSet(x), fn(x), m, 1.0)) > 1e-3


@pytest.mark.parametrize("seed", [0, 1])
def test_quadrature_on_a_spread_search_cloud(seed: int) -> None:
    """No grid fits a uniform search cloud; the component cubature is then within 0.02 nat of a
    brute-force quadrature of (13) (measured: 0.002-0.006) and closer than boers (0.03-0.15)."""
    pf, truth = spread_case(300, seed)
    assert (
        E.GridQuadrature().axes(pf.last_step.predicted, pf.last_step.loglik, pf.motion, 1.0) is None
    )
    h = pf.entropy("quadrature")
    assert abs(h - truth) < 0.02
    assert abs(h - truth) < abs(pf.entropy("boers") - truth)


def test_component_cubature_is_exact_for_separated_modes() -> None:
    for dim in (1, 2):
        c = two_mode_case(dim, 50, 0)
        h = E.component_cubature(c.prev, c.motion, 1.0, c.loglik_fn)
        assert h == pytest.approx(c.truth, abs=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paired_cubature_kernel_agrees_with_the_reference(seed: int) -> None:
    """The fast kernel (each pair's Gaussian once, by the nodes' symmetry) against the reference
    (one per source, destination and node): spread search clouds, two modes in 1-D and 2-D,
    and a two-way road's components (two per particle)."""
    from companion.tracking.motion import RoadMotion
    from infotrack.roads import Road, RoadNetwork

    cases = []
    pf, _ = spread_case(300, seed)
    cases.append(
        (pf.last_step.prev, pf.motion, lambda x: pf.last_step.sensor.log_likelihood(None, x))
    )
    for dim in (1, 2):
        c = two_mode_case(dim, 50, seed)
        cases.append((c.prev, c.motion, c.loglik_fn))
    net = RoadNetwork([Road(np.array([[0.0, 0.0], [200.0, 0.0]]), direction="both")], 10.0)
    rng = np.random.default_rng(seed)
    prev = ParticleSet(np.array([100.0, 0.0]) + rng.normal(0, 6.0, (400, 2)))
    cases.append((prev, RoadMotion(net, 15.0, 5.0), lambda p: -0.02 * np.sum(p**2, axis=1)))
    for prev, motion, fn in cases:
        fast = E.component_cubature(prev, motion, 1.0, fn, max_terms=10**8)
        ref = E.component_cubature(prev, motion, 1.0, fn, max_terms=10**8, kernel="reference")
        assert fast is not None and ref is not None
        assert fast == pytest.approx(ref, rel=1e-12, abs=1e-12)
        means, clw, _ = motion.components(prev.positions, 1.0)
        sigma = motion.sigma(1.0)
        offs = sigma * E._hermite_nodes(3, means.shape[1])[0]
        pairs = cKDTree(means).query_pairs(6.5 * sigma, output_type="ndarray")
        a = E._log_q_paired(means, clw, offs, sigma * sigma, 4.0, pairs)
        b = E._log_q_reference(means, clw, offs, sigma * sigma, 4.0, pairs)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        # the node-major form adds every bin's terms in the flat form's order: the same bits
        assert np.array_equal(a, E._log_q_paired_flat(means, clw, offs, sigma * sigma, 4.0, pairs))
        flat = E.component_cubature(prev, motion, 1.0, fn, max_terms=10**8, kernel="paired-flat")
        assert fast == flat


def test_quadrature_with_the_road_model_matches_brute_force() -> None:
    """Eq. (16) components (two-way road: a two-mode prediction) through the grid and the
    cubature paths, against a brute-force 0.25 m quadrature of (13) with the exact mixture."""
    from companion.tracking.motion import RoadMotion
    from infotrack.roads import Road, RoadNetwork

    net = RoadNetwork([Road(np.array([[0.0, 0.0], [200.0, 0.0]]), direction="both")], 10.0)
    m = RoadMotion(net, 15.0, 5.0)
    rng = np.random.default_rng(4)
    prev = ParticleSet(np.array([100.0, 0.0]) + rng.normal(0, 2.0, (400, 2)))
    x = m.sample(prev.positions, 1.0, rng)

    def fn(p: np.ndarray) -> np.ndarray:  # a wide detection near the forward mode
        return -0.5 * np.sum((p - [112.0, 1.0]) ** 2, axis=1) / 36.0

    t0, t1 = np.arange(60.0, 140.0, 0.25), np.arange(-30.0, 30.0, 0.25)
    g0, g1 = np.meshgrid(t0, t1, indexing="ij")
    nodes = np.stack([g0.ravel(), g1.ravel()], axis=1)
    lf = fn(nodes) + m.mixture_log_density(nodes, prev.positions, prev.log_weights, 1.0, "exact")
    rel = lf - lf.max()
    f = np.exp(rel)
    ref = -np.sum(f * rel) / f.sum() + math.log(f.sum() * 0.0625)
    q = E.get_estimator("quadrature")
    assert q.axes(ParticleSet(x), fn(x), m, 1.0) is not None
    assert q(prev, ParticleSet(x), fn(x), m, 1.0, fn) == pytest.approx(ref, abs=1e-4)
    cub = E.component_cubature(prev, m, 1.0, fn, max_terms=10**8)  # dense: above the budget
    assert cub == pytest.approx(ref, abs=0.02)
