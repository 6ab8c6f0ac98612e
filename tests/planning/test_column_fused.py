"""The fused compiled stages of the batched entropy (``planning.column_fused``) against the numpy
references they replace, on the planner steps of ``benchmarks/planner_entropy.py``'s three cloud
kinds (500 particles) and on hand-made cases for the paths those steps may not reach."""

import math

import numpy as np
import pytest

from companion.planning import column_entropy, column_fused, column_grid
from companion.planning.column_entropy import (
    _rule_from_stats,
    reference_rule,
    same_columns,
)
from tests.planning.column_steps import batched_entropies, bench, planner_steps_by_kind

pytestmark = pytest.mark.skipif(not column_fused.COMPILED, reason="numba is not installed")


@pytest.fixture(scope="module")
def planner_steps():
    """Per cloud kind: the cloud and the six horizon steps of one standard plan."""
    return planner_steps_by_kind()


def _set(monkeypatch, fused: str, lattice: str) -> None:
    monkeypatch.setattr(column_entropy, "FUSED", fused)
    monkeypatch.setattr(column_grid, "LATTICE", lattice)


@pytest.mark.parametrize("kind", ["spread", "tight", "road"])
def test_fused_estimator_equals_the_reference(kind, planner_steps, monkeypatch):
    """Every column of every step of a plan: the fused stages against the numpy references
    (the float32 lattice mixture) within 1e-6 nat, the same columns without mass."""
    cloud, steps = planner_steps[kind]
    checked = 0
    for step in steps:
        _set(monkeypatch, "numpy", "numpy")
        ref = batched_entropies(step, cloud.motion)
        _set(monkeypatch, "auto", "auto")
        got = batched_entropies(step, cloud.motion)
        assert np.array_equal(np.isnan(got), np.isnan(ref))
        fin = np.isfinite(ref)
        assert np.allclose(got[fin], ref[fin], atol=1e-6, rtol=0.0)
        checked += int(fin.sum())
    assert checked > 100


def test_column_stats_give_the_reference_rule(planner_steps):
    """``column_stats`` + ``_rule_from_stats`` against ``reference_rule`` on the posterior,
    with NaN and -inf likelihoods and a column without mass put in."""
    for kind in bench.KINDS:
        cloud, steps = planner_steps[kind]
        step = steps[3]
        ll = step.ll.copy()
        ll[::7, 0] = np.nan
        ll[:, 1] = -np.inf  # no mass
        ll[::3, 2] = -np.inf
        sigma = cloud.motion.sigma(1.0)
        lpost = step.prior_lw[:, step.parent] + np.where(np.isnan(ll), -np.inf, ll)
        ref = reference_rule(step.x, lpost, sigma)
        floor = math.log(column_entropy.ReferenceRule().weight_floor)
        stats = column_fused.column_stats(step.x, step.prior_lw, step.parent, ll, floor)
        got = _rule_from_stats(*stats[:4], sigma, column_entropy.ReferenceRule())
        assert np.array_equal(got[0], ref[0]) and not got[0][1]
        assert np.allclose(got[1], ref[1], rtol=1e-10, atol=0.0)
        for k in (2, 3):
            assert np.allclose(got[k], ref[k], rtol=0.0, atol=1e-8)
        assert np.array_equal(np.isfinite(stats[0]), np.any(np.isfinite(lpost), axis=0))
        assert np.array_equal(stats[4], np.any(np.isfinite(ll), axis=0))


def test_same_keys_equal_the_reference(planner_steps, monkeypatch):
    rng = np.random.default_rng(3)
    a = rng.normal(0.0, 2.0, (50, 1))
    made = np.hstack([a, a - 7.0, rng.normal(0.0, 2.0, (50, 1)), a + np.where(a < -40, 1, 0.0)])
    nan = made.copy()
    nan[4, 2] = np.nan
    cases = [made, nan, np.full((5, 2), -np.inf)]
    cases += [steps[k].prior_lw for _, steps in planner_steps.values() for k in (2, 4, 5)]
    for lw in cases:
        got = {}
        for mode in ("numpy", "fused"):
            monkeypatch.setattr(column_entropy, "FUSED", mode)
            got[mode] = same_columns(lw)
        assert np.array_equal(got["fused"], got["numpy"])
    assert got["fused"].max() > 0  # (equal columns found, not only distinct ones)
    assert same_columns(made).tolist() == [0, 0, 2, 0]


@pytest.mark.parametrize("dense", [0.0, column_fused.DENSE_FACTOR, 1e9])
@pytest.mark.parametrize("union", [0.0, column_fused.UNION_SHARE, 50.0])
def test_lattice_log_mixture_paths_equal_the_reference(dense, union, monkeypatch):
    """The fused lattice mixture (each column alone or a parent's columns on their union; the
    bands summed in loops or as products) against ``column_grid``'s float32 reference."""
    rng = np.random.default_rng(7)
    k, var, h = 400, 4.0, 1.7
    means = np.vstack([rng.normal(0.0, [6.0, 3.0], (300, 2)), rng.uniform(-60, 60, (100, 2))])
    comps = (means, rng.normal(0.0, 1.0, k), rng.integers(0, 200, k))
    prior_lw = rng.normal(0.0, 4.0, (200, 6))
    prior_lw[rng.random((200, 6)) < 0.1] = -np.inf
    cols = np.arange(12)
    parent = np.array([0, 0, 0, 1, 1, 2, 3, 3, 4, 5, 5, 5])
    i0 = rng.integers(-25, 10, (12, 2))
    i0[:3] = i0[0] + rng.integers(-2, 3, (3, 2))  # parent 0: overlapping grids
    big = np.array([17, 13])
    monkeypatch.setattr(column_fused, "DENSE_FACTOR", dense)
    monkeypatch.setattr(column_fused, "UNION_SHARE", union)
    args = (cols, i0, big, h, comps, prior_lw, parent, var)
    monkeypatch.setattr(column_grid, "LATTICE", "numpy")
    ref = column_grid._lattice_mixture(*args)
    monkeypatch.setattr(column_grid, "LATTICE", "fused")
    got = column_grid._lattice_mixture(*args)
    fin = np.isfinite(ref)
    assert fin.mean() > 0.5 and np.array_equal(np.isfinite(got), fin)
    assert np.allclose(got[fin], ref[fin], atol=1e-5, rtol=0.0)
