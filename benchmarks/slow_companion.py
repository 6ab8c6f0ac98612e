"""The companion on a slow, shared computer: `make demo`'s flight with the companion's processes
(the frame loop and its planner process) confined to one core that a CPU-bound process also
uses, and the simulator alone on another core, so the companion has about half a core (a
Raspberry Pi 4 core is roughly a third of one of this machine's; a companion computer also runs
other work).

Reports the demo's summary keys there, with what the targets read: ``setpoint_rate_hz`` >= 9.5,
no plan later than its control period (``plans_over_period`` = plans whose ``plan_ms`` exceeds
``[planner] dt_s``; ``plans_skipped_busy``: plans not started because the last was still running;
``plans_cut_by_deadline``: anytime plans that returned their best so far at ``deadline_ms``),
``frame_to_update_ms_p95`` <= 50, ``fraction_time_target_in_footprint`` >= 0.5 and
``rms_position_error_m_after_acquisition`` <= 10 m. ``hog_core_share`` is the CPU share the
CPU-bound process took of the shared core (the companion had at most the rest).

Usage: ``benchmarks/slow_companion.py --json out/bench/slow_companion.json [--duration 180]
[--seed 7] [--shared-core 0] [--sim-core 1] [--video rtp|sim] [--out out/bench/slow_companion]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

# benchmarks/camera.py would shadow the camera package when this file runs as a script
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from companion.live.demo import SCENARIO, run_demo  # noqa: E402
from companion.pipeline.config import load_companion_config  # noqa: E402
from companion.pipeline.scoring import read_jsonl  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")
TARGETS = {
    "setpoint_rate_hz": (">=", 9.5),
    "plans_over_period": ("<=", 0),
    "frame_to_update_ms_p95": ("<=", 50.0),
    "fraction_time_target_in_footprint": (">=", 0.5),
    "rms_position_error_m_after_acquisition": ("<=", 10.0),
}


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds a running process has used."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def start_hog(core: int) -> subprocess.Popen:
    """A CPU-bound process (a pure-Python busy loop) on ``core``."""
    return subprocess.Popen(
        [sys.executable, "-c", "while True: pass"],
        stdin=subprocess.DEVNULL,
        preexec_fn=lambda: os.sched_setaffinity(0, {core}),
    )


def plan_figures(steps_path: Path, dt_s: float, counters: dict) -> dict:
    """The plans' lateness against their control period, from the companion's steps.jsonl."""
    ms = [r["plan_ms"] for r in read_jsonl(steps_path) if r.get("kind") == "plan"]
    return {
        "plans": len(ms),
        "plan_ms_max": max(ms) if ms else None,
        "control_period_ms": 1e3 * dt_s,
        "plans_over_period": sum(1 for m in ms if m > 1e3 * dt_s),
        "plans_skipped_busy": counters.get("plans_skipped_busy", 0),
        "plans_cut_by_deadline": counters.get("plans_cut_by_deadline", 0),
    }


def verdict(figures: dict) -> dict:
    """Each target with its value and whether it is met."""
    out = {}
    for key, (op, bound) in TARGETS.items():
        v = figures.get(key)
        met = v is not None and (v >= bound if op == ">=" else v <= bound)
        out[key] = {"value": v, "target": f"{op} {bound}", "met": bool(met)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the JSON here")
    ap.add_argument("--out", type=Path, default=Path("out/bench/slow_companion"))
    ap.add_argument("--duration", type=float, default=180.0, help="sim seconds to fly")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--shared-core", type=int, default=0, help="the companion's and the hog's")
    ap.add_argument("--sim-core", type=int, default=1, help="the simulator's own core")
    ap.add_argument("--video", choices=("rtp", "sim"), default="rtp")
    ap.add_argument("--scenario", type=Path, default=SCENARIO)
    args = ap.parse_args(argv)
    cores = os.sched_getaffinity(0)
    for flag, core in (("--shared-core", args.shared_core), ("--sim-core", args.sim_core)):
        if core not in cores:
            print(
                f"error: {flag} {core}: not one of this machine's cores {sorted(cores)}",
                file=sys.stderr,
            )
            return 2
    if args.shared_core == args.sim_core:
        print(f"error: --sim-core {args.sim_core}: must differ from --shared-core", file=sys.stderr)
        return 2
    cfg = load_companion_config(args.scenario)
    load_before = list(os.getloadavg())
    hog = start_hog(args.shared_core)
    wall0 = time.monotonic()
    try:
        demo = run_demo(
            args.out,
            args.duration,
            1.0,
            args.scenario,
            args.seed,
            web=None,
            video=args.video,
            cpus={"companion": {args.shared_core}, "flightsim": {args.sim_core}},
        )
        hog_share = cpu_seconds(hog.pid) / (time.monotonic() - wall0)
    finally:
        hog.kill()
        hog.wait(timeout=10)
    comp = json.loads((args.out / "companion" / "summary.json").read_text())
    keys = (
        "setpoint_rate_hz",
        "frame_to_update_ms_p95",
        "fraction_time_target_in_footprint",
        "rms_position_error_m_after_acquisition",
        "time_to_first_detection_s",
        "detections",
        "frames_processed",
        "frames_dropped",
        "plan_ms_p50",
        "plan_ms_p95",
        "mean_entropy",
    )
    figures = {k: demo.get(k) for k in keys}
    counters = comp.get("counters", {})
    figures.update(
        plan_figures(args.out / "companion" / "steps.jsonl", cfg.planner["dt_s"], counters)
    )
    out = {
        "figures": figures,
        "targets": verdict(figures),
        "all_met": all(v["met"] for v in verdict(figures).values()),
        "hog_core_share": hog_share,
        "cores": {"companion_and_hog": args.shared_core, "flightsim": args.sim_core},
        "load_before": load_before,
        "load_after": list(os.getloadavg()),
        "seed": args.seed,
        "duration_s": args.duration,
        "video": args.video,
        "scenario": str(args.scenario),
        "counters": counters,
        "demo_summary": str(args.out / "summary.json"),
        "versions": demo["versions"],
    }
    report_json(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
