"""Soak run: a long lockstep flight with bounded memory.

    .venv/bin/python benchmarks/soak.py --json out/bench/soak.json [--sim-s 3600] [--scenario demo]

The lockstep ``flightsim.Simulation`` (JSBSim, rendered camera) flies the scenario for ``--sim-s``
seconds of sim time while the companion's ``FrameTracker`` (classifier, particle filter, entropy)
takes every rendered frame with the frame's own pose; every ``--plan-every-s`` the proportional
controller turns the estimate into a roll target, as `companion run` would stream it. The
process's resident set size (VmRSS) is sampled every ``--sample-s`` of sim time; the growth is
the slope of a least-squares line through the samples after ``--warmup-s``, in MB per hour of
sim time. JSON: ``rss_growth_mb_per_hour``, the samples, frames, detections, the filter's
recovery counters, the wall time and the load average at the start and end.
"""

from __future__ import annotations

import os
import sys

# benchmarks/ holds scripts named like packages (camera.py): keep it off the import path
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # as the companion CLI does

import argparse  # noqa: E402
import gc  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from infotrack.runlog import report_json  # noqa: E402


def rss_mb() -> float:
    """Resident set size of this process in MB (Linux /proc)."""
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def growth_mb_per_hour(t_s: np.ndarray, rss: np.ndarray, warmup_s: float) -> float:
    """Slope of the least-squares line through the samples after warm-up, MB per hour."""
    keep = t_s >= warmup_s
    if np.count_nonzero(keep) < 3:
        raise SystemExit("soak: fewer than 3 samples after warm-up (raise --sim-s)")
    slope = np.polyfit(t_s[keep], rss[keep], 1)[0]
    return float(slope * 3600.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, metavar="PATH", help="write the result here")
    ap.add_argument("--scenario", default="demo", help="scenario name or TOML (default demo)")
    ap.add_argument("--sim-s", type=float, default=3600.0, help="sim seconds (default 3600)")
    ap.add_argument("--sample-s", type=float, default=30.0, help="RSS sample period (sim s)")
    ap.add_argument("--warmup-s", type=float, default=300.0, help="samples before are not fitted")
    ap.add_argument("--plan-every-s", type=float, default=1.0, help="controller period (sim s)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)

    from companion.pipeline.builders import build_filter, build_motion, build_sensor, estimator_name
    from companion.pipeline.config import load_companion_config
    from companion.pipeline.tracker_loop import FrameTracker
    from companion.planning.platform import PlatformState, bank_angle
    from companion.planning.proportional import ProportionalController
    from flightsim.scenario import load_scenario, resolve_scenario_path
    from flightsim.sim import Simulation

    path = resolve_scenario_path(args.scenario)
    scenario = load_scenario(path)
    cfg = load_companion_config(path)
    sim = Simulation(scenario, vehicle="jsbsim", camera="rendered")
    sim.reset(seed=args.seed)
    sim.autopilot.set_mode(15)  # GUIDED: the controller's roll targets are flown
    rng = np.random.default_rng(args.seed)
    motion = build_motion(cfg)
    tracker = FrameTracker(
        build_filter(cfg, motion, rng),
        build_sensor(cfg),
        cfg.classifier,
        cfg.camera,
        estimator_name(cfg),
    )
    controller = ProportionalController()
    load0 = os.getloadavg()
    wall0 = time.monotonic()
    t_samples: list[float] = []
    rss_samples: list[float] = []
    next_sample = 0.0
    next_plan = 0.0
    roll_cmd = 0.0
    nan_estimates = 0
    frames = 0
    while sim.time_s < args.sim_s:
        for fr in sim.tick():
            res = tracker.process(fr.time_s, fr.image, fr.pose)
            frames += 1
            if res is not None and not np.all(np.isfinite(res.mean_ne)):
                nan_estimates += 1
        if sim.crashed:
            raise SystemExit(f"soak: the aircraft crashed at sim {sim.time_s:.1f} s")
        if sim.time_s >= next_plan:
            next_plan += args.plan_every_s
            s = sim.vehicle_state()
            mean, _ = tracker.pf.estimate()
            speed = max(float(s.airspeed_mps), 5.0)
            here = PlatformState(float(s.position_ned[0]), float(s.position_ned[1]), s.yaw, speed)
            roll_cmd = float(bank_angle(speed, controller.control(here, mean)))
            roll_cmd = float(np.clip(roll_cmd, -math.radians(40), math.radians(40)))
        sim.autopilot.set_attitude_target(sim.time_s, roll_cmd)
        if sim.time_s >= next_sample:
            next_sample += args.sample_s
            gc.collect()
            t_samples.append(sim.time_s)
            rss_samples.append(rss_mb())
    wall = time.monotonic() - wall0
    t = np.asarray(t_samples)
    r = np.asarray(rss_samples)
    out = {
        "rss_growth_mb_per_hour": growth_mb_per_hour(t, r, args.warmup_s),
        "rss_start_mb": float(r[0]),
        "rss_end_mb": float(r[-1]),
        "rss_max_mb": float(r.max()),
        "samples": {"time_s": t.tolist(), "rss_mb": r.tolist()},
        "sim_s": sim.time_s,
        "wall_s": wall,
        "frames": frames,
        "tracker_counters": dict(tracker.counters),
        "filter_recoveries": dict(tracker.pf.recoveries),
        "nan_estimates": nan_estimates,
        "scenario": str(path),
        "seed": args.seed,
        "loadavg_start": list(load0),
        "loadavg_end": list(os.getloadavg()),
    }
    report_json(out, args.json, ("rss_growth_mb_per_hour", "sim_s", "wall_s", "frames"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
