"""Soak run: a long lockstep flight with bounded memory (or, with ``--live``, the two processes).

    .venv/bin/python benchmarks/soak.py --json out/bench/soak.json [--sim-s 3600] [--scenario demo]
    .venv/bin/python benchmarks/soak.py --live --json out/bench/soak_live.json [--speedup 8]

``--live``: `flightsim run --speedup K` and `companion run --engage` (as `make demo` starts
them: MAVLink on UDP, frames on TCP, 127.0.0.1) fly ``--sim-s`` of sim time. Every
``--sample-s / --speedup`` wall seconds both processes (and the companion's planner child) are
read from /proc: VmRSS, open file descriptors, threads. Sample times are put on the sim clock
through the simulator's flight.tlog (its ATTITUDE stamps against the tlog's wall times), which
also gives the SET_ATTITUDE_TARGETs it received from the companion per sim minute. Every
``--reengage-s`` wall seconds the companion gets SIGUSR1 (engage), as an operator would send
after a link loss: on a loaded machine a simulator descheduled for 0.4 s is a silent autopilot,
and the companion stops commanding until told (its engagement states are in the JSON).
JSON: per process
``rss_growth_mb_per_hour`` (least squares after ``--warmup-s`` of sim, per sim hour, up to the
companion's end), RSS, fds and threads at the first sample after warm-up and at the last, their
ranges after warm-up;
``setpoints_per_s_by_minute``; the realtime factor reached (sim s per wall s); the exit codes;
the load average at the start and end. The lockstep mode is described below.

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
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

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
    ap.add_argument("--live", action="store_true", help="flightsim run + companion run")
    ap.add_argument("--speedup", type=float, default=8.0, help="--live: sim s per wall s")
    ap.add_argument(
        "--reengage-s", type=float, default=10.0,
        help="--live: SIGUSR1 (engage) every S wall s, as an operator would after a link loss",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.live:
        return live_soak(args)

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


# --------------------------------------------------------------------------------- --live
def proc_stats(pid: int) -> dict | None:
    """VmRSS (MB) and its parts (RssAnon: the heap and anonymous maps, where a leak shows;
    RssFile: the pages of mapped files, libraries' code among them, which a process touches more
    of as it runs code paths for the first time), threads and open file descriptors of a live
    process; None once it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    if "VmRSS" not in fields:
        return None  # exited, not yet reaped
    return {
        "rss_mb": int(fields["VmRSS"].split()[0]) / 1024.0,
        "rss_anon_mb": int(fields["RssAnon"].split()[0]) / 1024.0,
        "rss_file_mb": int(fields["RssFile"].split()[0]) / 1024.0,
        "threads": int(fields["Threads"]),
        "fds": fds,
    }


def planner_pid(pid: int) -> int | None:
    """The companion's planner process: its child started by multiprocessing's spawn_main
    (the other child, the resource tracker, is not sampled)."""
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            for child in Path(f"/proc/{pid}/task/{task}/children").read_text().split():
                if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                    return int(child)
    except (FileNotFoundError, ProcessLookupError):
        pass
    return None


def tlog_scan(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From a flight.tlog (8-byte big-endian unix us, then a MAVLink 2 frame): wall and boot
    times of the simulator's ATTITUDE, and the wall times of the SET_ATTITUDE_TARGETs the
    companion (component 191) sent. A raw scan: pymavlink would take minutes on an hour's log."""
    data = path.read_bytes()
    wall, boot, setpoints = [], [], []
    i, n = 0, len(data)
    while i + 8 + 12 <= n:
        t_us = int.from_bytes(data[i : i + 8], "big")
        j = i + 8
        if data[j] != 0xFD:  # MAVLink 1 or garbage: the simulator writes MAVLink 2 only
            break
        length, flags = data[j + 1], data[j + 2]
        comp = data[j + 6]
        msg_id = int.from_bytes(data[j + 7 : j + 10], "little")
        end = j + 12 + length + (13 if flags & 0x01 else 0)
        if msg_id == 30 and comp == 1 and length >= 4:  # ATTITUDE: time_boot_ms first
            wall.append(t_us * 1e-6)
            boot.append(int.from_bytes(data[j + 10 : j + 14], "little") * 1e-3)
        elif msg_id == 82 and comp == 191:  # SET_ATTITUDE_TARGET from the companion
            setpoints.append(t_us * 1e-6)
        i = end
    order = np.argsort(wall)
    return np.asarray(wall)[order], np.asarray(boot)[order], np.asarray(setpoints)


def series_summary(t_sim: np.ndarray, rows: list[dict], warmup_s: float) -> dict:
    """Growth, first and last values after warm-up, and ranges, of one process's samples."""
    keep = [i for i, t in enumerate(t_sim) if t >= warmup_s and rows[i] is not None]
    if len(keep) < 3:
        return {"samples": len(keep), "rss_growth_mb_per_hour": None}
    t = t_sim[keep]
    rss = np.array([rows[i]["rss_mb"] for i in keep])
    first, last = rows[keep[0]], rows[keep[-1]]
    parts = {
        f"{part}_growth_mb_per_hour": growth_mb_per_hour(
            t, np.array([rows[i][part] for i in keep]), warmup_s
        )
        for part in ("rss_anon_mb", "rss_file_mb")
    }
    return {
        "samples": len(keep),
        "rss_growth_mb_per_hour": growth_mb_per_hour(t, rss, warmup_s),
        **parts,
        "rss_mb_first_last": [first["rss_mb"], last["rss_mb"]],
        "rss_mb_max": float(rss.max()),
        "fds_first_last": [first["fds"], last["fds"]],
        "fds_range": [min(rows[i]["fds"] for i in keep), max(rows[i]["fds"] for i in keep)],
        "threads_first_last": [first["threads"], last["threads"]],
        "threads_range": [
            min(rows[i]["threads"] for i in keep),
            max(rows[i]["threads"] for i in keep),
        ],
    }


def live_soak(args: argparse.Namespace) -> int:
    """``--live``: the two real processes for ``--sim-s`` of sim time (module docstring)."""
    import signal
    import socket
    import tempfile

    from companion.live.demo import Child, free_port
    from infotrack.bundled import SCENARIOS_DIR, resolve_bundled
    from infotrack.runlog import versions

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # `timeout`: stop the children
    scenario = resolve_bundled(args.scenario, SCENARIOS_DIR)
    out = Path(tempfile.mkdtemp(prefix="soak-live-"))
    mav_port, video_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    py = sys.executable
    load0 = os.getloadavg()
    comp = Child(
        "companion",
        [py, "-m", "companion", "run", "--connect", f"udpin:127.0.0.1:{mav_port}",
         "--video", f"sim://127.0.0.1:{video_port}", "--config", str(scenario), "--engage",
         "--out", str(out / "companion"), "--duration", str(args.sim_s),
         "--seed", str(args.seed), "--no-overlay"],
        out / "companion.log",
    )  # fmt: skip
    sim = Child(
        "flightsim",
        [py, "-m", "flightsim", "run", str(scenario), "--speedup", str(args.speedup),
         "--duration", str(args.sim_s + 30.0), "--out", str(out / "sim"),
         "--mavlink", f"udpout:127.0.0.1:{mav_port}", "--video-port", str(video_port),
         "--seed", str(args.seed)],
        out / "flightsim.log",
    )  # fmt: skip
    wall0 = time.monotonic()
    samples: list[dict] = []
    budget = args.sim_s / args.speedup * 8.0 + 300.0  # a loaded machine may not keep pace
    period = args.sample_s / args.speedup
    try:
        next_engage = time.monotonic() + args.reengage_s
        while comp.proc.poll() is None and time.monotonic() - wall0 < budget:
            planner = planner_pid(comp.proc.pid)
            samples.append(
                {
                    "unix_s": time.time(),
                    "companion": proc_stats(comp.proc.pid),
                    "planner": proc_stats(planner) if planner else None,
                    "flightsim": proc_stats(sim.proc.pid),
                }
            )
            finishing = (out / "companion" / "summary.json").is_file()  # its own handlers gone
            started = "tracking:" in (out / "companion.log").read_text()  # handlers installed
            due = args.reengage_s > 0 and time.monotonic() >= next_engage
            if due and started and not finishing:
                comp.proc.send_signal(signal.SIGUSR1)  # the operator's re-engage (kill -USR1)
                next_engage += args.reengage_s
            time.sleep(period)
        finished = comp.proc.poll() is not None
    finally:
        comp_rc = comp.stop()
        sim_rc = sim.stop()
    wall = time.monotonic() - wall0
    w, b, sp = tlog_scan(out / "sim" / "flight.tlog")
    t_sim = np.interp([s["unix_s"] for s in samples], w, b) if len(w) else np.zeros(len(samples))
    sp_sim = np.interp(sp, w, b) if len(w) else np.zeros(0)
    minutes = min(int(b[-1] // 60), int(args.sim_s // 60)) if len(b) else 0
    per_minute = [
        float(np.count_nonzero((sp_sim >= 60 * k) & (sp_sim < 60 * (k + 1))) / 60.0)
        for k in range(minutes)
    ]
    running = t_sim < args.sim_s - 5.0  # the companion's end: its plots and summary are no soak
    kept = [s for s, keep in zip(samples, running, strict=True) if keep]
    t_sim = t_sim[running]
    samples = kept
    procs = {
        name: series_summary(t_sim, [s[name] for s in samples], args.warmup_s)
        for name in ("companion", "planner", "flightsim")
    }
    summary_path = out / "companion" / "summary.json"
    comp_summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    sim_span = float(b[-1] - b[0]) if len(b) > 1 else 0.0
    result = {
        "companion_rss_growth_mb_per_hour": procs["companion"]["rss_growth_mb_per_hour"],
        "flightsim_rss_growth_mb_per_hour": procs["flightsim"]["rss_growth_mb_per_hour"],
        "processes": procs,
        "setpoints_per_s_by_minute": per_minute,
        "setpoints_per_s_min_max": [min(per_minute), max(per_minute)] if per_minute else None,
        "sim_s": sim_span,
        "wall_s": wall,
        "realtime_factor": sim_span / (w[-1] - w[0]) if len(w) > 1 else None,
        "speedup_asked": args.speedup,
        "companion_finished": finished,
        "exit_codes": {"companion": comp_rc, "flightsim": sim_rc},
        "companion_summary": {
            k: comp_summary.get(k)
            for k in (
                "frames_processed",
                "frames_dropped",
                "detections",
                "setpoints_sent",
                "setpoint_rate_hz",
                "planner_failures",
                "planner_restarts",
            )
        },
        "engagement_states": [state for _, state in comp_summary.get("engagement_history", [])],
        "samples": {
            "sim_s": t_sim.tolist(),
            **{name: [s[name] for s in samples] for name in ("companion", "planner", "flightsim")},
        },
        "scenario": str(scenario),
        "seed": args.seed,
        "versions": versions(),
        "loadavg_start": list(load0),
        "loadavg_end": list(os.getloadavg()),
        "out": str(out),
    }
    shown = (
        "companion_rss_growth_mb_per_hour",
        "flightsim_rss_growth_mb_per_hour",
        "setpoints_per_s_min_max",
        "sim_s",
        "wall_s",
        "realtime_factor",
    )
    report_json(result, args.json, shown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
