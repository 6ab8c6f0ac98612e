"""Scripted flight-test manoeuvres that measure the autopilot on either vehicle.

Used by ``benchmarks/flightsim.py`` (which adds the wall-clock timing) and by the tests (which
check the acceptance limits: roll step rise <= 1.5 s, roll RMSE <= 2 deg, altitude RMSE <= 3 m,
airspeed RMSE <= 1 m/s, turn-rate error <= 3 %, loiter radius error <= 10 m). Each one drives a
``Simulation`` through ``tick()`` with GUIDED attitude targets sent once per control period,
exactly as the companion would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightsim.autopilot import GUIDED, LOITER
from flightsim.jsbsim_vehicle import STALL_ALPHA_RAD, STALL_SPEED_MPS
from flightsim.sim import Simulation
from flightsim.vehicle import G_MPS2


@dataclass(frozen=True)
class Trace:
    """Per-tick samples of a manoeuvre: time, roll, roll target, altitude, airspeed, yaw, alpha,
    distance to the loiter centre."""

    t: np.ndarray
    roll: np.ndarray
    target: np.ndarray
    altitude: np.ndarray
    airspeed: np.ndarray
    yaw: np.ndarray
    alpha: np.ndarray
    radius: np.ndarray


def hold_roll(sim: Simulation, targets: list[tuple[float, float]]) -> Trace:
    """Fly GUIDED through ``(roll_rad, seconds)`` segments; targets re-sent every control period."""
    ap = sim.autopilot
    ap.set_mode(GUIDED)
    per_step = sim.scenario.rates.ticks_per_step
    rows = []
    for roll, seconds in targets:
        for k in range(round(seconds * sim.scenario.rates.autopilot_hz)):
            if k % per_step == 0:
                ap.set_attitude_target(sim.time_s, roll)
            sim.tick()
            rows.append(_sample(sim, roll))
    return _trace(rows)


def fly_mode(sim: Simulation, seconds: float) -> Trace:
    """Fly the current mode (no targets) for ``seconds``."""
    rows = []
    for _ in range(round(seconds * sim.scenario.rates.autopilot_hz)):
        sim.tick()
        rows.append(_sample(sim, math.nan))
    return _trace(rows)


def _sample(sim: Simulation, target: float) -> tuple[float, ...]:
    s = sim.vehicle_state()
    c = np.asarray(sim.autopilot.loiter.center_ne)
    d = float(np.hypot(*(s.position_ned[:2] - c)))
    return (s.time_s, s.roll, target, s.altitude_m, s.airspeed_mps, s.yaw, s.alpha_rad, d)


def _trace(rows: list[tuple[float, ...]]) -> Trace:
    a = np.asarray(rows, float)
    return Trace(*(a[:, i] for i in range(8)))


def roll_step_rise(sim: Simulation, start_deg: float = 10.0, end_deg: float = -20.0) -> float:
    """10-90 % rise time (s) of a roll step from ``start_deg`` to ``end_deg`` in GUIDED."""
    a, b = math.radians(start_deg), math.radians(end_deg)
    hold_roll(sim, [(a, 8.0)])
    tr = hold_roll(sim, [(b, 6.0)])
    frac = (tr.roll - a) / (b - a)
    t0 = tr.t[0] - 1.0 / sim.scenario.rates.autopilot_hz
    t10 = tr.t[np.argmax(frac >= 0.1)] - t0
    t90 = tr.t[np.argmax(frac >= 0.9)] - t0
    if not np.any(frac >= 0.9):
        return math.inf
    return float(t90 - t10)


@dataclass(frozen=True)
class TrackingResult:
    roll_rmse_deg: float
    altitude_rmse_m: float
    airspeed_rmse_mps: float


def roll_tracking(
    sim: Simulation,
    rng: np.random.Generator,
    steps: int = 30,
    hold_s: float = 5.0,
    limit_deg: float = 30.0,
    settle_s: float = 1.0,
) -> TrackingResult:
    """Random roll setpoints in +-``limit_deg``, each held ``hold_s``; roll RMSE excludes the
    first ``settle_s`` of each step; altitude/airspeed RMSE about the hold values over all."""
    alt0 = sim.autopilot.loiter.altitude_m
    v0 = sim.scenario.autopilot.cruise_airspeed_mps
    errs, alts, spds = [], [], []
    for _ in range(steps):
        phi = math.radians(float(rng.uniform(-limit_deg, limit_deg)))
        tr = hold_roll(sim, [(phi, hold_s)])
        keep = tr.t - tr.t[0] >= settle_s - 1e-9
        errs.append(tr.roll[keep] - phi)
        alts.append(tr.altitude - alt0)
        spds.append(tr.airspeed - v0)

    def rms(x: list[np.ndarray]) -> float:
        return float(np.sqrt(np.mean(np.square(np.concatenate(x)))))

    return TrackingResult(math.degrees(rms(errs)), rms(alts), rms(spds))


def turn_rate_error_pct(
    sim: Simulation, roll_deg: float | None = None, seconds: float = 30.0
) -> float:
    """Steady coordinated turn: |measured heading rate - g tan(phi) / V| in % of the latter,
    phi and V measured; default bank = the paper's u_max 0.2 rad/s at the cruise airspeed."""
    v = sim.scenario.autopilot.cruise_airspeed_mps
    phi = math.atan(v * 0.2 / G_MPS2) if roll_deg is None else math.radians(roll_deg)
    hold_roll(sim, [(phi, 8.0)])  # settle
    tr = hold_roll(sim, [(phi, seconds)])
    yaw = np.unwrap(tr.yaw)
    rate = float(np.polyfit(tr.t, yaw, 1)[0])
    expected = G_MPS2 * math.tan(float(np.mean(tr.roll))) / float(np.mean(tr.airspeed))
    return 100.0 * abs(rate - expected) / abs(expected)


def loiter_radius_error(sim: Simulation, seconds: float = 150.0, last_s: float = 60.0) -> float:
    """Mean |distance to centre - radius| (m) over the last ``last_s`` of a LOITER."""
    sim.autopilot.set_mode(LOITER)
    tr = fly_mode(sim, seconds)
    keep = tr.t >= tr.t[-1] - last_s
    return float(np.mean(np.abs(tr.radius[keep] - sim.autopilot.loiter.radius_m)))


def stalled(trace: Trace) -> bool:
    """True when any sample is beyond the stall margins of the aircraft."""
    return bool(np.any(trace.alpha > STALL_ALPHA_RAD) or np.any(trace.airspeed < STALL_SPEED_MPS))
