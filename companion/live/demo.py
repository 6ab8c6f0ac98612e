"""`make demo`: the bundled simulator and the companion as two real processes over 127.0.0.1.

Starts `flightsim run configs/scenarios/demo.toml` (MAVLink on UDP, the camera as H.264 over
RTP/UDP, as a camera on a real aircraft sends it) and `companion run --connect udpin:...
--video rtp://... --engage` (``video="sim"``: the private TCP frame stream, ``--video sim://``,
instead), flies ``duration`` seconds of sim
time at ``speedup``, stops both by PID with bounded waits, scores the companion's estimates against
the simulator's truth.jsonl and writes ``out/demo/summary.json`` beside the plots, the overlay
video and both tlogs.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from companion.pipeline.config import load_companion_config
from companion.pipeline.scoring import read_jsonl, score_run
from infotrack.bundled import CONFIGS_DIR, SCENARIOS_DIR
from infotrack.config import UserError
from infotrack.runlog import make_run_dir, versions, write_json

SCENARIO = SCENARIOS_DIR / "demo.toml"
DEMO_WEB_PORT = 8765  # the demo's live view, http://127.0.0.1:8765/
VIDEO_PATHS = {
    "rtp": "H.264 over RTP/UDP (flightsim --video-out, companion --video rtp://)",
    "sim": "the private TCP frame stream (companion --video sim://)",
}


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Child:
    """A child process with its log file, stopped by its own PID; ``cpus``: the cores it (and
    the processes it starts) may run on (None: any)."""

    def __init__(
        self, name: str, cmd: list[str], log_path: Path, cpus: set[int] | None = None
    ) -> None:
        self.name = name
        self.log_path = log_path
        self._log = log_path.open("w")
        pin = None if cpus is None else (lambda: os.sched_setaffinity(0, cpus))
        self.proc = subprocess.Popen(
            cmd,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            preexec_fn=pin,
        )

    def wait(self, timeout_s: float) -> int | None:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout_s: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            if self.wait(timeout_s) is None:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._log.close()
        return self.proc.returncode

    def tail(self, n: int = 5) -> str:
        self._log.flush()
        return "\n".join(self.log_path.read_text().splitlines()[-n:])


def web_port(preferred: int = DEMO_WEB_PORT) -> int:
    """The demo's view on its usual port when that is free, else on any free one."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", preferred))
        except OSError:
            return free_port(socket.SOCK_STREAM)
    return preferred


def run_demo(
    out: Path,
    duration_s: float,
    speedup: float,
    scenario: Path,
    seed: int,
    web: int | None = DEMO_WEB_PORT,
    video: str = "rtp",
    cpus: dict[str, set[int]] | None = None,
) -> dict:
    """Fly the demo; ``web``: serve the companion's web view on this port (None: no view);
    ``video``: "rtp" (H.264 over RTP/UDP) or "sim" (the private TCP frame stream); ``cpus``:
    the cores of "companion" and of "flightsim" (benchmarks/slow_companion.py; None: any)."""
    if video not in VIDEO_PATHS:
        raise UserError(f"--video {video}: expected one of {', '.join(VIDEO_PATHS)}")
    out = make_run_dir(out)
    for sub in ("sim", "companion"):
        shutil.rmtree(out / sub, ignore_errors=True)
    mav_port = free_port(socket.SOCK_DGRAM)
    if video == "rtp":
        video_port = free_port(socket.SOCK_DGRAM)
        comp_video = f"rtp://127.0.0.1:{video_port}"
        sim_video = ["--video-port", "-1", "--video-out", comp_video]
    else:
        video_port = free_port(socket.SOCK_STREAM)
        comp_video = f"sim://127.0.0.1:{video_port}"
        sim_video = ["--video-port", str(video_port)]
    web_args: list[str] = []
    if web is not None:
        port = web_port(web) if web else free_port(socket.SOCK_STREAM)
        web_args = ["--web", f"127.0.0.1:{port}", "--web-truth", str(out / "sim" / "truth.jsonl")]
        print(f"demo: live view at http://127.0.0.1:{port}/ while the demo runs", flush=True)
    py = sys.executable
    # the companion starts first and waits for the sim's heartbeat, and the sim holds its clock
    # at 0 until the companion speaks (--wait-for-peer), so the companion's prior (and its clock
    # of the flight) starts with the sim's, however long either takes to start
    comp = Child(
        "companion",
        [
            py,
            "-m",
            "companion",
            "run",
            "--connect",
            f"udpin:127.0.0.1:{mav_port}",
            "--video",
            comp_video,
            "--config",
            str(scenario),
            "--engage",
            "--out",
            str(out / "companion"),
            "--duration",
            str(duration_s),
            "--seed",
            str(seed),
            *web_args,
        ],
        out / "companion.log",
        (cpus or {}).get("companion"),
    )
    wall0 = time.monotonic()
    sim = None
    try:
        sim = Child(
            "flightsim",
            [
                py,
                "-m",
                "flightsim",
                "run",
                str(scenario),
                "--speedup",
                str(speedup),
                "--duration",
                str(duration_s + 15.0),
                "--out",
                str(out / "sim"),
                "--mavlink",
                f"udpout:127.0.0.1:{mav_port}",
                *sim_video,
                "--seed",
                str(seed),
                "--wait-for-peer",
            ],
            out / "flightsim.log",
            (cpus or {}).get("flightsim"),
        )
        ready = out / "sim" / "endpoints.json"
        deadline = time.monotonic() + 60
        while not (ready.is_file() and ready.read_text().endswith("\n")):
            if sim.proc.poll() is not None or time.monotonic() > deadline:
                raise UserError(f"flightsim run did not start:\n{sim.tail()}")
            time.sleep(0.1)
        budget = duration_s / speedup * 3.0 + 120.0
        rc = comp.wait(budget)
        if rc is None:
            raise UserError(f"companion run did not finish within {budget:.0f} s wall")
        if rc != 0:
            raise UserError(f"companion run failed (exit {rc}):\n{comp.tail()}")
    finally:
        comp.stop()
        if sim is not None:
            sim.stop()
    wall_s = time.monotonic() - wall0
    return summarise(out, scenario, duration_s, speedup, seed, wall_s, video)


def summarise(
    out: Path,
    scenario: Path,
    duration_s: float,
    speedup: float,
    seed: int,
    wall_s: float,
    video: str = "rtp",
) -> dict:
    cfg = load_companion_config(scenario)
    comp = json.loads((out / "companion" / "summary.json").read_text())
    sim_summary = out / "sim" / "summary.json"
    sim = json.loads(sim_summary.read_text()) if sim_summary.is_file() else {}
    sent = (sim.get("video_out") or [None])[0] if video == "rtp" else sim.get("frames")
    steps = read_jsonl(out / "companion" / "steps.jsonl")
    truth = read_jsonl(out / "sim" / "truth.jsonl")
    score = score_run(steps, truth, cfg.camera)
    summary = {
        "command": "make demo",
        "scenario": str(
            scenario.relative_to(CONFIGS_DIR.parent)
            if scenario.is_relative_to(CONFIGS_DIR.parent)
            else scenario
        ),
        "seed": seed,
        "speedup": speedup,
        "video": VIDEO_PATHS[video],
        "sim_duration_s": comp["autopilot_time_s"],
        "requested_duration_s": duration_s,
        "wall_s": wall_s,
        "detections": comp["detections"],
        "frames_processed": comp["frames_processed"],
        "frames_dropped": comp["frames_dropped"],
        "frames_corrupt": comp.get("frames_corrupt"),
        # frames the simulator rendered but did not send (its encoder queue was full)
        "frames_dropped_by_sender": None if sent is None else sent.get("dropped"),
        "video_counters": comp.get("video_counters"),
        "time_to_first_detection_s": comp["time_to_first_detection_s"],
        "fraction_time_target_in_footprint": score["fraction_time_target_in_footprint"],
        "rms_position_error_m_after_acquisition": score["rms_position_error_m_after_acquisition"],
        "mean_entropy": comp["mean_entropy"],
        "setpoints_sent": comp["setpoints_sent"],
        "setpoint_rate_hz": comp["setpoint_rate_hz"],
        "plan_ms_p50": comp["plan_ms_p50"],
        "plan_ms_p95": comp["plan_ms_p95"],
        "frame_to_update_ms_p95": comp["frame_to_update_ms_p95"],
        # the planner's predicted costs against the realised ones (None: no predictions)
        "calibration": comp.get("calibration"),
        "web_view": comp.get("web_view"),
        "score": score,
        "companion": {
            k: comp[k]
            for k in (
                "engagement_history",
                "handed_back",
                "reseeds",
                "filter_recoveries",
                "frames_no_pose",
                "airspeed_commands_sent",
                "airspeed_commanded_mps",
            )
        },
        "config": cfg.raw,
        "versions": versions(),
        "files": {
            "track_plot": "companion/track.png",
            "cost_plot": "companion/costs.png",
            "calibration_plot": (
                "companion/calibration.png" if comp.get("calibration") is not None else None
            ),
            "overlay_video": "companion/overlay.mp4",
            "steps": "companion/steps.jsonl",
            "sim_tlog": "sim/flight.tlog",
            "companion_tlog": "companion/companion.tlog",
            "truth": "sim/truth.jsonl",
        },
    }
    write_json(out / "summary.json", summary)
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m companion.demo", description=__doc__)
    p.add_argument("--out", default="out/demo")
    p.add_argument("--duration", type=float, default=180.0, help="sim seconds to fly")
    p.add_argument("--speedup", type=float, default=1.0, help="sim seconds per wall second")
    p.add_argument("--scenario", default=str(SCENARIO))
    p.add_argument("--seed", type=int, default=7)
    p.add_argument(
        "--web-port",
        type=int,
        default=DEMO_WEB_PORT,
        help=f"port of the live web view on 127.0.0.1 (default {DEMO_WEB_PORT}, or any free one "
        "if taken; 0: any free port; -1: no view)",
    )
    p.add_argument(
        "--video",
        choices=tuple(VIDEO_PATHS),
        default="rtp",
        help="the camera's path: rtp (H.264 over RTP/UDP, as on a real aircraft; default) or "
        "sim (the private TCP frame stream of the lockstep experiments)",
    )
    args = p.parse_args(argv)
    web = None if args.web_port < 0 else args.web_port
    try:
        s = run_demo(
            Path(args.out),
            args.duration,
            args.speedup,
            Path(args.scenario),
            args.seed,
            web,
            args.video,
        )
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    keys = (
        "sim_duration_s",
        "wall_s",
        "detections",
        "time_to_first_detection_s",
        "fraction_time_target_in_footprint",
        "rms_position_error_m_after_acquisition",
        "setpoint_rate_hz",
        "plan_ms_p50",
        "frame_to_update_ms_p95",
        "frames_dropped",
    )
    cal = s.get("calibration") or {}
    rows = [(k, s[k]) for k in keys]
    rows += [(f"calibration_{k}", cal.get(k)) for k in ("bias_nat", "coverage_90", "n_plans")]
    for k, v in rows:
        print(f"  {k:40s} {v:.3f}" if isinstance(v, float) else f"  {k:40s} {v}")
    out = Path(args.out)
    print(
        f"demo: summary {out / 'summary.json'}; plots {out / 'companion' / 'track.png'}, "
        f"{out / 'companion' / 'costs.png'}, {out / 'companion' / 'calibration.png'}; "
        f"video {out / 'companion' / 'overlay.mp4'}; "
        f"tlog {out / 'sim' / 'flight.tlog'}"
    )
    return 0
