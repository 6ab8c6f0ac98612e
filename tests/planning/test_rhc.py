"""Receding-horizon planner: candidates, fast vs faithful agreement, batched parts vs references."""

import math

import numpy as np
import pytest

from camera.geometry import CameraModel, Pose
from companion.planning.candidates import candidate_controls
from companion.planning.mixture import log_mixture
from companion.planning.pl_entropy import (
    entropy_columns,
    triangle_xlogx,
    triangle_xlogx_reference,
    triangulate,
)
from companion.planning.platform import CoordinatedTurn, PlatformState
from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig
from companion.planning.scoring import cost_statistics
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.motion import RandomWalk

CAM = CameraModel(640, 480, hfov_rad=math.radians(24.0))
SENSOR = CameraSensor(CAM)
MOTION = RandomWalk(var_per_s=5.0)
STATE = PlatformState(0.0, 0.0, 0.0, 20.0, 150.0)


def test_candidates_hold_each_rate_for_nc_steps():
    c = candidate_controls(0.2, 5, 3, 6)
    assert c.shape == (25, 6)
    assert np.allclose(c[:, 0], c[:, 2]) and np.allclose(c[:, 3], c[:, 5])
    assert set(np.round(c[:, 0], 6)) == {-0.2, -0.1, 0.0, 0.1, 0.2}
    short = candidate_controls(0.2, 5, 2, 4)  # Simulation 3: [u1 u1 u2 u2]
    assert short.shape == (25, 4) and np.allclose(short[:, 0], short[:, 1])
    assert candidate_controls(0.2, 5, 1, 1).shape == (5, 1)


def test_cost_bound_is_three_sigma_over_sqrt_n_minus_one():
    costs = np.array([[1.0, 2.0, 3.0, 4.0]])
    mean, bound = cost_statistics(costs)
    assert mean[0] == 2.5
    assert bound[0] == pytest.approx(3 * np.std([1, 2, 3, 4]) / math.sqrt(3))


@pytest.mark.parametrize(
    "vals",
    [
        (0.3, 0.5, 0.9),
        (0.5, 0.5, 0.9),
        (0, 0, 0.7),
        (0.4, 0.41, 0.42),
        (0.2, 0.2 + 1e-7, 0.9),
        (0, 1e-5, 1),
        (1, 1, 1),
        (0.9, 0.0, 0.9),
    ],
)
def test_triangle_integral_matches_quadrature(vals):
    got = triangle_xlogx(np.array([vals[0]]), np.array([vals[1]]), np.array([vals[2]]))[0]
    assert got == pytest.approx(triangle_xlogx_reference(*vals), abs=1e-10)


def test_piecewise_linear_entropy_of_uniform_square_and_batching():
    rng = np.random.default_rng(0)
    g = np.linspace(0, 100, 41)
    pts = np.array(np.meshgrid(g, g)).reshape(2, -1).T + rng.normal(0, 0.01, (len(g) ** 2, 2))
    tri = triangulate(pts, 3.0)
    h = entropy_columns(tri, np.zeros((len(pts), 1)))[0]
    # flat inside, linear fall to zero over a 3 m rim: between the square's and the rim's log-area
    assert math.log(100.0**2) < h < math.log(106.0**2)
    # virtual points only outside: none within 3 m of a particle, none deep inside the square
    v = tri.points[tri.n_real :]
    assert len(v) > 0 and not np.any(np.all((v > 1.0) & (v < 99.0), axis=1))
    cols = rng.normal(0, 1, (len(pts), 5))
    cols[::3, 1] = -np.inf  # zero values inside
    batch = entropy_columns(tri, cols)
    single = [entropy_columns(tri, cols[:, k])[0] for k in range(5)]
    assert np.allclose(batch, single)


@pytest.mark.parametrize("spread_m", [3.0, 40.0])  # dense and truncated (sparse) paths
def test_fast_mixture_matches_motion_reference(spread_m):
    rng = np.random.default_rng(1)
    x_old = rng.normal(0, spread_m, (300, 2))
    x_new = MOTION.sample(x_old, 1.0, rng)
    lw = rng.normal(0, 2, (300, 3))
    fast = log_mixture(x_new, x_old, lw, 1.0, MOTION)  # the planner's default: float32, binned
    for k in range(3):
        ref = MOTION.mixture_log_density(x_new, x_old, lw[:, k], 1.0, method="exact")
        assert np.allclose(fast[:, k], ref, atol=1e-5)


def _fast_and_faithful(sensor, pts, controls, cfg, seed):
    """Algorithm 1's mean costs with their 3-sigma bounds, the same for 12 independent fast-mode
    plans, and the faithful evaluation."""
    n = len(pts)
    faithful = RecedingHorizonPlanner(
        CoordinatedTurn(0.2), MOTION, sensor, RhcConfig(mode="faithful", **cfg)
    )
    ev = faithful.evaluate(STATE, pts, np.zeros(n), controls, np.random.default_rng(seed), 40)
    m_ref, b_ref = cost_statistics(ev.costs)
    fast = RecedingHorizonPlanner(CoordinatedTurn(0.2), MOTION, sensor, RhcConfig(**cfg))
    reps = np.array(
        [
            fast.evaluate(
                STATE, pts, np.zeros(n), controls, np.random.default_rng(seed + 10 + r), 20
            ).costs.mean(axis=1)
            for r in range(12)
        ]
    )
    b_fast = 3.0 * reps.std(axis=0) / math.sqrt(len(reps) - 1)
    return m_ref, b_ref, reps.mean(axis=0), b_fast, ev


@pytest.mark.parametrize("spread", [6.0, 15.0])
def test_fast_agrees_with_faithful_within_bounds(spread):
    """Same expected cost: fast-mode replicas (independent plans) against Algorithm 1."""
    pts = np.random.default_rng(2).normal([45.0, 0.0], [spread, spread], (150, 2))
    controls = np.array([[0.2] * 3, [0.0] * 3, [-0.2] * 3])
    cfg = {"horizon_steps": 3, "n_c": 3, "n_u": 3}
    m_ref, b_ref, m_fast, b_fast, _ = _fast_and_faithful(SENSOR, pts, controls, cfg, 3)
    assert np.all(np.abs(m_fast - m_ref) <= b_fast + b_ref)
    # and both rank the straight-ahead candidate (target in view) cheapest
    assert np.argmin(m_ref) == np.argmin(m_fast) == 1


AZIMUTH = CameraSensor(CAM, measurement="azimuth")


@pytest.mark.parametrize("spread", [6.0, 15.0])
def test_fast_agrees_with_faithful_within_bounds_azimuth_sensor(spread):
    """The same agreement with the bearing-only (one-angle) sensor of Simulation 3, on a 0.5 s
    step and the [u1 u1 u2 u2] form, with samples of (S, 1) observations."""
    pts = np.random.default_rng(4).normal([35.0, 0.0], [spread, spread], (150, 2))
    controls = np.array([[0.2, 0.2, -0.2, -0.2], [0.0] * 4, [-0.2, -0.2, 0.2, 0.2]])
    cfg = {"horizon_steps": 4, "n_c": 2, "n_u": 3, "dt_s": 0.5}
    m_ref, b_ref, m_fast, b_fast, ev = _fast_and_faithful(AZIMUTH, pts, controls, cfg, 5)
    assert ev.detected.any() and not ev.detected.all()  # sees the target in some samples
    assert np.all(np.abs(m_fast - m_ref) <= b_fast + b_ref)
    assert np.argmin(m_ref) == np.argmin(m_fast) == 1


def test_azimuth_plan_is_finite_and_sees_the_target():
    """A full Simulation 3 plan (25 candidates) with the one-angle sensor: finite statistics, and
    the candidates that keep the cloud ahead see it."""
    rng = np.random.default_rng(6)
    pts = rng.normal([35.0, 0.0], 8.0, (200, 2))
    cfg = RhcConfig(n_c=2, horizon_steps=4, dt_s=0.5, n_samples=10)
    planner = RecedingHorizonPlanner(CoordinatedTurn(0.2), MOTION, AZIMUTH, cfg)
    plan = planner.plan(STATE, pts, np.zeros(200), np.random.default_rng(7))
    assert plan.cost_mean.shape == (25,) and np.all(np.isfinite(plan.cost_mean))
    assert np.all(np.isfinite(plan.cost_bound)) and plan.p_detect.max() > 0.5
    assert np.all(np.isfinite(plan.step_entropy_mean))


def test_plan_reports_statistics_and_prefers_keeping_target_in_view():
    rng = np.random.default_rng(4)
    pts = rng.normal([60.0, 60.0], [5.0, 5.0], (300, 2))  # ahead and to the right
    planner = RecedingHorizonPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, RhcConfig())
    plan = planner.plan(STATE, pts, np.zeros(300), np.random.default_rng(5))
    assert plan.controls.shape == (25, 6) and plan.cost_mean.shape == (25,)
    assert np.all(plan.cost_bound >= 0) and np.all((plan.p_detect >= 0) & (plan.p_detect <= 1))
    assert plan.best == int(np.argmin(plan.cost_mean))
    # flying straight on never sees the target; the plan swings the footprint onto it
    straight = int(np.flatnonzero(np.all(plan.controls == 0.0, axis=1))[0])
    assert plan.p_detect[straight] == 0.0
    assert plan.p_detect[plan.best] >= 0.5
    assert plan.cost_mean[plan.best] + plan.cost_bound[plan.best] < plan.cost_mean[straight]
    again = planner.plan(STATE, pts, np.zeros(300), np.random.default_rng(5))
    assert np.array_equal(again.cost_mean, plan.cost_mean)  # same seed, same result


def test_adaptive_sampling_adds_samples_until_separated_or_budget():
    rng = np.random.default_rng(6)
    pts = rng.uniform([-50, -50], [150, 150], (200, 2))
    cfg = RhcConfig(
        n_u=3, n_c=2, horizon_steps=2, n_samples=4, adaptive=True, max_samples=24, sample_batch=10
    )
    planner = RecedingHorizonPlanner(CoordinatedTurn(0.2), MOTION, SENSOR, cfg)
    plan = planner.plan(STATE, pts, np.zeros(200), np.random.default_rng(7))
    mean, bound = plan.cost_mean, plan.cost_bound
    order = np.argsort(mean)
    separated = mean[order[0]] + bound[order[0]] < mean[order[1]] - bound[order[1]]
    assert plan.n_samples == 24 or (separated and plan.n_samples >= 4)
    assert 4 <= plan.n_samples <= 24


@pytest.mark.parametrize("detected", [False, True])
def test_batched_entropy_equals_tracking_piecewise_linear(detected):
    from companion.tracking.entropy import log_f_at, piecewise_linear
    from companion.tracking.particles import ParticleSet

    rng = np.random.default_rng(8)
    x_old = rng.normal([40.0, 0.0], 12.0, (300, 2))
    lw = rng.normal(0, 0.5, 300)
    x = MOTION.sample(x_old, 1.0, rng)
    sensor = SENSOR.at(Pose(np.array([0.0, 0.0, -150.0]), 0.1, 0.0, 0.0))
    z = sensor.predict(x[:1]).bearing[0] + 0.01 if detected else None
    ll = sensor.log_likelihood(z, x)
    ref = piecewise_linear(ParticleSet(x_old, lw), ParticleSet(x, lw), ll, MOTION, 1.0)
    log_f = log_f_at(x, ParticleSet(x_old, lw), MOTION, 1.0, ll)  # as the estimator does
    got = entropy_columns(triangulate(x, MOTION.radius(1.0)), log_f)[0]
    assert got == pytest.approx(ref, abs=1e-9)


def test_fast_batch_equals_each_candidate_alone():
    """Batching and column sharing are exact: with the same random numbers every candidate's
    sampled costs equal those of evaluating it on its own (branching [u1 u1 u2 u2] candidates)."""
    rng = np.random.default_rng(9)
    pts = rng.normal([50.0, 10.0], [10.0, 10.0], (200, 2))
    lw = rng.normal(0.0, 0.3, 200)
    controls = candidate_controls(0.2, 3, 2, 4)
    planner = RecedingHorizonPlanner(
        CoordinatedTurn(0.2), MOTION, SENSOR, RhcConfig(n_u=3, n_c=2, horizon_steps=4, dt_s=0.5)
    )
    batch = planner.evaluate(STATE, pts, lw, controls, np.random.default_rng(11), 12)
    assert batch.detected.any() and not batch.detected.all()
    for c in range(len(controls)):
        alone = planner.evaluate(STATE, pts, lw, controls[c : c + 1], np.random.default_rng(11), 12)
        assert np.allclose(alone.step_entropy[0], batch.step_entropy[c], atol=1e-5)
        assert np.array_equal(alone.detected[0], batch.detected[c])


def test_compiled_entropy_backend_equals_numpy_reference():
    from companion.planning import pl_entropy

    assert pl_entropy.numba is not None  # numba is part of the test extra
    rng = np.random.default_rng(12)
    x = rng.normal(0.0, [6.0, 3.0], (400, 2))
    tri = triangulate(x, 6.7)
    lv = rng.normal(0.0, 1.0, (400, 60))
    lv[::7, ::3] = -np.inf  # zero vertex values
    lv[:, 5] = 0.0  # flat column: near-equal triples
    lv[:, 6] = 1e-9 * rng.normal(size=400)
    lv[:, 7] = -np.inf  # no mass
    lv[200:, 8] = -700.0 + 1e-3 * rng.normal(size=200)  # tiny (clipped-kernel) values
    ref = entropy_columns(tri, lv, backend="numpy")
    got = entropy_columns(tri, lv, backend="compiled")
    assert np.isnan(ref[7]) and np.isnan(got[7])
    assert np.allclose(got, ref, atol=1e-10, equal_nan=True)


def test_compiled_kernel_exponents_equal_numpy_reference():
    from companion.planning import kernels32, mixture

    assert kernels32.COMPILED  # numba is part of the test extra
    rng = np.random.default_rng(13)
    x = rng.normal(0.0, 20.0, (70, 2))
    means = rng.normal(0.0, 20.0, (90, 2))
    got, ref = np.empty((70, 90), np.float32), np.empty((70, 90), np.float32)
    gmax, rmax = np.empty(70), np.empty(70)
    kernels32.kernel_exponents32(x, means, 0.1, mixture.F32_EXP_CLIP, got, gmax)
    kernels32.kernel_exponents32_numpy(x, means, 0.1, mixture.F32_EXP_CLIP, ref, rmax)
    assert np.isneginf(ref).any() and np.isfinite(ref).any()  # both sides of the clip
    assert np.array_equal(np.isneginf(got), np.isneginf(ref))
    fin = np.isfinite(ref)
    assert np.allclose(got[fin], ref[fin], atol=1e-5) and np.allclose(gmax, rmax)


@pytest.mark.parametrize("product", ["compiled", "blas"])
@pytest.mark.parametrize("spread_m", [3.0, 12.0])  # both dense
def test_float32_mixture_matches_exact_where_it_matters(spread_m, product, monkeypatch):
    """The float32 kernel against the float64 one: within 1e-5 in log wherever the value is within
    exp(-25) of the column's largest (the weights of the entropy); negligible or 0 below. Both
    float32 products: the compiled loop (small problems) and BLAS."""
    from companion.planning import mixture

    monkeypatch.setattr(mixture, "SMALL_PRODUCT", 1 << 40 if product == "compiled" else 0)
    monkeypatch.setattr(mixture, "DENSE32_BLOCK", 1 << 14)  # several row blocks
    rng = np.random.default_rng(14)
    x_old = rng.normal(0, spread_m, (600, 2))
    x_new = MOTION.sample(x_old, 1.0, rng)
    lw = np.column_stack(
        [
            rng.normal(0, 2, 600),
            -0.5 * (np.hypot(x_old[:, 0] - spread_m, x_old[:, 1]) / 0.5) ** 2,  # concentrated
            np.where(np.arange(600) < 5, 0.0, -60.0),  # five particles carry it all
        ]
    )
    exact = log_mixture(x_new, x_old, lw, 1.0, MOTION, "exact")
    fast = log_mixture(x_new, x_old, lw, 1.0, MOTION, "float32")
    assert np.all(np.isfinite(exact))
    near = exact >= exact.max(axis=0)[None, :] - 25.0
    assert np.count_nonzero(~near) > 0
    assert np.allclose(fast[near], exact[near], atol=1e-5, rtol=0.0)
    far = ~near
    assert np.all(fast[far] <= exact.max(axis=0)[None, :].repeat(600, 0)[far] - 24.0)


@pytest.mark.parametrize("cloud", ["spread", "tight"])
def test_float32_plan_entropies_match_exact_path(cloud):
    """The whole fast plan with the float32 mixture against the exact (float64) mixture, the same
    random numbers: every sampled step entropy within 1e-6 nats, detections identical."""
    rng = np.random.default_rng(15)
    n = 400
    if cloud == "spread":
        pts = rng.uniform([-100.0, -100.0], [150.0, 150.0], (n, 2))
    else:
        pts = rng.normal([60.0, 40.0], [6.0, 3.0], (n, 2))
    lw = rng.normal(0.0, 0.3, n)
    cfg = {"n_u": 3, "n_c": 2, "horizon_steps": 4}
    evs = [
        RecedingHorizonPlanner(
            CoordinatedTurn(0.2), MOTION, SENSOR, RhcConfig(mixture=m, **cfg)
        ).evaluate(STATE, pts, lw, candidate_controls(0.2, 3, 2, 4), np.random.default_rng(16), 16)
        for m in ("float32", "exact")
    ]
    assert evs[1].detected.any()
    assert np.array_equal(evs[0].detected, evs[1].detected)
    assert np.all(np.isfinite(evs[1].step_entropy))
    assert np.allclose(evs[0].step_entropy, evs[1].step_entropy, atol=1e-6, rtol=0.0)


def test_mixture_option_is_validated():
    with pytest.raises(ValueError, match="mixture"):
        RhcConfig(mixture="float16")


def test_intercept_tie_break_turns_back_toward_a_target_left_behind():
    """After an overflight the target is behind, out of every candidate's reach: all tie. The
    intercept tie-break starts the turn back at once (full rate); the distance one flies on
    (the straight candidate ends nearest the target's predicted position 6 s on)."""
    rng = np.random.default_rng(2)
    pts = rng.normal([-50.0, 0.0], 3.0, (300, 2))  # 50 m behind the aircraft heading north
    track = RoadLike(np.array([15.0, 0.0]))  # the target drives north too, at 15 m/s
    chosen = {}
    for tie in ("distance", "intercept"):
        planner = RecedingHorizonPlanner(
            CoordinatedTurn(0.2), track, SENSOR, RhcConfig(tie_break=tie)
        )
        plan = planner.plan(STATE, pts, np.zeros(300), np.random.default_rng(3))
        straight = int(np.flatnonzero(np.all(plan.controls == 0.0, axis=1))[0])
        assert plan.p_detect[straight] == 0.0 and plan.p_detect[plan.best] == 0.0
        chosen[tie] = plan.controls[plan.best]

    assert abs(chosen["intercept"][0]) == pytest.approx(0.2)
    assert chosen["distance"][0] == 0.0


class RoadLike(RandomWalk):
    """A random walk with a constant drift: a target driving on a straight road."""

    def __init__(self, velocity_ne: np.ndarray) -> None:
        super().__init__(var_per_s=1.0)
        self.velocity = np.asarray(velocity_ne, float)

    def components(self, x_old, dt):
        x, lw, parent = super().components(x_old, dt)
        return x + self.velocity * dt, lw, parent


def test_components_memo_samples_as_the_motion_model_and_computes_once():
    from companion.tracking.motion import ComponentsMemo, RoadMotion
    from infotrack.roads import Road, RoadNetwork

    road = RoadNetwork([Road(np.array([[-100.0, -80.0], [50.0, 60.0]]), direction="both")])
    motion = RoadMotion(road, 15.0, 5.0)
    calls = []

    class Counting(RoadMotion):
        def components(self, x_old, dt):
            calls.append(len(x_old))
            return super().components(x_old, dt)

    counted = Counting(road, 15.0, 5.0)
    memo = ComponentsMemo.wrap(counted)
    x = np.random.default_rng(17).normal([0.0, 0.0], 20.0, (300, 2))
    ref = motion.sample(x, 1.0, np.random.default_rng(18))
    got = memo.sample(x, 1.0, np.random.default_rng(18))
    assert np.array_equal(got, ref)
    for a, b in zip(memo.components(x, 1.0), motion.components(x, 1.0), strict=True):
        assert np.array_equal(a, b)
    assert calls == [300]  # sampled and asked again: computed once
    memo.components(x.copy(), 1.0)  # other memory: computed again
    memo.components(x, 0.5)  # other dt: computed again
    assert calls == [300, 300, 300]
    assert memo.radius(1.0) == motion.radius(1.0)  # the rest is the model's
