"""Truth target motion (eq. 16): speed along roads, random-walk variance, determinism, scripts."""

import math

import numpy as np
import pytest

from flightsim.scenario import TargetConfig
from flightsim.world import TargetMotion
from infotrack.roads import Road, RoadNetwork


def config(**kw):
    base = dict(
        start_ne=(0.0, 0.0),
        motion="road",
        v_nom_mps=15.0,
        random_var_m2_per_s=5.0,
        dt_s=1.0,
        script=None,
    )
    base.update(kw)
    return TargetConfig(**base)


def straight(direction="forward"):
    return RoadNetwork([Road(np.array([[0.0, 0.0], [50_000.0, 0.0]]), False, direction)], 10.0)


def path(motion, n, seed=0):
    motion.reset(np.random.default_rng(seed))
    dt = motion.config.dt_s
    return np.array([motion.at(k * dt).position_ne for k in range(n + 1)])


def test_mean_speed_on_a_road_is_v_nom():
    m = TargetMotion(straight(), config())
    p = path(m, 1000)
    speed = (p[-1, 0] - p[0, 0]) / 1000.0
    # along-road noise: sqrt(5 * 1000) / 1000 = 0.07 m/s standard error
    assert speed == pytest.approx(15.0, abs=0.3)
    assert np.max(np.abs(p[:, 1])) < 10.0  # stays on the road: the mean is the road centreline
    assert all(m.at(k + 0.5).on_road for k in range(10))
    assert m.at(3.5).heading_rad == pytest.approx(0.0)


def test_backward_road_and_both_directions_from_the_seed():
    m = TargetMotion(straight("backward"), config(start_ne=(20_000.0, 0.0)))
    p = path(m, 100)
    assert (p[-1, 0] - p[0, 0]) / 100 == pytest.approx(-15.0, abs=1.0)
    both = TargetMotion(straight("both"), config(start_ne=(20_000.0, 0.0)))
    signs = set()
    for seed in range(12):
        both.reset(np.random.default_rng(seed))
        signs.add(both.road_sign(0))
        p1 = path(both, 20, seed)
        p2 = path(both, 20, seed)
        assert np.array_equal(p1, p2)
    assert signs == {-1.0, 1.0}


@pytest.mark.parametrize("dt", [1.0, 0.5])
def test_random_walk_variance_as_configured(dt):
    m = TargetMotion(
        RoadNetwork([]), config(motion="random_walk", dt_s=dt, random_var_m2_per_s=5.0)
    )
    p = path(m, 4000, seed=1)
    inc = np.diff(p, axis=0)
    var = inc.var(axis=0, ddof=1)
    # variance q dt per axis; the sample variance of 4000 has a 2.2 % standard error
    assert var == pytest.approx([5.0 * dt, 5.0 * dt], rel=0.1)
    assert np.abs(inc.mean(axis=0)).max() < 4 * math.sqrt(5.0 * dt / 4000)


def test_same_seed_same_truth_and_interpolation():
    net = RoadNetwork([Road(np.array([[0.0, 0.0], [300.0, 0.0], [300.0, 300.0]]), True, "both")])
    m1, m2 = TargetMotion(net, config()), TargetMotion(net, config())
    a, b = path(m1, 50, seed=5), path(m2, 50, seed=5)
    assert np.array_equal(a, b)
    c = path(m2, 50, seed=6)
    assert not np.array_equal(a, c)
    m1.reset(np.random.default_rng(5))
    mid = m1.at(10.25).position_ne
    assert mid == pytest.approx(0.75 * m1.at(10.0).position_ne + 0.25 * m1.at(11.0).position_ne)


def test_off_road_target_random_walks_without_drift():
    net = straight()
    m = TargetMotion(net, config(start_ne=(1000.0, 500.0)))  # 500 m off the road
    p = path(m, 400, seed=2)
    assert not m.at(5.0).on_road
    assert np.linalg.norm(p[-1] - p[0]) < 4 * math.sqrt(2 * 5.0 * 400)


def test_turns_around_at_a_dead_end():
    net = RoadNetwork([Road(np.array([[0.0, 0.0], [200.0, 0.0]]), False, "forward")])
    m = TargetMotion(net, config(random_var_m2_per_s=0.0))
    p = path(m, 30)
    assert p[:, 0].max() == pytest.approx(200.0, abs=15.0)
    assert p[-1, 0] < 100.0  # came back
    assert np.all((p[:, 0] >= -1e-9) & (p[:, 0] <= 200.0 + 1e-9))


def test_scripted_and_static_targets():
    script = np.array([[0.0, 0.0, 0.0], [10.0, 100.0, 0.0], [20.0, 100.0, 50.0]])
    m = TargetMotion(RoadNetwork([]), config(motion="scripted", script=script))
    m.reset(np.random.default_rng(0))
    assert m.at(5.0).position_ne == pytest.approx([50.0, 0.0])
    assert m.at(15.0).position_ne == pytest.approx([100.0, 25.0])
    assert m.at(99.0).position_ne == pytest.approx([100.0, 50.0])
    assert m.at(5.0).velocity_ne == pytest.approx([10.0, 0.0])
    assert m.at(15.0).heading_rad == pytest.approx(math.pi / 2)
    s = TargetMotion(RoadNetwork([]), config(motion="static", start_ne=(7.0, 8.0)))
    s.reset(np.random.default_rng(0))
    assert s.at(100.0).position_ne == pytest.approx([7.0, 8.0])
