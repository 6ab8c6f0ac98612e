"""Both flight-dynamics backends behind one interface, driven by the same autopilot and script."""

import math

import numpy as np
import pytest

from flightsim.autopilot import GUIDED, STABILIZE, Autopilot
from flightsim.jsbsim_vehicle import STALL_ALPHA_RAD, JSBSimVehicle
from flightsim.vehicle import G_MPS2, Controls, InitialState, KinematicVehicle, Vehicle, Wind
from infotrack.config import ConfigError
from infotrack.geodesy import Home

HOME = Home(37.4, -122.0, 10.0)
START = InitialState(north_m=0.0, east_m=0.0, altitude_m=150.0, heading_rad=0.0, airspeed_mps=20.0)


def make(kind: str) -> Vehicle:
    return JSBSimVehicle("infotrack_uav", HOME) if kind == "jsbsim" else KinematicVehicle()


def fly_script(vehicle: Vehicle, wind: Wind | None = None) -> list:
    """One script for any backend: 5 s wings level, 15 s at +20 deg, 15 s at -20 deg (GUIDED)."""
    state = vehicle.reset(START, wind or Wind(), seed=1)
    ap = Autopilot()
    ap.reset(state, vehicle.trim_controls(), STABILIZE)
    assert ap.set_mode(GUIDED)
    dt, t, log = 0.02, 0.0, []
    for roll_deg, seconds in ((0.0, 5.0), (20.0, 15.0), (-20.0, 15.0)):
        for k in range(round(seconds / dt)):
            if k % 50 == 0:
                assert ap.set_attitude_target(t, math.radians(roll_deg))
            state = vehicle.advance(ap.update(t, state, dt), dt)
            t += dt
            log.append((roll_deg, state))
    return log


@pytest.mark.parametrize("kind", ["jsbsim", "kinematic"])
def test_same_script_flies_both_vehicles(kind):
    log = fly_script(make(kind))
    for _, state in log:
        assert abs(state.altitude_m - 150.0) < 3.0
        assert abs(state.airspeed_mps - 20.0) < 1.0
    # at the end of each segment the roll is on target and the turn goes the commanded way
    ends = {0: 249, 20: 999, -20: 1749}
    for target_deg, i in ends.items():
        assert abs(math.degrees(log[i][1].roll) - target_deg) < 1.0
    s0, s1, s2 = log[249][1], log[999][1], log[1749][1]
    assert (s1.yaw - s0.yaw) % (2 * math.pi) < math.pi  # turned right
    assert (s1.yaw - s2.yaw) % (2 * math.pi) < math.pi  # then left
    assert s2.time_s == pytest.approx(35.0, abs=1e-6)


def test_backends_agree_on_the_track():
    a = fly_script(make("jsbsim"))
    b = fly_script(make("kinematic"))
    for i in (249, 999, 1749):
        d = np.linalg.norm(a[i][1].position_ned[:2] - b[i][1].position_ned[:2])
        assert d < 25.0, (i, d)
    assert abs(a[-1][1].yaw - b[-1][1].yaw) < math.radians(8.0)


def test_kinematic_is_eq17_coordinated_turn():
    v = KinematicVehicle()
    v.reset(START, Wind())
    # full aileron briefly to bank, then hold the bank with zero aileron (roll stays constant)
    s = v.advance(Controls(aileron=0.5), 0.5)
    s = v.advance(Controls(aileron=0.0), 1.0)
    phi = s.roll
    assert phi > 0.3
    p0, y0 = s.position_ned[:2].copy(), s.yaw
    s = v.advance(Controls(aileron=0.0), 10.0)
    u = G_MPS2 * math.tan(phi) / 20.0
    assert (s.yaw - y0) % (2 * math.pi) == pytest.approx(u * 10.0, rel=1e-3)
    radius = 20.0 / u
    centre = p0 + radius * np.array([-math.sin(y0), math.cos(y0)])
    assert np.linalg.norm(s.position_ned[:2] - centre) == pytest.approx(radius, rel=1e-4)
    assert s.altitude_m == 150.0 and s.airspeed_mps == 20.0


@pytest.mark.parametrize("kind", ["jsbsim", "kinematic"])
def test_wind_drifts_the_ground_track(kind):
    wind = Wind((0.0, 5.0, 0.0))
    v = make(kind)
    s = v.reset(START, wind, seed=0)
    ap = Autopilot()
    ap.reset(s, v.trim_controls(), STABILIZE)
    for k in range(500):
        s = v.advance(ap.update(k * 0.02, s, 0.02), 0.02)
    assert s.airspeed_mps == pytest.approx(20.0, abs=0.5)
    assert s.velocity_ned[1] == pytest.approx(5.0, abs=0.7)  # flies north, drifts east
    assert s.groundspeed_mps > 20.2


def test_jsbsim_starts_trimmed():
    v = make("jsbsim")
    s = v.reset(START, Wind())
    trim = v.trim_controls()
    assert 0.0 < trim.throttle < 1.0 and -1.0 < trim.elevator < 0.0
    for _ in range(250):  # 5 s with the trim controls and no autopilot
        s = v.advance(trim, 0.02)
    assert abs(s.altitude_m - 150.0) < 0.5
    assert abs(s.airspeed_mps - 20.0) < 0.3
    assert abs(s.roll) < 0.01
    assert 0.0 < s.alpha_rad < math.radians(8.0)


def test_aircraft_stalls_well_below_cruise():
    v = make("jsbsim")
    for speed in (14.0, 20.0, 25.0):  # trimmable level flight, alpha below the stall margin
        s = v.reset(InitialState(airspeed_mps=speed), Wind())
        trim = v.trim_controls()
        for _ in range(250):
            s = v.advance(trim, 0.02)
        assert abs(s.altitude_m - 150.0) < 0.5 and abs(s.airspeed_mps - speed) < 0.3
        assert s.alpha_rad < STALL_ALPHA_RAD
    for speed in (10.5, 35.0):  # below the stall / above the top speed: no level trim
        with pytest.raises(ConfigError, match=r"initial\.airspeed_mps': .* cannot fly level"):
            v.reset(InitialState(airspeed_mps=speed), Wind())


def test_one_point_geodetic_conversion_equals_the_array_one() -> None:
    """The JSBSim state converts one point of Python floats without arrays (``geodetic_to_ned``
    takes a shortcut for it): bit for bit the array conversion, across the antimeridian too."""
    from infotrack.geodesy import geodetic_to_ned

    rng = np.random.default_rng(3)
    for home in (HOME, Home(-33.9, 179.99, 0.0), Home(0.0, -179.995, 5.0)):
        lat = home.lat_deg + rng.uniform(-0.05, 0.05, 300)
        lon = (home.lon_deg + rng.uniform(-0.05, 0.05, 300) + 180.0) % 360.0 - 180.0
        alt = rng.uniform(-20.0, 400.0, 300)
        arrays = geodetic_to_ned(lat, lon, alt, home)
        assert np.max(np.abs(arrays[:, :2])) < 6000.0  # the wrap kept the points near home
        for k in range(300):
            one = geodetic_to_ned(float(lat[k]), float(lon[k]), float(alt[k]), home)
            assert one.shape == (3,) and one.dtype == np.float64
            np.testing.assert_array_equal(one, arrays[k])
