"""Autopilot modes (ArduPlane numbers), GUIDED targets and timeout, loop acceptance limits."""

import math

import numpy as np
import pytest

from flightsim import maneuvers
from flightsim.autopilot import (
    AUTO,
    CIRCLE,
    FBWA,
    GUIDED,
    LOITER,
    MANUAL,
    RTL,
    STABILIZE,
    mode_number,
)
from flightsim.scenario import load_scenario
from flightsim.sim import Simulation


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper-sim2")


def run(sim, seconds):
    for _ in range(round(seconds * 50)):
        sim.tick()


def test_mode_numbers_are_arduplane():
    assert (MANUAL, CIRCLE, STABILIZE, FBWA, AUTO, RTL, LOITER, GUIDED) == (
        0,
        1,
        2,
        5,
        10,
        11,
        12,
        15,
    )
    assert mode_number("guided") == 15 and mode_number(12) == 12
    with pytest.raises(ValueError):
        mode_number("ACRO")


def test_starts_airborne_in_loiter_and_rejects_unsupported_modes(scenario):
    sim = Simulation(scenario, "kinematic", "none")
    ap = sim.autopilot
    assert ap.mode == LOITER and ap.armed
    assert sim.vehicle_state().altitude_m == pytest.approx(150.0)
    for bad in (MANUAL, AUTO, 99, -1):
        assert ap.set_mode(bad) is False
        assert ap.mode == LOITER
    assert ap.mode_changes_rejected == 4
    assert ap.set_mode(GUIDED) and ap.mode == GUIDED


def test_targets_ignored_outside_guided_and_absurd_ones_rejected(scenario):
    sim = Simulation(scenario, "kinematic", "none")
    ap = sim.autopilot
    assert ap.set_attitude_target(0.0, 0.3) is False
    assert ap.targets_ignored == 1
    ap.set_mode(GUIDED)
    for roll, pitch, thr in [
        (math.nan, None, None),
        (math.inf, None, None),
        (0.1, math.nan, None),
        (2.0, None, None),
        (0.1, 1.7, None),
        (0.1, None, 1.5),
        (0.1, None, -0.1),
    ]:
        assert ap.set_attitude_target(0.0, roll, pitch, thr) is False
    assert ap.targets_rejected == 7 and ap.targets_accepted == 0
    assert ap.set_attitude_target(0.0, 0.3, 0.05, 0.5)
    assert ap.targets_accepted == 1


def test_guided_flies_target_then_times_out_to_loiter_where_it_is(scenario):
    sim = Simulation(scenario, "kinematic", "none")
    ap = sim.autopilot
    ap.set_mode(GUIDED)
    t0 = sim.time_s
    assert ap.set_attitude_target(t0, math.radians(25.0))
    run(sim, 2.9)
    assert ap.guided_target_active(sim.time_s)
    assert ap.last_demands.roll_rad == pytest.approx(math.radians(25.0))
    assert math.degrees(sim.vehicle_state().roll) == pytest.approx(25.0, abs=1.0)
    run(sim, 0.16)  # past 3 s: forgotten
    assert not ap.guided_target_active(sim.time_s)
    assert ap.mode == GUIDED
    here = sim.vehicle_state().position_ned[:2]
    # loiter where it was at the timeout (at most 0.1 s = 2 m of flight ago)
    assert np.linalg.norm(np.asarray(ap.loiter.center_ne) - here) < 2.0
    assert ap.last_demands.roll_rad != pytest.approx(math.radians(25.0))
    run(sim, 90.0)
    d = np.linalg.norm(sim.vehicle_state().position_ned[:2] - np.asarray(ap.loiter.center_ne))
    assert d == pytest.approx(ap.loiter.radius_m, abs=10.0)
    # a new target is obeyed again
    assert ap.set_attitude_target(sim.time_s, math.radians(-15.0))
    run(sim, 2.0)
    assert math.degrees(sim.vehicle_state().roll) == pytest.approx(-15.0, abs=1.0)


def test_timeout_boundary_is_three_seconds(scenario):
    sim = Simulation(scenario, "kinematic", "none")
    ap = sim.autopilot
    ap.set_mode(GUIDED)
    ap.set_attitude_target(10.0, 0.2)
    assert ap.guided_target_active(12.99)
    assert not ap.guided_target_active(13.0)


def test_roll_limit_clips_guided_target(scenario):
    sim = Simulation(scenario, "jsbsim", "none")
    tr = maneuvers.hold_roll(sim, [(math.radians(80.0), 8.0)])
    assert math.degrees(tr.roll.max()) < 46.5
    assert math.degrees(tr.roll[-1]) == pytest.approx(45.0, abs=1.0)


def test_rtl_orbits_home(scenario):
    sim = Simulation(scenario, "kinematic", "none")
    assert sim.autopilot.set_mode(RTL)
    run(sim, 150.0)
    d = np.linalg.norm(sim.vehicle_state().position_ned[:2])
    assert d == pytest.approx(scenario.autopilot.loiter_radius_m, abs=10.0)


def test_set_loiter_moves_the_orbit(scenario):
    sim = Simulation(scenario, "kinematic", "none")
    sim.autopilot.set_loiter((400.0, -200.0), radius_m=150.0)
    run(sim, 200.0)
    d = np.linalg.norm(sim.vehicle_state().position_ned[:2] - np.array([400.0, -200.0]))
    assert d == pytest.approx(150.0, abs=10.0)
    with pytest.raises(ValueError):
        sim.autopilot.set_loiter((math.nan, 0.0))


@pytest.mark.parametrize("vehicle", ["jsbsim", "kinematic"])
def test_acceptance_roll_step_and_tracking(scenario, vehicle):
    sim = Simulation(scenario, vehicle, "none")
    assert maneuvers.roll_step_rise(sim) <= 1.5
    sim.reset()
    res = maneuvers.roll_tracking(sim, np.random.default_rng(3), steps=12)
    assert res.roll_rmse_deg <= 2.0
    assert res.altitude_rmse_m <= 3.0
    assert res.airspeed_rmse_mps <= 1.0


@pytest.mark.parametrize("vehicle", ["jsbsim", "kinematic"])
def test_acceptance_turn_rate_and_loiter_radius(scenario, vehicle):
    sim = Simulation(scenario, vehicle, "none")
    assert maneuvers.turn_rate_error_pct(sim, seconds=20.0) <= 3.0
    sim.reset()
    assert maneuvers.loiter_radius_error(sim, seconds=120.0, last_s=50.0) <= 10.0


def test_ten_minute_scripted_flight_never_stalls_or_leaves_band(scenario):
    sim = Simulation(scenario, "jsbsim", "none")
    rng = np.random.default_rng(600)
    segments = [(math.radians(float(rng.uniform(-30, 30))), 5.0) for _ in range(120)]
    tr = maneuvers.hold_roll(sim, segments)
    assert tr.t[-1] == pytest.approx(600.0, abs=0.02)
    assert not maneuvers.stalled(tr)
    assert np.max(np.abs(tr.altitude - 150.0)) <= 10.0


def test_guided_pitch_and_throttle_targets(scenario):
    sim = Simulation(scenario, "jsbsim", "none")
    ap = sim.autopilot
    ap.set_mode(GUIDED)
    for _ in range(8):  # steady state after 8 s (the speed keeps changing at full throttle)
        assert ap.set_attitude_target(sim.time_s, 0.0, math.radians(8.0), 0.9)
        run(sim, 1.0)
    s = sim.vehicle_state()
    assert math.degrees(s.pitch) == pytest.approx(8.0, abs=0.5)
    assert s.throttle == pytest.approx(0.9, abs=0.02)
    assert s.climb_rate_mps > 0.5  # nose up at high throttle: climbing
    run(sim, 4.0)  # targets forgotten: back to holding altitude at cruise throttle
    assert sim.vehicle_state().throttle < 0.8


@pytest.mark.parametrize("vehicle", ["jsbsim", "kinematic"])
def test_loiter_holds_radius_in_wind(scenario, vehicle):
    from flightsim.scenario import scenario_from_dict

    raw = dict(scenario.raw)
    raw["wind"] = {"north_mps": -3.0, "east_mps": 5.0}
    sim = Simulation(scenario_from_dict(raw), vehicle, "none")
    tr = maneuvers.fly_mode(sim, 150.0)
    late = tr.t > 90.0
    assert np.mean(np.abs(tr.radius[late] - 100.0)) <= 10.0
    assert np.max(np.abs(tr.altitude[late] - 150.0)) < 3.0


def test_guided_reposition_altitude_is_flown(scenario):
    sim = Simulation(scenario, "jsbsim", "none")
    ap = sim.autopilot
    ap.set_mode(GUIDED)
    ap.set_loiter((0.0, 0.0), 120.0, 170.0)
    run(sim, 30.0)
    s = sim.vehicle_state()
    assert s.altitude_m == pytest.approx(170.0, abs=1.5)
    assert ap.set_attitude_target(sim.time_s, math.radians(10.0))
    run(sim, 2.0)
    assert sim.vehicle_state().altitude_m == pytest.approx(170.0, abs=1.5)  # still held
    run(sim, 60.0)  # timed out: orbit where it was, same radius and altitude
    assert ap.loiter.radius_m == 120.0 and ap.loiter.altitude_m == 170.0


def test_guided_airspeed_command_is_flown_and_cleared_by_a_mode_change(scenario):
    """DO_CHANGE_SPEED as ArduPlane: GUIDED holds the commanded airspeed (JSBSim flies it), a
    value outside [airspeed_min, airspeed_max] is refused, and any mode change restores cruise."""
    sim = Simulation(scenario, "jsbsim", "none")
    ap = sim.autopilot
    cruise = ap.params.cruise_airspeed_mps
    assert ap.set_mode(GUIDED)
    for bad in (ap.params.airspeed_min_mps - 0.5, ap.params.airspeed_max_mps + 0.5, math.nan):
        assert ap.set_airspeed(bad) is False
    assert ap.airspeed_target_mps == cruise
    assert ap.set_airspeed(cruise + 4.0)
    for _ in range(20):
        sim.step(0.0)
    assert sim.vehicle_state().airspeed_mps == pytest.approx(cruise + 4.0, abs=0.5)
    assert ap.set_airspeed(ap.params.airspeed_min_mps)
    for _ in range(25):
        sim.step(0.0)
    s = sim.vehicle_state()
    assert s.airspeed_mps == pytest.approx(ap.params.airspeed_min_mps, abs=0.5)
    assert abs(s.altitude_m - 150.0) < 5.0
    assert ap.set_mode(LOITER) and ap.airspeed_target_mps == cruise
    assert ap.set_mode(GUIDED) and ap.airspeed_target_mps == cruise  # not remembered
    assert ap.set_airspeed(cruise + 2.0) and ap.set_airspeed(None)
    assert ap.airspeed_target_mps == cruise
