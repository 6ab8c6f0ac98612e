"""Planner fast paths against their references: grid-rejected virtual points, KD-tree row minima,
the pruned float32 product, the binned (grid) mixture, and BLAS thread limiting."""

import math

import numpy as np
import pytest

from camera.geometry import CameraModel
from companion.planning import grid_mixture as gm
from companion.planning import kernels32, mixture
from companion.planning.candidates import candidate_controls
from companion.planning.pl_entropy import virtual_points
from companion.planning.platform import CoordinatedTurn, PlatformState
from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.entropy import virtual_particles
from companion.tracking.motion import RandomWalk

SENSOR = CameraSensor(CameraModel(640, 480, hfov_rad=math.radians(24.0)))
MOTION = RandomWalk(var_per_s=5.0)
STATE = PlatformState(0.0, 0.0, 0.0, 20.0, 150.0)
R = 3.0 * math.sqrt(5.0)


@pytest.mark.parametrize("spread", [[6.0, 3.0], [20.0, 20.0], [150.0, 100.0]])
def test_virtual_points_equal_tracking_reference(spread):
    rng = np.random.default_rng(21)
    x = rng.normal(0.0, spread, (3000, 2))
    x = np.vstack([x, x[:5] + np.array([2.0 * R, 0.0])])  # a few near-isolated points at the edge
    ref = virtual_particles(x, R)
    got = virtual_points(x, R)
    assert len(ref) > 0
    assert np.array_equal(got, ref)
    # a candidate exactly on a cell boundary or at distance ~r: the 1e-9 margin is respected
    pair = np.array([[0.0, 0.0], [R, 0.0]])
    assert np.array_equal(virtual_points(pair, R), virtual_particles(pair, R))


def test_kernel_exponents_given_min_equal_numpy_reference():
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(22)
    x = rng.normal(0.0, 20.0, (70, 2))
    means = rng.normal(0.0, 20.0, (90, 2))
    d_min = cKDTree(means).query(x, k=1)[0] ** 2
    got, ref = np.empty((70, 90), np.float32), np.empty((70, 90), np.float32)
    rmax = np.empty(70)
    kernels32.kernel_exponents32_given_min(x, means, 0.1, mixture.F32_EXP_CLIP, d_min, got)
    kernels32.kernel_exponents32_numpy(x, means, 0.1, mixture.F32_EXP_CLIP, ref, rmax)
    assert np.isneginf(ref).any() and np.isfinite(ref).any()
    assert np.array_equal(np.isneginf(got), np.isneginf(ref))
    fin = np.isfinite(ref)
    assert np.allclose(got[fin], ref[fin], atol=1e-5) and np.all(got[fin] <= 0.0)
    assert np.allclose(-0.1 * d_min, rmax)


@pytest.mark.parametrize("product", ["compiled", "blas"])
def test_pruned_float32_product_equals_unpruned(product, monkeypatch):
    """Skipping the (point block, component block) pairs whose kernel entries are all clipped
    gives the unpruned values (up to float32 summation order), and some pairs are skipped."""
    monkeypatch.setattr(mixture, "SMALL_PRODUCT", 1 << 40 if product == "compiled" else 0)
    monkeypatch.setattr(mixture, "PRUNE_BLOCK", 40)
    monkeypatch.setattr(mixture, "PRUNE_MIN_PAIRS", 0)
    skipped = []
    real = kernels32.kernel_exponents32_given_min

    def counting(x, means, *args):
        skipped.append(len(means))
        return real(x, means, *args)

    rng = np.random.default_rng(23)
    x_old = rng.normal(0.0, [40.0, 10.0], (900, 2))
    means, _, _ = MOTION.components(x_old, 1.0)
    x = MOTION.sample(x_old, 1.0, rng)
    w = np.exp(
        np.column_stack(
            [
                np.zeros(900),
                -0.5 * (np.hypot(x_old[:, 0] - 30.0, x_old[:, 1]) / 2.0) ** 2,
                np.where(np.arange(900) < 4, 0.0, -60.0),
            ]
        )
    )
    w = np.where(w < math.exp(mixture.EXP_FLOOR), 0.0, w)
    ref = mixture.dense_mixture32(x, means, 5.0, w, prune=False)
    monkeypatch.setattr(kernels32, "kernel_exponents32_given_min", counting)
    got = mixture.dense_mixture32(x, means, 5.0, w, prune=True)
    assert sum(skipped) < 0.8 * len(means) * len(skipped)  # blocks were pruned
    assert np.array_equal(np.isfinite(got), np.isfinite(ref))
    near = ref >= ref.max(axis=0)[None, :] - 25.0
    assert np.allclose(got[near], ref[near], atol=1e-5, rtol=0.0)


def test_grid_mixture_within_its_error_bound():
    rng = np.random.default_rng(24)
    var = 5.0
    x_old = rng.normal(0.0, [6.0, 3.0], (1500, 2))
    means = x_old + np.array([15.0, 4.0])
    x = means + rng.normal(0.0, math.sqrt(var), means.shape)
    w = np.column_stack(
        [
            np.ones(1500),
            np.exp(-0.5 * (np.hypot(x_old[:, 0] - 4.0, x_old[:, 1]) / 0.7) ** 2),
            np.where(np.arange(1500) < 3, 1.0, 0.0),
            rng.uniform(0.0, 1.0, 1500),
        ]
    )
    exact = mixture.dense_kernel(x, means, var) @ w
    for p, h in [(gm.ORDER, gm.H_RATIO), (6, 0.25), (4, 0.2)]:
        q = gm.grid_mixture(x, means, var, w, h, p)
        bound = gm.error_bound(p, h)
        err = np.abs(q - exact) / w.sum(axis=0)[None, :]
        assert np.all(q >= 0.0)
        assert err.max() <= bound
        assert err.max() > 1e-3 * bound  # the bound is not vacuous
    assert gm.error_bound() < 2e-5


def test_grid_mixture_numpy_loops_equal_compiled():
    rng = np.random.default_rng(25)
    b0, b1 = rng.integers(0, 5, 30), rng.integers(0, 6, 30)
    l0, l1 = rng.normal(size=(30, 4)), rng.normal(size=(30, 4))
    w = rng.uniform(size=(30, 3))
    g_ref, g_got = np.zeros((9, 10, 3)), np.zeros((9, 10, 3))
    gm._scatter_numpy(b0, l0, b1, l1, w, g_ref)
    gm._scatter(b0, l0, b1, l1, w, g_got)
    assert np.allclose(g_got, g_ref)
    o_ref, o_got = np.zeros((30, 3)), np.zeros((30, 3))
    gm._gather_numpy(b0, l0, b1, l1, g_ref, o_ref)
    gm._gather(b0, l0, b1, l1, g_ref, o_got)
    assert np.allclose(o_got, o_ref)


def test_binned_plan_entropies_match_exact_path(monkeypatch):
    """The whole fast plan with the binned mixture forced at every step against the exact (float64)
    mixture, the same random numbers: every sampled step entropy within 1e-6 nats."""
    monkeypatch.setattr(mixture, "binned_is_cheaper", lambda *a: True)
    used = []
    real = mixture.binned_log_mixture
    monkeypatch.setattr(mixture, "binned_log_mixture", lambda *a: used.append(1) or real(*a))
    rng = np.random.default_rng(15)
    pts = rng.normal([60.0, 40.0], [6.0, 3.0], (400, 2))
    lw = rng.normal(0.0, 0.3, 400)
    cfg = {"n_u": 3, "n_c": 2, "horizon_steps": 4}
    evs = [
        RecedingHorizonPlanner(
            CoordinatedTurn(0.2), MOTION, SENSOR, RhcConfig(**cfg, **kw)
        ).evaluate(STATE, pts, lw, candidate_controls(0.2, 3, 2, 4), np.random.default_rng(16), 16)
        for kw in ({}, {"mixture": "exact"})
    ]
    assert len(used) == 4
    assert evs[1].detected.any()
    assert np.array_equal(evs[0].detected, evs[1].detected)
    assert np.all(np.isfinite(evs[0].step_entropy))
    assert np.allclose(evs[0].step_entropy, evs[1].step_entropy, atol=1e-6, rtol=0.0)


def test_binned_cost_model_keeps_small_clouds_dense():
    rng = np.random.default_rng(26)
    tight = rng.normal(0.0, [6.0, 3.0], (500, 2))
    assert not mixture.binned_is_cheaper(tight, tight, 5.0, 200)
    big = rng.normal(0.0, [6.0, 3.0], (5000, 2))
    assert mixture.binned_is_cheaper(big, big, 5.0, 20)


def test_blas_thread_limit_gives_the_same_plan():
    rng = np.random.default_rng(27)
    pts = rng.normal([60.0, 40.0], [6.0, 3.0], (300, 2))
    lw = np.zeros(300)
    cfg = {"n_u": 3, "n_c": 2, "horizon_steps": 3}
    evs = [
        RecedingHorizonPlanner(
            CoordinatedTurn(0.2), MOTION, SENSOR, RhcConfig(blas_threads=t, **cfg)
        ).evaluate(STATE, pts, lw, candidate_controls(0.2, 3, 2, 3), np.random.default_rng(5), 8)
        for t in (None, 1)
    ]
    assert np.allclose(evs[0].step_entropy, evs[1].step_entropy, atol=1e-9, rtol=0.0)
    with pytest.raises(ValueError, match="blas_threads"):
        RhcConfig(blas_threads=0)


def _pairs_within_reach_roll(x, means, reach):
    """The earlier np.roll form of ``mixture.pairs_within_reach`` (reference)."""
    lo = np.minimum(x.min(axis=0), means.min(axis=0))
    ix = np.floor((x - lo) / reach).astype(np.int64)
    im = np.floor((means - lo) / reach).astype(np.int64)
    shape = np.maximum(ix.max(axis=0), im.max(axis=0)) + 3
    if float(np.prod(shape)) > 4.0 * (len(x) + len(means)):
        return 0.0
    grid = np.zeros(tuple(shape))
    np.add.at(grid, (im[:, 0] + 1, im[:, 1] + 1), 1.0)
    near = sum(
        np.roll(np.roll(grid, di, axis=0), dj, axis=1) for di in (-1, 0, 1) for dj in (-1, 0, 1)
    )
    return float(near[ix[:, 0] + 1, ix[:, 1] + 1].sum())


@pytest.mark.parametrize("size", [[300.0, 200.0], [30.0, 20.0], [6.0, 3.0]])
def test_pair_count_equals_roll_reference(size):
    rng = np.random.default_rng(28)
    x = rng.uniform(0.0, 1.0, (500, 2)) * np.array(size)
    m = x + rng.normal(0.0, 2.0, x.shape)
    for reach in (5.0, 13.4):
        assert mixture.pairs_within_reach(x, m, reach) == _pairs_within_reach_roll(x, m, reach)
