"""Flight-simulator benchmark: speed of the lockstep simulation and quality of the autopilot.

Usage: ``python benchmarks/flightsim.py --json PATH [--scenario paper-sim2] [--quick]
[--timing-only]`` (``--timing-only``: the realtime factors alone, not the autopilot figures).

Keys written (scenario paper-sim2 unless told: our JSBSim aircraft at 150 m / 20 m/s, no wind):
- ``realtime_factor_jsbsim``: simulated / wall seconds of ``Simulation.tick()`` with JSBSim at
  120 Hz and the autopilot at 50 Hz, camera "none" (120 s of GUIDED roll steps).
- ``realtime_factor_jsbsim_camera``: the same with camera "rendered" (10 frames/s of
  ``camera.render``, 640x480), 60 s after a 10 s warm-up (tile cache filled as flown);
  ``realtime_factor_jsbsim_camera_cold`` includes the warm-up; ``camera_render_ms_per_frame``:
  the mean wall time of one ``render`` call in the steady part (the rest of the step is physics
  and autopilot); ``cv2_threads``: OpenCV's thread count (its warp uses them).
- ``realtime_factor_kinematic``: the kinematic vehicle, camera "none".
- ``roll_step_rise_s``: 10-90 % rise of a 10 deg -> -20 deg GUIDED roll step.
- ``roll_tracking_rmse_deg``: 30 random roll setpoints in +-30 deg held 5 s, the first 1 s of
  each excluded; ``altitude_rmse_m`` / ``airspeed_rmse_mps`` over that whole sequence.
- ``turn_rate_error_pct``: steady turn at the bank of 0.2 rad/s at 20 m/s (22.2 deg): heading rate
  (line fit over 30 s) against g tan(phi) / V with the measured phi and V.
- ``loiter_radius_error_m``: mean |distance - radius| over the last 60 s of 150 s of LOITER.
- ``ten_minute_*``: a 600 s flight of random GUIDED roll targets (+-30 deg every 5 s): altitude
  band (max |h - 150 m|), minimum airspeed, maximum alpha, stalled (alpha > 0.38 rad or airspeed
  < 12 m/s).
- ``kinematic_*``: the autopilot figures on the kinematic vehicle.
Load (``os.getloadavg``) is recorded beside the timings: the machine is shared.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

# this file is named flightsim.py: keep its directory off the path so `flightsim` is the package
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from flightsim import maneuvers  # noqa: E402
from flightsim.scenario import load_scenario  # noqa: E402
from flightsim.sim import Simulation  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402


class RenderTimer:
    """Wraps a renderer's ``render`` and adds up its wall time while ``counting``."""

    def __init__(self, renderer) -> None:
        self.inner = renderer.render
        self.counting = False
        self.seconds = 0.0
        self.frames = 0
        renderer.render = self

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        out = self.inner(*args, **kwargs)
        if self.counting:
            self.seconds += time.perf_counter() - t0
            self.frames += 1
        return out


def realtime_factor(
    sim: Simulation, seconds: float, warmup_s: float = 0.0, timer: RenderTimer | None = None
) -> tuple[float, float]:
    """(steady, including warm-up) simulated/wall seconds of ``tick()`` under GUIDED roll steps;
    ``timer`` counts the render calls of the steady part."""
    sim.reset()
    targets = [math.radians(a) for a in (20.0, -20.0, 10.0, -30.0)]
    hz = sim.scenario.rates.autopilot_hz
    sim.autopilot.set_mode(15)
    t_start = time.perf_counter()
    t_steady = t_start
    total = warmup_s + seconds
    for k in range(round(total * hz)):
        if k == round(warmup_s * hz):
            t_steady = time.perf_counter()
            if timer is not None:
                timer.counting = True
        if k % 50 == 0:
            sim.autopilot.set_attitude_target(sim.time_s, targets[(k // 500) % len(targets)])
        sim.tick()
    end = time.perf_counter()
    return seconds / (end - t_steady), total / (end - t_start)


def autopilot_figures(sc, vehicle: str, prefix: str = "") -> dict[str, float | bool]:
    out: dict[str, float | bool] = {}
    sim = Simulation(sc, vehicle, "none")
    out[prefix + "roll_step_rise_s"] = maneuvers.roll_step_rise(sim)
    sim.reset()
    tr = maneuvers.roll_tracking(sim, np.random.default_rng(1))
    out[prefix + "roll_tracking_rmse_deg"] = tr.roll_rmse_deg
    out[prefix + "altitude_rmse_m"] = tr.altitude_rmse_m
    out[prefix + "airspeed_rmse_mps"] = tr.airspeed_rmse_mps
    sim.reset()
    out[prefix + "turn_rate_error_pct"] = maneuvers.turn_rate_error_pct(sim)
    sim.reset()
    out[prefix + "loiter_radius_error_m"] = maneuvers.loiter_radius_error(sim)
    return out


def ten_minute_flight(sc, seconds: float = 600.0) -> dict[str, float | bool]:
    sim = Simulation(sc, "jsbsim", "none")
    rng = np.random.default_rng(10)
    segments = [
        (math.radians(float(rng.uniform(-30, 30))), 5.0) for _ in range(round(seconds / 5.0))
    ]
    tr = maneuvers.hold_roll(sim, segments)
    return {
        "ten_minute_duration_s": float(tr.t[-1]),
        "ten_minute_altitude_band_m": float(np.max(np.abs(tr.altitude - sc.initial.altitude_m))),
        "ten_minute_airspeed_min_mps": float(tr.airspeed.min()),
        "ten_minute_alpha_max_deg": math.degrees(float(tr.alpha.max())),
        "ten_minute_stalled": maneuvers.stalled(tr),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True, help="write the results here")
    ap.add_argument("--scenario", default="paper-sim2")
    ap.add_argument("--quick", action="store_true", help="shorter timing runs")
    ap.add_argument("--timing-only", action="store_true", help="no autopilot figures")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    res: dict[str, object] = {
        "scenario": str(sc.path),
        "load_before": os.getloadavg(),
        "cv2_threads": cv2.getNumThreads(),
    }
    scale = 0.25 if args.quick else 1.0
    sim = Simulation(sc, "jsbsim", "none")
    res["realtime_factor_jsbsim"], _ = realtime_factor(sim, 120.0 * scale)
    sim = Simulation(sc, "jsbsim", "rendered")
    timer = RenderTimer(sim.renderer)
    steady, cold = realtime_factor(sim, 60.0 * scale, warmup_s=10.0, timer=timer)
    res["realtime_factor_jsbsim_camera"] = steady
    res["realtime_factor_jsbsim_camera_cold"] = cold
    res["camera_render_ms_per_frame"] = 1e3 * timer.seconds / max(timer.frames, 1)
    sim = Simulation(sc, "kinematic", "none")
    res["realtime_factor_kinematic"], _ = realtime_factor(sim, 120.0 * scale)
    res["load_after_timing"] = os.getloadavg()
    if args.timing_only:
        report_json(res, args.json)
        return 0
    res.update(autopilot_figures(sc, "jsbsim"))
    res.update(ten_minute_flight(sc))
    res.update(autopilot_figures(sc, "kinematic", "kinematic_"))
    res["load_after"] = os.getloadavg()
    report_json(res, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
