"""The planner's batched default entropy (``planning.column_entropy``) against ``GridQuadrature``
called per column, on the three planner cloud kinds of ``benchmarks/planner_entropy.py`` (a
spread search cloud, a tight tracked one, a road cloud), built by the real filter and scored
through the fast planner's column structure (detections and "saw nothing" columns)."""

import math

import numpy as np
import pytest

from companion.planning import (
    column_entropy,
    column_fused,
    column_grid,
    column_kernels,
    column_likelihood,
    mixture,
)
from companion.planning.column_entropy import (
    boers_columns,
    column_entropies,
    reference_rule,
    same_columns,
    warm_up,
)
from companion.planning.column_likelihood import CameraColumns
from companion.tracking.entropy import GridQuadrature, boers
from companion.tracking.particles import ParticleSet, normalize_log_weights
from tests.planning.column_steps import batched_entropies, bench, planner_steps_by_kind

TOLERANCE = 0.02  # nat, per column, against GridQuadrature()


@pytest.fixture(scope="module")
def planner_steps():
    """Per cloud kind: the cloud and the six horizon steps of one standard plan."""
    return planner_steps_by_kind()


def _grid_flags(step, motion):
    lpost = step.prior_lw[:, step.parent] + step.ll
    return reference_rule(step.x, np.where(np.isnan(lpost), -np.inf, lpost), motion.sigma(1.0))[0]


@pytest.mark.parametrize("kind", ["spread", "tight", "road"])
def test_matches_grid_quadrature_per_column(kind, planner_steps):
    """Every sampled column within TOLERANCE of the default estimator alone, both rules and both
    kinds of observation exercised; cubature columns are the reference's to rounding."""
    cloud, steps = planner_steps[kind]
    rng = np.random.default_rng(1)
    diffs, seen = [], set()
    for step in steps:
        got = batched_entropies(step, cloud.motion)
        assert np.all(np.isfinite(got))
        grid = _grid_flags(step, cloud.motion)
        for u in rng.permutation(len(got))[:6]:
            ref = bench.reference_column(step, int(u), cloud.motion)
            detected = not np.isnan(step.z[u, 0])
            seen.add((bool(grid[u]), detected))
            if grid[u]:
                diffs.append(got[u] - ref)
            else:
                assert got[u] == pytest.approx(ref, abs=1e-9)
    diffs = np.array(diffs)
    assert np.max(np.abs(diffs)) <= TOLERANCE
    assert np.sqrt(np.mean(diffs**2)) <= 0.01
    assert (True, True) in seen and (True, False) in seen  # grid: detection and nothing seen
    if kind != "tight":
        assert (False, False) in seen  # a spread posterior: the reference's cubature


@pytest.mark.parametrize("kind", ["spread", "tight"])
def test_grid_columns_converge_to_the_reference_integral(kind, planner_steps):
    """On grid columns the batched value is within 5e-3 of the reference's own integral (its box,
    converged on a fine grid), closer than the reference itself gets at its spacing."""
    cloud, steps = planner_steps[kind]
    mine, ref = [], []
    for step in steps[:3]:
        got = batched_entropies(step, cloud.motion)
        for u in np.flatnonzero(_grid_flags(step, cloud.motion))[:2]:
            truth = bench.converged_column(step, int(u), cloud.motion)
            mine.append(got[u] - truth)
            ref.append(bench.reference_column(step, int(u), cloud.motion) - truth)
    assert np.max(np.abs(mine)) <= 5e-3
    assert np.sqrt(np.mean(np.square(mine))) <= np.sqrt(np.mean(np.square(ref))) + 1e-3


def test_compiled_loops_equal_numpy_reference(planner_steps, monkeypatch):
    assert column_kernels.COMPILED  # numba is part of the test extra
    for kind in ("spread", "tight"):
        cloud, steps = planner_steps[kind]
        for step in steps[::2]:
            monkeypatch.setattr(column_grid, "BACKEND", "numpy")
            ref = batched_entropies(step, cloud.motion)
            monkeypatch.setattr(column_grid, "BACKEND", "compiled")
            got = batched_entropies(step, cloud.motion)
            assert np.allclose(got, ref, atol=1e-9, rtol=0.0)


def test_boers_columns_equal_tracking_boers(planner_steps):
    cloud, steps = planner_steps["tight"]
    step = steps[1]
    mix = np.empty(step.prior_lw.shape)  # the tracking estimator's own mixture, per column
    for p, lw in enumerate(step.prior_lw.T):
        lwn = normalize_log_weights(lw)
        fin = np.isfinite(lw)
        mix[:, p] = cloud.motion.mixture_log_density(step.x, step.x_prev, lwn, 1.0)
        mix[:, p] += np.max(lw[fin] - lwn[fin])  # (the column's scale: boers_columns's input)
    got = boers_columns(step.prior_lw, step.parent, step.ll, mix)
    for u in range(0, len(got), 7):
        lw = step.prior_lw[:, step.parent[u]]
        ref = boers(
            ParticleSet(step.x_prev, lw), ParticleSet(step.x, lw), step.ll[:, u], cloud.motion, 1.0
        )
        assert got[u] == pytest.approx(ref, abs=1e-9)


def test_reference_rule_is_grid_quadratures(planner_steps):
    """The grid/cubature choice and the integration box of ``GridQuadrature.axes``, per column."""
    gq = GridQuadrature()
    for kind in bench.KINDS:
        cloud, steps = planner_steps[kind]
        step = steps[3]
        lpost = step.prior_lw[:, step.parent] + step.ll
        grid, _, r_lo, r_hi = reference_rule(step.x, lpost, cloud.motion.sigma(1.0))
        for u in range(0, len(grid), 5):
            pred = ParticleSet(step.x, step.prior_lw[:, step.parent[u]])
            axes = gq.axes(pred, step.ll[:, u], cloud.motion, 1.0)
            assert (axes is not None) == grid[u]
            if axes is not None:
                h = axes[0][1] - axes[0][0]
                assert r_lo[u] == pytest.approx([axes[0][0] - h / 2, axes[1][0] - h / 2])
                assert r_hi[u] == pytest.approx([axes[0][-1] + h / 2, axes[1][-1] + h / 2])


def test_camera_columns_follow_the_sensor(planner_steps):
    _, steps = planner_steps["tight"]
    step = steps[0]
    lik = CameraColumns(step.sensors, step.group, step.z)
    rng = np.random.default_rng(2)
    pts = step.x[:1].mean(axis=0) + rng.normal(0.0, 40.0, (400, 2))
    lo, hi = lik.bounds()
    for g, sensor in enumerate(step.sensors):
        poly = sensor.sensor.camera.footprint(sensor.pose).polygon
        assert np.all(poly >= lo[g]) and np.all(poly <= hi[g])
        inside = lik.inside(np.full(len(pts), g), pts)[0]
        assert np.array_equal(inside, sensor.predict(pts).inside)
        cols = np.flatnonzero(step.group == g)
        ll_in, ll_out = lik.parts(g, pts, cols)
        for v, u in enumerate(cols):
            z = None if np.isnan(step.z[u, 0]) else step.z[u]
            ref = sensor.log_likelihood(z, pts)
            assert np.allclose(ll_in[0, inside, v], ref[inside])
            assert np.allclose(ref[~inside], ll_out[0, v])
        const, c_in, c_out = lik.constant(cols)
        empty = np.isnan(step.z[cols, 0])
        assert np.array_equal(const, empty)
        assert np.allclose(c_in[0, const], math.log(sensor.sensor.p_miss))
        assert np.allclose(c_out[0, const], 0.0)
    g = 0  # the footprint's share of small squares, against counting sub-points
    half = 1.0
    t = (np.arange(20) + 0.5) / 10.0 - 1.0
    sub = half * np.stack(np.meshgrid(t, t, indexing="ij"), axis=-1).reshape(-1, 2)
    share = lik.inside_share(np.full(len(pts), g), pts, half)[0]
    count = np.array([lik.inside(np.full(len(sub), g), p + sub)[0].mean() for p in pts])
    assert np.any((count > 0.0) & (count < 1.0))
    assert np.max(np.abs(share - count)) <= 0.03
    with pytest.raises(ValueError):
        CameraColumns(step.sensors, step.group, step.z[:-1])


def test_two_looks_per_step(planner_steps):
    """Columns that saw through two looks (two poses per group, an observation each): the sum
    of the looks' log-likelihoods, against the reference with that likelihood."""
    cloud, steps = planner_steps["tight"]
    step = steps[0]
    looks = [[s, s.sensor.at(steps[1].sensors[g].pose)] for g, s in enumerate(step.sensors)]
    z2 = np.stack([step.z, step.z[::-1]], axis=1)  # (U, 2, obs_dim)
    ll = np.zeros_like(step.ll)
    for u in range(len(step.parent)):
        for k in range(2):
            z = None if np.isnan(z2[u, k, 0]) else z2[u, k]
            ll[:, u] += looks[step.group[u]][k].log_likelihood(z, step.x)
    lik = CameraColumns(looks, step.group, z2)
    got = column_entropies(
        step.x_prev, step.x, step.prior_lw, step.parent, ll, cloud.motion, 1.0, lik
    )
    gq = GridQuadrature()
    for u in range(0, len(got), 9):
        if not np.any(np.isfinite(ll[:, u])):
            assert np.isnan(got[u])
            continue

        def fn(p, u=u):
            out = np.zeros(len(p))
            for k in range(2):
                z = None if np.isnan(z2[u, k, 0]) else z2[u, k]
                out += looks[step.group[u]][k].log_likelihood(z, p)
            return out

        lw = step.prior_lw[:, step.parent[u]]
        ref = gq(
            ParticleSet(step.x_prev, lw), ParticleSet(step.x, lw), ll[:, u], cloud.motion, 1.0, fn
        )
        assert got[u] == pytest.approx(ref, abs=TOLERANCE)


def test_no_mass_and_no_columns(planner_steps):
    cloud, steps = planner_steps["tight"]
    step = steps[0]
    lik = CameraColumns(step.sensors, step.group, step.z)
    ll = step.ll.copy()
    ll[:, 0] = -np.inf  # an observation no particle explains
    got = column_entropies(
        step.x_prev, step.x, step.prior_lw, step.parent, ll, cloud.motion, 1.0, lik
    )
    assert np.isnan(got[0]) and np.all(np.isfinite(got[1:]))
    none = column_entropies(
        step.x_prev, step.x, step.prior_lw, step.parent[:0], step.ll[:, :0], cloud.motion, 1.0, lik
    )
    assert none.shape == (0,)


def test_same_columns_up_to_scale():
    rng = np.random.default_rng(3)
    a = rng.normal(0.0, 2.0, (50, 1))
    cols = np.hstack([a, a - 7.0, rng.normal(0.0, 2.0, (50, 1)), a + np.where(a < -40, 1, 0.0)])
    assert same_columns(cols).tolist() == [0, 0, 2, 0]


def test_camera_columns_batched_paths_equal_per_group(planner_steps, monkeypatch):
    """The footprint tests compiled and in numpy, and the all-groups ``parts_at`` / ``outside``
    against ``parts`` per pose group."""
    assert column_kernels.COMPILED
    _, steps = planner_steps["tight"]
    step = steps[3]
    lik = CameraColumns(step.sensors, step.group, step.z)
    rng = np.random.default_rng(4)
    lo, hi = lik.bounds()
    groups = rng.integers(0, len(step.sensors), 3000)
    pts = lo[groups] + rng.random((3000, 2)) * (hi[groups] - lo[groups])
    got = {}
    for backend in ("numpy", "compiled"):
        monkeypatch.setattr(column_likelihood, "BACKEND", backend)
        got[backend] = (lik.inside(groups, pts), lik.inside_share(groups, pts, 0.7))
    assert np.array_equal(got["numpy"][0], got["compiled"][0])
    assert np.allclose(got["numpy"][1], got["compiled"][1], atol=1e-12, rtol=0.0)
    for g in range(len(step.sensors)):
        assert np.array_equal(got["numpy"][0][0, groups == g], step.sensors[g].predict(
            pts[groups == g]).inside)  # fmt: skip
    cols = rng.integers(0, len(step.group), 2000)
    pt = np.array([rng.choice(np.flatnonzero(groups == step.group[u])) for u in cols])
    ll = lik.parts_at(groups, pts, pt, cols)
    out = lik.outside(cols)
    for e in range(0, len(cols), 37):
        ref_in, ref_out = lik.parts(int(step.group[cols[e]]), pts[pt[e]][None], cols[e : e + 1])
        assert ll[:, e] == pytest.approx(ref_in[:, 0, 0], abs=1e-12)
        assert out[:, e] == pytest.approx(ref_out[:, 0], abs=1e-12)


def test_compiled_sums_equal_their_sparse_references(planner_steps, monkeypatch):
    """The compiled sums in reach (``column_kernels.sums_in_reach``) and the banded lattice
    mixture against their numpy references, on the spread cloud's planner steps: the cubature
    nodes' mixture and ``log_mixture``'s sparse path to rounding, the column entropies (the
    banded sum in float64 against the float32 products) within 1e-5 nat."""
    assert column_kernels.COMPILED
    cloud, steps = planner_steps["spread"]
    banded = []
    real = column_kernels.banded_lattice_mixture
    monkeypatch.setattr(
        column_kernels, "banded_lattice_mixture", lambda *a: banded.append(1) or real(*a)
    )
    cubature = 0
    for step in steps[1::2]:
        got = {}
        for backend, lattice in (("numpy", "numpy"), ("auto", "compiled")):
            monkeypatch.setattr(column_entropy, "CUBATURE_BACKEND", backend)
            monkeypatch.setattr(column_grid, "LATTICE", lattice)
            got[backend] = batched_entropies(step, cloud.motion)
        assert np.all(np.isfinite(got["auto"]))
        assert np.allclose(got["auto"], got["numpy"], atol=1e-5, rtol=0.0)
        cub = ~_grid_flags(step, cloud.motion)
        cubature += int(cub.sum())
        assert np.allclose(got["auto"][cub], got["numpy"][cub], atol=1e-9, rtol=0.0)
        mix = {}
        for backend in ("numpy", "auto"):
            monkeypatch.setattr(mixture, "SPARSE_BACKEND", backend)
            mix[backend] = mixture.log_mixture(
                step.x, step.x_prev, step.prior_lw, 1.0, cloud.motion
            )
        fin = np.isfinite(mix["numpy"])
        assert np.array_equal(np.isfinite(mix["auto"]), fin) and fin.mean() > 0.2
        assert np.allclose(mix["auto"][fin], mix["numpy"][fin], atol=1e-10, rtol=0.0)
    assert banded and cubature > 0
    reach = mixture.TRUNCATE_SIGMAS * cloud.motion.sigma(1.0)
    pairs = mixture.pairs_within_reach(steps[1].x, steps[1].x_prev, reach)
    assert pairs < mixture.SPARSE_PAIR_SHARE * len(steps[1].x) ** 2  # the sparse path ran


def test_cubature_leaves_out_only_the_columns_the_reference_gives_up(planner_steps, monkeypatch):
    """With a smaller term budget some parents no longer fit: their columns fall back to
    ``boers`` at the particles (the mixture asked for lazily, only for them), every other
    column keeps its value."""
    cloud, steps = planner_steps["spread"]
    step = steps[3]
    full = batched_entropies(step, cloud.motion)
    cub = ~_grid_flags(step, cloud.motion)
    mixed = False
    for budget in (10_000, 30_000, 100_000, 300_000):
        monkeypatch.setattr(column_entropy, "CUBATURE_MAX_TERMS", budget)
        lik = CameraColumns(step.sensors, step.group, step.z)
        asked = []

        def lazy(used, asked=asked):
            asked.append(len(used))
            return step.log_mix[:, used]

        args = (step.x_prev, step.x, step.prior_lw, step.parent, step.ll, cloud.motion, 1.0, lik)
        got = column_entropies(*args, lazy)
        eager = column_entropies(*args, step.log_mix)
        assert np.array_equal(got, eager)  # the lazy mixture gives the eager one's values
        same = np.isclose(got, full, atol=1e-12, rtol=0.0)
        assert np.all(same[~cub])  # grid columns untouched
        fell = cub & ~same
        if fell.any():
            assert asked and asked[0] <= len(np.unique(step.parent[fell]))
            lw, par = step.prior_lw, step.parent[fell]
            ref = boers_columns(lw, par, step.ll[:, fell], step.log_mix)
            assert np.allclose(got[fell], ref, atol=1e-9, rtol=0.0)
            mixed |= bool(np.any(cub & same))
        else:
            assert not asked
    assert mixed


def test_warm_up_compiles_what_the_plans_use():
    """After ``warm_up`` a plan with the batched estimator compiles nothing more (numba compiles
    on first use: ~1 s inside some later plan otherwise), on a spread and a tight cloud."""
    assert column_kernels.COMPILED
    from companion.planning import kernels32
    from companion.planning.platform import CoordinatedTurn, PlatformState
    from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig

    cloud = bench.build_cloud("spread", 500, 0)
    warm_up(cloud.motion, 1.0)
    fused = [getattr(column_fused, n) for n in dir(column_fused)]
    fused = [k for k in fused if hasattr(k, "py_func")]
    kernels = [
        column_kernels._sums_in_cells,
        column_kernels.banded_lattice_mixture,
        *fused,
        *(
            getattr(kernels32, n)
            for n in dir(kernels32)
            if hasattr(getattr(kernels32, n), "py_func")
        ),
    ]
    before = [len(k.signatures) for k in kernels]
    assert all(before[: 2 + len(fused)]) and len(fused) >= 4
    planner = RecedingHorizonPlanner(
        CoordinatedTurn(0.2), cloud.motion, bench.SENSOR, RhcConfig(estimator="quadrature")
    )
    state = PlatformState(-250.0, -200.0, math.radians(45.0), 20.0, 150.0)
    rng = np.random.default_rng(5)
    ahead = np.array([state.north_m, state.east_m]) + 60.0 / math.sqrt(2.0)
    tight = ahead + rng.normal(0.0, [6.0, 3.0], (500, 2))
    for pts in (rng.uniform([-300.0, -220.0], [0.0, -20.0], (500, 2)), tight):
        planner.plan(state, pts, np.zeros(500), np.random.default_rng(1))
    assert [len(k.signatures) for k in kernels] == before
