"""Platform model (eq. 17) and proportional controller."""

import numpy as np
import pytest

from companion.planning.platform import (
    CoordinatedTurn,
    PlatformState,
    arc_step,
    bank_angle,
    turn_rate_for_bank,
)
from companion.planning.proportional import ProportionalController


def test_arc_step_matches_paper_formula_in_heading_frame():
    # Heading north: the paper's (y_x, y_y) are (north, east) for a right turn in NED.
    v, u, dt = 20.0, 0.2, 1.0
    n, e, y = arc_step(np.float64(0.0), np.float64(0.0), 0.0, u, v, dt)
    assert n == pytest.approx(v / u * np.sin(u * dt))
    assert e == pytest.approx(v / u * (1 - np.cos(u * dt)))
    assert y == pytest.approx(u * dt)


def test_arc_step_straight_limit_and_rotation():
    n, e, _ = arc_step(np.float64(0.0), np.float64(0.0), np.pi / 2, 0.0, 20.0, 1.0)
    assert (n, e) == pytest.approx((0.0, 20.0), abs=1e-9)
    n1, e1, _ = arc_step(np.float64(0.0), np.float64(0.0), 0.3, 1e-12, 20.0, 2.0)
    assert (n1, e1) == pytest.approx((40 * np.cos(0.3), 40 * np.sin(0.3)), abs=1e-6)


def test_full_circle_returns_home_with_radius_v_over_u():
    model = CoordinatedTurn(u_max=0.2)
    steps = 100
    dt = 2 * np.pi / 0.2 / steps
    r = model.rollout(PlatformState(0.0, 0.0, 0.0), np.full((1, steps), 0.2), dt)
    pts = np.stack([r.north[0], r.east[0]], axis=1)
    centre = np.array([0.0, 20.0 / 0.2])  # right turn from heading north: centre to the east
    assert np.allclose(np.linalg.norm(pts - centre, axis=1), 100.0)
    assert np.allclose(pts[-1], 0.0, atol=1e-8)


def test_bank_sign_convention_right_turn_is_right_wing_down():
    # NED/FRD: u > 0 turns clockwise seen from above (east of north) and banks right (phi > 0).
    assert bank_angle(20.0, 0.2) == pytest.approx(np.arctan(20 * 0.2 / 9.8))
    assert bank_angle(20.0, 0.2) > 0 > bank_angle(20.0, -0.2)
    assert turn_rate_for_bank(20.0, bank_angle(20.0, 0.13)) == pytest.approx(0.13)
    model = CoordinatedTurn(u_max=0.2)
    s = model.step(PlatformState(0.0, 0.0, 0.0), 0.2, 1.0)
    assert s.east_m > 0 and s.yaw > 0
    # turn-rate bound
    s2 = model.step(PlatformState(0.0, 0.0, 0.0), 5.0, 1.0)
    assert s2.yaw == pytest.approx(0.2)


def test_rollout_agrees_with_repeated_step():
    model = CoordinatedTurn(u_max=0.2)
    start = PlatformState(10.0, -5.0, 1.0)
    controls = np.array([[0.2, 0.2, -0.1, 0.0, 0.05]])
    r = model.rollout(start, controls, 0.5)
    s = start
    for k, u in enumerate(controls[0]):
        s = model.step(s, u, 0.5)
        assert (r.north[0, k], r.east[0, k]) == pytest.approx((s.north_m, s.east_m))
        assert r.roll[0, k] == pytest.approx(bank_angle(20.0, u))


@pytest.mark.parametrize(
    ("target", "sign"), [((100.0, 100.0), 1), ((100.0, -100.0), -1), ((100.0, 0.0), 0)]
)
def test_proportional_turns_toward_target(target, sign):
    c = ProportionalController(gain_per_s=0.5, u_max=0.2)
    u = c.control(PlatformState(0.0, 0.0, 0.0), np.array(target))
    assert np.sign(round(u, 12)) == sign
    assert abs(u) <= 0.2


def test_proportional_uses_weighted_particle_mean():
    c = ProportionalController()
    pos = np.array([[100.0, -100.0], [100.0, 100.0]])
    u = c.control_from_particles(PlatformState(0.0, 0.0, 0.0), pos, np.log([0.1, 0.9]))
    assert u > 0
    assert c.control_from_particles(PlatformState(0, 0, 0), pos, np.log([0.9, 0.1])) < 0


def test_proportional_reaches_static_target():
    model, c = CoordinatedTurn(0.2), ProportionalController()
    s = PlatformState(0.0, 0.0, np.pi)  # heading away
    target = np.array([300.0, 50.0])
    best = np.inf
    for _ in range(120):
        s = model.step(s, c.control(s, target), 1.0)
        best = min(best, np.hypot(s.north_m - target[0], s.east_m - target[1]))
    assert best < 20.0
