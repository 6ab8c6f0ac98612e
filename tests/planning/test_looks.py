"""K looks per horizon step: the planner's sensor is the camera that will fly (issue 17)."""

import math

import numpy as np
import pytest

from camera.geometry import CameraModel, Pose
from camera.gimbal import GimbalSpec
from companion.planning.gimbal_model import GimbalPlanModel
from companion.planning.looks import LookBatch, looks_log_likelihood
from companion.planning.platform import CoordinatedTurn, PlatformState
from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig
from companion.tracking.camera_sensor import N_UNIFORMS, CameraSensor
from companion.tracking.filter import ParticleFilter
from companion.tracking.motion import RandomWalk
from companion.tracking.particles import ParticleSet, normalize_log_weights
from tests.planning.agreement import fast_against_faithful

CAM = CameraModel(640, 480, hfov_rad=math.radians(24.0))
SENSOR = CameraSensor(CAM)
MOTION = RandomWalk(var_per_s=5.0)
STATE = PlatformState(0.0, 0.0, 0.0, 20.0, 150.0)
PLATFORM = CoordinatedTurn(0.2)


def _pose(looks, ci, m):
    return Pose(
        np.array([looks.north[ci, m], looks.east[ci, m], -looks.altitude_m]),
        looks.roll[ci, m],
        0.0,
        looks.yaw[ci, m],
    )


@pytest.mark.parametrize("k_looks", [1, 4])
def test_k_looks_equal_k_sequential_filter_updates(k_looks):
    """The summed log-likelihood of a step's K looks is the update of K sequential one-look filter
    updates with the same observations; the looks see one target (a shared particle pick)."""
    rng = np.random.default_rng(3)
    x = rng.normal([30.0, 0.0], [12.0, 12.0], (300, 2))
    lw = normalize_log_weights(rng.normal(0.0, 0.5, 300))
    controls = np.array([[0.1, 0.1]])
    dt = 1.0
    looks = PLATFORM.rollout(STATE, np.repeat(controls, k_looks, axis=1), dt / k_looks)
    s_n = 12
    uniforms = rng.random((s_n, k_looks, N_UNIFORMS))
    uniforms[:, 1:, 0] = uniforms[:, :1, 0]
    normals = rng.standard_normal((s_n, k_looks, SENSOR.obs_dim))
    w = np.tile(np.exp(lw), (s_n, 1))
    x_looks = np.stack([x] * k_looks)  # a target standing still over the step
    ll, empty, zs = looks_log_likelihood(
        SENSOR, looks, 0, 1, k_looks, x_looks, w, uniforms, normals
    )
    assert zs.shape == (k_looks, s_n, SENSOR.obs_dim)
    seen = ~np.isnan(zs[:, :, 0])
    assert seen.any() and not seen.all()  # some looks see the target, some do not
    np.testing.assert_array_equal(empty, ~seen.any(axis=0))
    for s in range(s_n):
        pf = ParticleFilter(MOTION, ParticleSet(x, lw), np.random.default_rng(0))
        for j in range(k_looks):
            z = zs[j, s]
            sensor = SENSOR.at(_pose(looks, 0, 1 * k_looks + j))
            pf.update(sensor, None if np.isnan(z[0]) else z)
        np.testing.assert_allclose(
            np.exp(pf.particles.log_weights),
            np.exp(normalize_log_weights(lw + ll[s])),
            rtol=1e-9,
            atol=1e-15,
        )
    # one target per sample: with no bearing noise every detecting look reads the same particle
    zero = looks_log_likelihood(SENSOR, looks, 0, 1, k_looks, x_looks, w, uniforms, 0.0 * normals)[
        2
    ]
    for s in range(s_n):
        hits = [j for j in range(k_looks) if not np.isnan(zero[j, s, 0])]
        picked = set()
        for j in hits:
            pred = SENSOR.at(_pose(looks, 0, k_looks + j)).predict(x)
            d = np.linalg.norm(pred.bearing - zero[j, s][None, :], axis=1)
            picked.add(int(np.argmin(d)))
        assert len(picked) <= 1


def test_moving_target_looks_sum_each_looks_likelihood_where_the_particles_are():
    """With the particles moving between looks, each look's likelihood is taken at the
    particles' positions at that look, and a detection reads the picked particle there."""
    rng = np.random.default_rng(4)
    kl, s_n = 3, 10
    x_looks = rng.normal([30.0, 0.0], [10.0, 10.0], (1, 200, 2)) + np.cumsum(
        rng.normal(0.0, 2.0, (kl, 200, 2)), axis=0
    )
    looks = PLATFORM.rollout(STATE, np.repeat(np.array([[0.0]]), kl, axis=1), 1.0 / kl)
    uniforms = rng.random((s_n, kl, N_UNIFORMS))
    uniforms[:, 1:, 0] = uniforms[:, :1, 0]
    w = np.full((s_n, 200), 1.0 / 200)
    normals = np.zeros((s_n, kl, 2))
    ll, _, zs = looks_log_likelihood(SENSOR, looks, 0, 0, kl, x_looks, w, uniforms, normals)
    want = np.zeros((s_n, 200))
    for j in range(kl):
        sensor = SENSOR.at(_pose(looks, 0, j))
        pred = sensor.predict(x_looks[j])
        for s in range(s_n):
            z = zs[j, s]
            want[s] += sensor.log_likelihood(None if np.isnan(z[0]) else z, x_looks[j])
            if not np.isnan(z[0]):  # noise-free: the bearing of one particle at look j
                assert np.min(np.linalg.norm(pred.bearing - z, axis=1)) < 1e-12
    np.testing.assert_allclose(ll, want)


def test_looks_are_poses_along_the_step_ending_at_its_end():
    """K looks of a step are at the sub-step poses, the last at the one-look pose."""
    controls = np.array([[0.2, 0.2, -0.1]])
    one = PLATFORM.rollout(STATE, controls, 1.0)
    five = PLATFORM.rollout(STATE, np.repeat(controls, 5, axis=1), 0.2)
    np.testing.assert_allclose(five.north[:, 4::5], one.north, atol=1e-9)
    np.testing.assert_allclose(five.east[:, 4::5], one.east, atol=1e-9)
    assert not np.allclose(five.north[:, 0::5], one.north)


def _fast_against_faithful(
    cfg: dict, faithful_samples: int, replicas: int, per_step: float = 0.0
) -> None:
    """Fast-mode replicas (independent plans) against Algorithm 1 on one tracked cloud: the same
    expected cost within the two 3-sigma bounds (and ``per_step`` nats a step), and both rank
    straight ahead cheapest."""
    pts = np.random.default_rng(2).normal([45.0, 0.0], [8.0, 8.0], (150, 2))
    controls = np.array([[0.2] * 3, [0.0] * 3, [-0.2] * 3])
    a = fast_against_faithful(
        PLATFORM, MOTION, SENSOR, cfg, STATE, pts, controls, faithful_samples, replicas
    )
    assert np.all(np.isfinite(a.replicas))
    slack = per_step * cfg["horizon_steps"]
    assert np.all(np.abs(a.m_fast - a.m_ref) <= a.b_fast + a.b_ref + slack)
    assert np.argmin(a.m_ref) == np.argmin(a.m_fast) == 1


def test_fast_agrees_with_faithful_with_k_looks():
    """Same expected cost with 3 looks per step (the paper's estimator)."""
    _fast_against_faithful({"horizon_steps": 3, "n_c": 3, "n_u": 3, "frames_per_step": 3}, 40, 12)


def test_more_looks_predict_less_entropy_when_the_target_is_in_view():
    """Three looks at a target in view tell more than one: lower expected cost, same candidates."""
    pts = np.random.default_rng(5).normal([40.0, 0.0], [6.0, 6.0], (300, 2))
    costs = {}
    for k in (1, 3):
        planner = RecedingHorizonPlanner(
            PLATFORM, MOTION, SENSOR, RhcConfig(n_u=3, n_c=3, horizon_steps=3, frames_per_step=k)
        )
        costs[k] = planner.plan(STATE, pts, np.zeros(300), np.random.default_rng(1)).cost_mean
    assert costs[3][1] < costs[1][1] - 0.3


def test_frames_per_step_is_validated():
    with pytest.raises(ValueError, match="frames_per_step"):
        RhcConfig(frames_per_step=0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"detection_range_m": (120.0, 260.0)},
        # the gimbal's footprint reaches past the detection range: P_miss 1 inside it
        {"detection_range_m": (100.0, 215.0)},
        {"attitude_sigma_rad": 0.02},
        {"false_alarm_prob": 0.2},
        {"false_alarm_prob": 0.05, "detection_range_m": (120.0, 260.0)},
        # a far tail: the odd detection out to 240 m
        {"detection_range_m": (100.0, 170.0), "detection_tail": (0.05, 240.0)},
    ],
)
@pytest.mark.parametrize("stabilise", ["none", "level", "gimbal"])
def test_batched_looks_equal_the_reference(kwargs, stabilise):
    """The batched looks (array geometry, Gaussian sums as matrix products) give the reference's
    observations, empties and log-likelihoods for every candidate of a step; "gimbal": on a
    gimbal camera pointed at a cloud off to the side (``RhcConfig.pointing`` look-at)."""
    gimbal = GimbalSpec() if stabilise == "gimbal" else None
    level = "none" if gimbal else stabilise
    cam = CameraModel(640, 480, hfov_rad=math.radians(30.0), stabilise=level, gimbal=gimbal)
    sensor = CameraSensor(cam, **kwargs)
    assert LookBatch.supported(sensor)
    rng = np.random.default_rng(11)
    centre = [35.0, 5.0] if gimbal is None else [60.0, 140.0]
    x = rng.normal(centre, [15.0, 15.0], (400, 2))
    w = rng.random((16, 400))
    w /= w.sum(axis=1, keepdims=True)
    controls = np.array([[0.2, 0.2], [0.0, 0.0], [-0.15, 0.1]])
    kl = 5
    looks = PLATFORM.rollout(STATE, np.repeat(controls, kl, axis=1), 1.0 / kl)
    if gimbal is not None:
        model = GimbalPlanModel.of(sensor, 30.0, planned=False)
        looks, _ = model.point(STATE, x, np.full(400, 1 / 400), looks, kl, 1.0, MOTION, sensor)
    uniforms = rng.random((16, kl, N_UNIFORMS))
    uniforms[:, 1:, 0] = uniforms[:, :1, 0]
    normals = rng.standard_normal((16, kl, 2))
    x_looks = x[None, :, :] + np.cumsum(rng.normal(0.0, 0.6, (kl, 400, 2)), axis=0)
    batch = LookBatch(sensor, looks, np.arange(3), 1, kl, x_looks)
    seen = 0
    for ci, (j0, j1) in zip(range(3), [(0, kl), (0, kl - 1), (kl - 1, kl)], strict=True):
        ref = looks_log_likelihood(sensor, looks, ci, 1, kl, x_looks, w, uniforms, normals, j0, j1)
        got = batch.log_likelihood(ci, w, uniforms, normals, j0, j1)
        assert got[2].shape == (j1 - j0, 16, 2)
        np.testing.assert_array_equal(got[1], ref[1])
        np.testing.assert_allclose(got[2], ref[2], rtol=0, atol=1e-12, equal_nan=True)
        finite = np.isfinite(ref[0])
        np.testing.assert_array_equal(np.isfinite(got[0]), finite)
        np.testing.assert_allclose(got[0][finite], ref[0][finite], rtol=1e-9, atol=1e-8)
        seen += int((~ref[1]).sum())
    assert seen > 0


def test_unsupported_sensors_use_the_reference():
    assert not LookBatch.supported(CameraSensor(CAM, measurement="azimuth"))
    assert not LookBatch.supported(CameraSensor(CAM, p_miss=0.0))


def test_compiled_clutter_terms_equal_the_numpy_reference():
    pytest.importorskip("numba")
    from companion.planning import looks

    rng = np.random.default_rng(8)
    k, n, s_n = 4, 300, 10
    inside = rng.random((k, n)) < 0.6
    bearing = rng.normal(0.0, 0.2, (k, n, 2))
    z = rng.normal(0.0, 0.2, (s_n, k, 2))
    seen = rng.random((s_n, k)) < 0.5
    s_i, k_i = np.nonzero(seen)
    log_hit = np.log1p(-rng.uniform(0.1, 0.9, (k, n)))
    log_miss_fa = np.log(rng.uniform(0.1, 0.9, (k, n))) - 3.0
    outs = [np.zeros((s_n, n)), np.zeros((s_n, n))]
    args = (s_i, k_i, z, inside, bearing, log_hit, log_miss_fa, 0.04, -4.3, -3.2)
    looks.clutter_terms_numpy(*args, outs[0])
    looks._clutter_terms(*args, outs[1])
    assert np.abs(outs[0]).max() > 1.0
    np.testing.assert_allclose(outs[1], outs[0], rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("k_looks", [1, 3])
def test_fast_quadrature_agrees_with_faithful_quadrature(k_looks):
    """The batched default estimator in the fast planner (``estimator="quadrature"``) and
    Algorithm 1 with ``tracking.entropy.GridQuadrature`` estimate the same expected cost, up to
    0.1 nat a step: Algorithm 1 resamples every step and the fast mode keeps weights, and the
    grid estimator reads a resampled set 0.06-0.09 nat a step higher here (the paper's estimator
    agrees within the bounds alone, above)."""
    cfg = {"horizon_steps": 3, "n_c": 3, "n_u": 3, "frames_per_step": k_looks}
    _fast_against_faithful({**cfg, "estimator": "quadrature"}, 30, 10, per_step=0.1)
