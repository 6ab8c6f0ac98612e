"""The planner's batched default entropy (``planning.column_entropy``) against ``GridQuadrature``
called per column, on the three planner cloud kinds of ``benchmarks/planner_entropy.py`` (a
spread search cloud, a tight tracked one, a road cloud), built by the real filter and scored
through the fast planner's column structure (detections and "saw nothing" columns)."""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.planning import column_grid, column_kernels, column_likelihood
from companion.planning.column_entropy import (
    boers_columns,
    column_entropies,
    reference_rule,
    same_columns,
)
from companion.planning.column_likelihood import CameraColumns
from companion.tracking.entropy import GridQuadrature, boers
from companion.tracking.particles import ParticleSet, normalize_log_weights

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "planner_entropy.py"
_SPEC = importlib.util.spec_from_file_location("planner_entropy_bench", _PATH)
bench = importlib.util.module_from_spec(_SPEC)
sys.modules[_SPEC.name] = bench  # (dataclasses look their module up)
_SPEC.loader.exec_module(bench)

TOLERANCE = 0.02  # nat, per column, against GridQuadrature()


@pytest.fixture(scope="module")
def planner_steps():
    """Per cloud kind: the cloud and the six horizon steps of one standard plan."""
    out = {}
    for kind in bench.KINDS:
        cloud = bench.build_cloud(kind, 500, 0)
        out[kind] = (cloud, bench.planner_steps(cloud, 0))
    return out


def _batched(step, motion):
    lik = CameraColumns(step.sensors, step.group, step.z)
    return column_entropies(
        step.x_prev, step.x, step.prior_lw, step.parent, step.ll, motion, 1.0, lik, step.log_mix
    )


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
        got = _batched(step, cloud.motion)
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
        got = _batched(step, cloud.motion)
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
            ref = _batched(step, cloud.motion)
            monkeypatch.setattr(column_grid, "BACKEND", "compiled")
            got = _batched(step, cloud.motion)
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
