"""Warm restart in the demo: `companion run` killed with SIGKILL after it found the car, restarted
with ``--resume``; how soon the target is back in the estimate, and whether it had to search.

Usage: ``python benchmarks/warm_restart.py --json PATH [--after-acquisition 60] [--restart-delay 1]
[--seed 7] [--speedup 1] [--engage-again] [--scenario FILE]``.

Real processes on 127.0.0.1, as `make demo` runs them: `flightsim run demo` (JSBSim, rendered
camera on the sim:// stream, MAVLink on UDP) and `companion run --engage` (checkpointing every 2 s
of autopilot time). ``--after-acquisition`` seconds of sim time after the companion's first
detection its PID gets SIGKILL; ``--restart-delay`` wall seconds later the same command starts
again with ``--resume`` (without ``--engage`` unless ``--engage-again``: the resumed companion is
advisory) and runs ``--resumed-duration`` seconds. Times are on the simulator's clock (its
truth.jsonl, flushed per line, read at the kill and at the restart). Keys written:
- ``acquisition_s``, ``killed_at_s``, ``restarted_at_s``, ``restart_delay_sim_s``;
- ``checkpoint_filter_time_s`` and ``checkpoint_age_at_kill_s``; ``gap_s`` (what the resumed
  filter predicted over, autopilot time) and ``gap_clock``;
- ``first_resumed_frame_s`` and ``restart_to_first_frame_s`` (the process start-up included);
- ``error_at_first_resumed_frame_m`` and its ``spread_at_first_resumed_frame_m`` (sqrt of the
  trace of the particle covariance); ``error_at_restart_plus_3s_m``: the estimate in force 3 s of
  sim time after the restart (the last frame processed by then; null if none was);
  ``max_error_first_3s_after_first_frame_m``;
- ``search_happened``: the resumed cloud spread beyond ``SEARCH_SPREAD_M`` in its first 10 s, or
  was re-seeded (a prior's spread is hundreds of metres); ``fresh_start_error_m``: the distance of
  the prior's mean (the first run's first estimate) from the target at the first resumed frame,
  what a restart without ``--resume`` would start from; ``first_detection_after_restart_s``;
- ``resumed_mode_requests``, ``resumed_setpoints`` (0 when advisory), ``engagement_at_checkpoint``;
- ``reengage_signals_to_first``: SIGUSR1s sent to the first companion while its link looked lost
  (a starved machine), before the kill;
- ``loadavg`` before and after; ``out``: the run directories.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.live.demo import Child, free_port  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402

SCENARIO = ROOT / "configs" / "scenarios" / "demo.toml"
SEARCH_SPREAD_M = 50.0


def jsonl_rows(path: Path) -> list[dict]:
    """The complete lines of a growing JSON-lines file (a partial last line is left out)."""
    if not path.is_file():
        return []
    data = path.read_bytes()
    data = data[: data.rfind(b"\n") + 1]
    return [json.loads(x) for x in data.splitlines() if x.strip()]


def last_time(path: Path) -> float | None:
    rows = jsonl_rows(path)
    return float(rows[-1]["time_s"]) if rows else None


def truth_at(truth: list[dict], t: float) -> np.ndarray:
    times = np.array([r["time_s"] for r in truth])
    j = min(int(np.searchsorted(times, t)), len(times) - 1)
    return np.asarray(truth[j]["target"]["position_ne"], float)


def frame_errors(steps: list[dict], truth: list[dict]) -> list[tuple[float, float, float]]:
    """(time, error m, spread m) of every processed frame."""
    out = []
    for s in steps:
        if s["kind"] != "frame":
            continue
        err = float(
            np.linalg.norm(np.asarray(s["estimate"]["mean_ne"]) - truth_at(truth, s["time_s"]))
        )
        spread = float(np.sqrt(max(np.trace(np.asarray(s["estimate"]["cov_ne"])), 0.0)))
        out.append((float(s["time_s"]), err, spread))
    return out


def companion_cmd(
    scenario: Path, mav: int, vid: int, out: Path, seed: int, *extra: str
) -> list[str]:
    return [
        sys.executable,
        "-m",
        "companion",
        "run",
        "--connect",
        f"udpin:127.0.0.1:{mav}",
        "--video",
        f"sim://127.0.0.1:{vid}",
        "--config",
        str(scenario),
        "--out",
        str(out),
        "--seed",
        str(seed),
        "--no-overlay",
        *extra,
    ]


def wait_for(cond, timeout_s: float, what: str, procs: list[Child]) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        for p in procs:
            if p.proc.poll() is not None:
                raise RuntimeError(f"{p.name} exited ({p.proc.returncode}) {what}:\n{p.tail(15)}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"not {what} within {timeout_s:.0f} s")
        time.sleep(0.05)


def kill_and_resume(
    out: Path,
    *,
    scenario: Path = SCENARIO,
    after_acquisition_s: float = 60.0,
    restart_delay_s: float = 1.0,
    resumed_duration_s: float = 15.0,
    seed: int = 7,
    speedup: float = 1.0,
    engage_again: bool = False,
    acquisition_timeout_s: float = 240.0,
) -> dict:
    """Fly, kill the companion by PID with SIGKILL, resume it; the figures above."""
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    mav, vid = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    first, second, sim_out = out / "first", out / "resumed", out / "sim"
    truth_path, steps1 = sim_out / "truth.jsonl", first / "steps.jsonl"
    c1 = Child(
        "companion", companion_cmd(scenario, mav, vid, first, seed, "--engage"), out / "first.log"
    )
    sim = c2 = None
    try:
        sim_cmd = [sys.executable, "-m", "flightsim", "run", str(scenario), "--speedup"]
        sim_cmd += [str(speedup), "--duration", "600", "--out", str(sim_out), "--mavlink"]
        sim_cmd += [f"udpout:127.0.0.1:{mav}", "--video-port", str(vid), "--seed", str(seed)]
        sim = Child("flightsim", sim_cmd, out / "sim.log")
        acq: list[float] = []

        reengaged = [0, -math.inf]  # SIGUSR1 sent, when last

        def acquired() -> bool:
            frames = [s for s in jsonl_rows(steps1) if s["kind"] == "frame"]
            if not acq:
                acq.extend(s["time_s"] for s in frames if s["used"] is not None)
            if frames and frames[-1]["engagement"] == "link_lost":
                # a starved machine made the link look lost: engage again, as an operator would
                if time.monotonic() - reengaged[1] > 5.0:
                    os.kill(c1.proc.pid, signal.SIGUSR1)
                    reengaged[0] += 1
                    reengaged[1] = time.monotonic()
            return bool(acq) and (last_time(truth_path) or 0.0) >= acq[0] + after_acquisition_s

        wait_for(acquired, acquisition_timeout_s / speedup + 60.0, "acquired + waited", [c1, sim])
        os.kill(c1.proc.pid, signal.SIGKILL)
        c1.wait(10.0)
        killed_at = last_time(truth_path)
        time.sleep(restart_delay_s)
        extra = ["--resume", str(first), "--duration", str(resumed_duration_s)]
        extra += ["--engage"] if engage_again else []
        restarted_at = last_time(truth_path)
        c2 = Child(
            "companion",
            companion_cmd(scenario, mav, vid, second, seed, *extra),
            out / "resumed.log",
        )
        rc = c2.wait(resumed_duration_s / speedup * 4 + 90.0)
        if rc != 0:
            raise RuntimeError(f"resumed companion exited {rc}:\n{c2.tail(15)}")
    finally:
        for p in (c1, c2, sim):
            if p is not None:
                p.stop()
    truth = jsonl_rows(truth_path)
    summary = json.loads((second / "summary.json").read_text())
    resumed = summary["resumed_from"] or {}
    prior = next(s for s in jsonl_rows(steps1) if s["kind"] == "frame")["estimate"]["mean_ne"]
    errs = frame_errors(jsonl_rows(second / "steps.jsonl"), truth)
    t0 = errs[0][0] if errs else None
    by_3s = [e for e in errs if e[0] <= restarted_at + 3.0]
    window = [e for e in errs if t0 is not None and e[0] <= t0 + 3.0]
    early = [e for e in errs if t0 is not None and e[0] <= t0 + 10.0]
    first_det = summary["time_to_first_detection_s"]
    return {
        "acquisition_s": acq[0],
        "killed_at_s": killed_at,
        "restarted_at_s": restarted_at,
        "restart_delay_sim_s": restarted_at - killed_at,
        "checkpoint_filter_time_s": resumed.get("filter_time_s"),
        "checkpoint_age_at_kill_s": killed_at - resumed["filter_time_s"] if resumed else None,
        "gap_s": resumed.get("gap_s"),
        "gap_clock": resumed.get("gap_clock"),
        "first_resumed_frame_s": t0,
        "restart_to_first_frame_s": t0 - restarted_at if t0 is not None else None,
        "error_at_first_resumed_frame_m": errs[0][1] if errs else None,
        "spread_at_first_resumed_frame_m": errs[0][2] if errs else None,
        "error_at_restart_plus_3s_m": by_3s[-1][1] if by_3s else None,
        "max_error_first_3s_after_first_frame_m": max(e[1] for e in window) if window else None,
        "search_happened": bool(
            any(e[2] > SEARCH_SPREAD_M for e in early) or summary["reseeds"] > 0
        ),
        "max_spread_first_10s_m": max(e[2] for e in early) if early else None,
        "fresh_start_error_m": (
            float(np.linalg.norm(np.asarray(prior) - truth_at(truth, t0))) if t0 else None
        ),
        "first_detection_after_restart_s": (
            first_det + (t0 - restarted_at) if first_det is not None and t0 is not None else None
        ),
        "reengage_signals_to_first": reengaged[0],
        "resumed_frames": summary["frames_processed"],
        "resumed_detections": summary["detections"],
        "resumed_mode_requests": summary["counters"].get("mode_requests", 0),
        "resumed_setpoints": summary["setpoints_sent"],
        "resumed_engagement_history": summary["engagement_history"],
        "engagement_at_checkpoint": (resumed.get("engagement_at_checkpoint") or {}).get("state"),
        "scenario": str(scenario),
        "speedup": speedup,
        "seed": seed,
        "loadavg": {"before": load0, "after": os.getloadavg()},
        "out": str(out),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", type=Path, required=True)
    p.add_argument("--out", type=Path, default=None, help="run directories (default: a temp dir)")
    p.add_argument("--after-acquisition", type=float, default=60.0)
    p.add_argument("--restart-delay", type=float, default=1.0)
    p.add_argument("--resumed-duration", type=float, default=15.0)
    p.add_argument("--scenario", type=Path, default=SCENARIO)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--engage-again", action="store_true")
    args = p.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="warm-restart-"))
    result = kill_and_resume(
        out,
        scenario=args.scenario,
        after_acquisition_s=args.after_acquisition,
        restart_delay_s=args.restart_delay,
        resumed_duration_s=args.resumed_duration,
        seed=args.seed,
        speedup=args.speedup,
        engage_again=args.engage_again,
    )
    report_json(result, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
