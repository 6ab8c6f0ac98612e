"""Planner latency: the standard receding-horizon plan (25 candidates, T = 6, N_s = 20).

Fast mode at 500, 2000 and 5000 particles and faithful mode (Algorithm 1 to the letter) at 500,
each for a spread cloud (the uniform 300 m x 200 m prior of Simulation 2) and a tight one (a
tracked target, a few metres across, ahead of the aircraft). Prints and optionally writes JSON:
``{"fast": {"spread": {"500": {"p50_ms", "p95_ms"}, ...}, "tight": {...}}, "faithful": {...}}``.

Usage: ``benchmarks/planner.py --json out/bench/planner.json [--repeats 15] [--large-repeats 5]
[--faithful-repeats 3] [--frames-per-step K] [--estimator NAME] [--pointing NAME]``.
``--pointing`` other than fixed puts the camera on a two-axis gimbal (``camera.gimbal.GimbalSpec``
defaults) that the planner models (``RhcConfig.pointing``). The machine's load average is
recorded beside the figures, and the planner's settings (estimator, frames_per_step, pointing)
in ``config``.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

# benchmarks/camera.py would shadow the camera package when this file runs as a script
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from camera.geometry import CameraModel  # noqa: E402
from camera.gimbal import GimbalSpec  # noqa: E402
from companion.planning.column_entropy import warm_up  # noqa: E402
from companion.planning.options import POINTINGS  # noqa: E402
from companion.planning.platform import CoordinatedTurn, PlatformState  # noqa: E402
from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig  # noqa: E402
from companion.tracking.camera_sensor import CameraSensor  # noqa: E402
from companion.tracking.motion import RoadMotion  # noqa: E402
from infotrack.roads import Road, RoadNetwork  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402

STATE = PlatformState(-250.0, -200.0, math.radians(45.0), 20.0, 150.0)


def clouds(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The two benchmark particle clouds of ``n`` particles."""
    spread = rng.uniform([-300.0, -220.0], [0.0, -20.0], (n, 2))
    ahead = np.array([STATE.north_m, STATE.east_m]) + 60.0 * np.array([1.0, 1.0]) / math.sqrt(2)
    tight = ahead + rng.normal(0.0, [6.0, 3.0], (n, 2))
    return {"spread": spread, "tight": tight}


def time_plans(planner: RecedingHorizonPlanner, pts: np.ndarray, repeats: int) -> dict[str, float]:
    """p50 / p95 wall time of ``planner.plan`` in milliseconds (the compiled kernels and one
    warm-up plan first)."""
    lw = np.zeros(len(pts))
    warm_up(planner.motion, planner.config.dt_s)  # (kernels a warm-up plan may not reach)
    planner.plan(STATE, pts, lw, np.random.default_rng(0))
    ms = []
    for r in range(repeats):
        t0 = time.perf_counter()
        planner.plan(STATE, pts, lw, np.random.default_rng(r + 1))
        ms.append(1e3 * (time.perf_counter() - t0))
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p95_ms": float(np.percentile(ms, 95)),
        "repeats": repeats,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the JSON here")
    ap.add_argument("--repeats", type=int, default=15, help="timed plans per fast case at 500")
    ap.add_argument("--large-repeats", type=int, default=5, help="timed plans above 500 particles")
    ap.add_argument("--faithful-repeats", type=int, default=3, help="timed faithful plans")
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 2000, 5000])
    ap.add_argument(
        "--frames-per-step", type=int, default=1, help="camera looks per horizon step (K)"
    )
    ap.add_argument("--estimator", default=RhcConfig.estimator, help="the planner's step entropy")
    ap.add_argument(
        "--pointing",
        choices=POINTINGS,
        default="fixed",
        help="the camera's pointing the planner models (not fixed: on a gimbal)",
    )
    args = ap.parse_args(argv)
    gimbal = None if args.pointing == "fixed" else GimbalSpec()
    cam = CameraModel(640, 480, hfov_rad=math.radians(24.0), gimbal=gimbal)
    sensor = CameraSensor(cam)
    road = RoadNetwork(
        [Road(np.array([[-600.0, -500.0], [-150.0, -120.0], [100.0, 150.0]]), direction="forward")]
    )
    motion = RoadMotion(road, 15.0, 5.0)
    platform = CoordinatedTurn(0.2)
    rng = np.random.default_rng(42)
    out: dict = {"fast": {"spread": {}, "tight": {}}, "faithful": {"spread": {}, "tight": {}}}
    out["load_average_start"] = list(os.getloadavg())
    common = {
        "frames_per_step": args.frames_per_step,
        "estimator": args.estimator,
        "pointing": args.pointing,
    }
    fast = RecedingHorizonPlanner(platform, motion, sensor, RhcConfig(**common))
    faithful = RecedingHorizonPlanner(
        platform, motion, sensor, RhcConfig(mode="faithful", **common)
    )
    for n in args.sizes:
        for name, pts in clouds(n, rng).items():
            reps = args.repeats if n <= 500 else args.large_repeats
            out["fast"][name][str(n)] = time_plans(fast, pts, reps)
            print(f"fast {name} {n}: {out['fast'][name][str(n)]}", file=sys.stderr)
    for name, pts in clouds(500, rng).items():
        if args.faithful_repeats < 1:
            break
        out["faithful"][name]["500"] = time_plans(faithful, pts, args.faithful_repeats)
        print(f"faithful {name} 500: {out['faithful'][name]['500']}", file=sys.stderr)
    out["load_average_end"] = list(os.getloadavg())
    out["cpu_count"] = os.cpu_count()
    keys = ("mixture", "binned", "blas_threads", "frames_per_step", "estimator", "pointing")
    out["config"] = {k: getattr(fast.config, k) for k in keys}
    out["optional"] = {
        m: importlib.util.find_spec(m) is not None for m in ("numba", "threadpoolctl")
    }
    report_json(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
