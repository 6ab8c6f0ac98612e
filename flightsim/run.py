"""`flightsim run`: the simulator as a SITL process, paced by the wall clock times K.

One thread runs the loop: one autopilot tick of the Simulation, then the MAVLink endpoint reads
and answers every link and sends the streams that are due, then the tick's camera frames go to
the frame server (and the recorder), then the loop sleeps until wall time catches up with
sim time / K. Frame clients are served by their own threads and can never stall the loop.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

from infotrack.config import UserError
from infotrack.frame_wire import FrameGimbal
from infotrack.mavlink.signing import load_signing_key

log = logging.getLogger(__name__)

DEFAULT_MAVLINK = ("udpout:127.0.0.1:14550", "tcpin:127.0.0.1:5760")
DEFAULT_VIDEO_PORT = 5600
DEFAULT_VIDEO_OUT = "rtp://127.0.0.1:5600"
MAX_LAG_S = 1.0  # behind the schedule by more than this (wall): stop catching up, rebase, count
WARMUP_SIM_S = 2.0  # pacing is also reported from this much sim time on (first renders are slow)


def add_parser(subparsers: Any) -> None:
    """Register `flightsim run`."""
    p = subparsers.add_parser(
        "run",
        help="run a scenario as a SITL process (MAVLink endpoint + camera frame stream)",
        description=(
            "Run SCENARIO paced by the wall clock times K, speaking MAVLink like ArduPlane SITL "
            "on every --mavlink endpoint, serving camera frames on TCP 127.0.0.1:P (the private "
            "stream) and, with --video-out rtp://HOST:PORT, sending them as H.264 over RTP (with "
            "an SDP file in --out). Writes truth.jsonl, flight.tlog and summary.json (and with "
            "--record camera.mp4 + frames.csv) to --out. Stops after --duration sim seconds, or "
            "on Ctrl-C / SIGTERM."
        ),
    )
    p.add_argument("scenario", help="scenario TOML file or bundled name (demo, paper-sim2, ...)")
    p.add_argument(
        "--mavlink",
        action="extend",
        nargs="+",
        metavar="URL",
        help=(
            "pymavlink connection string(s), each bidirectional; repeat or list several "
            f"(default: {' and '.join(DEFAULT_MAVLINK)})"
        ),
    )
    p.add_argument(
        "--video-port",
        type=int,
        default=DEFAULT_VIDEO_PORT,
        metavar="P",
        help=f"TCP port of the frame stream on 127.0.0.1 (default {DEFAULT_VIDEO_PORT}; 0 = any "
        "free port, logged; -1 = no frame stream)",
    )
    p.add_argument(
        "--video-out",
        action="append",
        nargs="?",
        const=DEFAULT_VIDEO_OUT,
        metavar="URL",
        help=f"also send the camera as H.264 over RTP/UDP to rtp://HOST:PORT (repeatable; without "
        f"a URL {DEFAULT_VIDEO_OUT}, where QGroundControl listens); the RTP timestamp of each "
        "frame is its sim exposure time (90 kHz) and the SDP players need is written to --out "
        "(stream.sdp, then stream-2.sdp, ...)",
    )
    p.add_argument(
        "--video-encoding",
        choices=("jpeg", "raw"),
        default="jpeg",
        help="frame payload encoding (default jpeg)",
    )
    p.add_argument(
        "--jpeg-quality", type=int, default=90, metavar="Q", help="JPEG quality 1-100 (default 90)"
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="K",
        help="sim seconds per wall second (default 1, like SITL --speedup)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S sim seconds (default: run until interrupted)",
    )
    p.add_argument(
        "--out", default=None, metavar="DIR", help="output directory (default out/run-SCENARIO)"
    )
    p.add_argument(
        "--record", action="store_true", help="also write camera.mp4 and frames.csv to --out"
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help="MAVLink 2 signing: 32-byte key file or passphrase file (SHA-256, as MAVProxy); "
        "unsigned or wrongly signed messages are then ignored and counted",
    )
    p.add_argument("--seed", type=int, default=None, help="override the scenario seed")
    p.add_argument(
        "--vehicle",
        choices=("jsbsim", "kinematic"),
        default="jsbsim",
        help="flight-dynamics backend (default jsbsim)",
    )
    p.add_argument(
        "--max-telemetry-hz",
        type=float,
        default=None,
        metavar="HZ",
        help="no message faster than HZ per sim second on any link, whatever SET_MESSAGE_INTERVAL "
        "or REQUEST_DATA_STREAM asks (accepted all the same): a radio-limited or busy autopilot",
    )
    p.add_argument(
        "--wait-for-peer",
        action="store_true",
        help="hold the sim clock at 0 until a MAVLink peer sends its first message (as ArduPilot "
        "SITL waits for a connection on its first serial port); heartbeats go out each wall "
        "second meanwhile",
    )
    p.set_defaults(func=run_command)


def _check_args(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.speedup) and 0.01 <= args.speedup <= 1000.0):
        raise UserError(f"--speedup {args.speedup}: must be between 0.01 and 1000")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UserError(f"--duration {args.duration}: must be a positive number of seconds")
    if not -1 <= args.video_port <= 65535:
        raise UserError(f"--video-port {args.video_port}: must be 0-65535 (or -1 for none)")
    if not 1 <= args.jpeg_quality <= 100:
        raise UserError(f"--jpeg-quality {args.jpeg_quality}: must be 1-100")
    from infotrack.rtp_video import parse_rtp_url

    for url in args.video_out or []:
        parse_rtp_url(url)
    cap = args.max_telemetry_hz
    if cap is not None and not (math.isfinite(cap) and 0.1 <= cap <= 1000.0):
        raise UserError(f"--max-telemetry-hz {cap}: must be between 0.1 and 1000")


class _StopFlag:
    """Set by SIGINT/SIGTERM so the loop ends cleanly and the files are closed."""

    def __init__(self) -> None:
        self.stop = False

    def __call__(self, signum: int, frame: Any) -> None:
        self.stop = True


def run_command(args: argparse.Namespace) -> int:
    """Entry point of `flightsim run`."""
    _check_args(args)
    from flightsim.frame_server import FrameServer
    from flightsim.mavlink.endpoint import MavlinkEndpoint
    from flightsim.recording import TlogWriter, TruthWriter, VideoRecorder, truth_record
    from flightsim.scenario import load_scenario
    from flightsim.sim import Simulation

    scenario = load_scenario(args.scenario)
    key = load_signing_key(args.signing_key) if args.signing_key else None
    out = Path(args.out) if args.out else Path("out") / f"run-{Path(args.scenario).stem}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create: {exc.strerror}") from None

    want_frames = args.video_port >= 0 or args.record or bool(args.video_out)
    sim = Simulation(scenario, vehicle=args.vehicle, camera="rendered" if want_frames else "none")
    seed = scenario.seed if args.seed is None else args.seed
    sim.reset(seed=seed)

    stop = _StopFlag()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)

    tlog = TlogWriter(out / "flight.tlog")
    truth = TruthWriter(out / "truth.jsonl")
    recorder = None
    if args.record:
        recorder = VideoRecorder(out, scenario.rates.camera_hz, gimbal=sim.gimbal is not None)
    endpoint = None
    frames = None
    outs: list = []
    try:
        # the RTP outputs and their SDP files exist before the first heartbeat goes out, so a
        # companion that starts on the heartbeat finds them
        for i, url in enumerate(args.video_out or []):
            outs.append(_open_video_out(url, scenario, out / _sdp_name(i)))
        endpoint = MavlinkEndpoint(
            sim,
            scenario.home,
            args.mavlink or DEFAULT_MAVLINK,
            tlog=tlog,
            signing_key=key,
            loiter_radius_m=scenario.autopilot.loiter_radius_m,
            max_roll_deg=math.degrees(scenario.autopilot.roll_limit_rad),
            max_telemetry_hz=args.max_telemetry_hz,
        )
        if args.video_port >= 0:
            frames = FrameServer(
                args.video_port, encoding=args.video_encoding, jpeg_quality=args.jpeg_quality
            )
        ready = {
            "mavlink": [link.url for link in endpoint.links],
            "video": None if frames is None else f"tcp:127.0.0.1:{frames.port}",
            "video_out": [{"url": o.url, "sdp": str(o.sdp_path)} for o in outs],
            "out": str(out),
        }
        (out / "endpoints.json").write_text(json.dumps(ready) + "\n", encoding="utf-8")
        print(f"flightsim run: ready {json.dumps(ready)}", flush=True)
        pacing = _loop(args, sim, endpoint, frames, outs, recorder, truth, truth_record, stop)
    finally:
        for o in outs:
            o.close()
        if frames is not None:
            frames.close()
        if endpoint is not None:
            endpoint.close()
        tlog.close()
        truth.close()
        if recorder is not None:
            recorder.close()
    summary = _summary(args, scenario, seed, sim, endpoint, frames, recorder, pacing)
    summary["video_out"] = [o.stats() for o in outs]
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    log.info(
        "stopped at sim %.1f s; speedup %.3f (asked %.3g)",
        sim.time_s,
        pacing["achieved_speedup"],
        args.speedup,
    )
    return 0


def _sdp_name(i: int) -> str:
    return "stream.sdp" if i == 0 else f"stream-{i + 1}.sdp"


def _open_video_out(url: str, scenario, sdp_path: Path):
    from flightsim.rtp_out import RtpVideoOut

    cam = scenario.camera
    return RtpVideoOut(url, cam.width, cam.height, scenario.rates.camera_hz, sdp_path)


def _loop(args, sim, endpoint, frames, outs, recorder, truth, truth_record, stop) -> dict:
    """Tick, serve, publish, record, pace; returns the pacing figures."""
    k = float(args.speedup)
    sim_t0 = sim.time_s
    wall_t0 = time.monotonic()
    anchor_wall, anchor_sim = wall_t0, sim_t0
    late_resets = 0
    sleep_s = 0.0
    ticks = 0
    warm: tuple[float, float] | None = None
    endpoint.service()
    held_s = 0.0
    if args.wait_for_peer:
        held_s = _hold_until_peer(endpoint, stop)
        wall_t0 = anchor_wall = time.monotonic()
    while not stop.stop:
        if args.duration is not None and sim.time_s - sim_t0 >= args.duration - 1e-9:
            break
        new_frames = sim.tick()
        ticks += 1
        if sim.crashed:
            log.warning("the aircraft hit the ground at sim %.2f s: stopping", sim.time_s)
            stop.stop = True
        endpoint.steer()
        endpoint.service()
        for fr in new_frames:
            if fr.image is None:
                continue
            g = fr.pose.gimbal
            if frames is not None:
                wire = (
                    None if g is None else FrameGimbal(g.roll, g.pitch, g.yaw, g.yaw_in_earth_frame)
                )
                frames.publish(fr.seq, fr.time_s, fr.image, wire)
            for o in outs:
                o.publish(fr.seq, fr.time_s, fr.image)
            if recorder is not None:
                recorder.write(fr.seq, fr.time_s, fr.image, None if g is None else (g.pitch, g.yaw))
        ap = sim.autopilot
        state = sim.vehicle_state()
        gimbal = None if sim.gimbal is None else sim.gimbal.record(state.yaw)
        truth.write(truth_record(sim.time_s, state, sim.target_truth(), ap.mode, ap.armed, gimbal))
        target_wall = anchor_wall + (sim.time_s - anchor_sim) / k
        delay = target_wall - time.monotonic()
        if delay > 0:
            time.sleep(delay)
            sleep_s += delay
        elif delay < -MAX_LAG_S:
            anchor_wall, anchor_sim = time.monotonic(), sim.time_s  # fell behind: rebase
            late_resets += 1
        if warm is None and sim.time_s - sim_t0 >= WARMUP_SIM_S:
            warm = (time.monotonic(), sim.time_s)
    now = time.monotonic()
    wall = now - wall_t0
    sim_elapsed = sim.time_s - sim_t0
    steady = None
    if warm is not None and now > warm[0] and sim.time_s > warm[1]:
        steady = (sim.time_s - warm[1]) / (now - warm[0])
    return {
        "speedup": k,
        "achieved_speedup": sim_elapsed / wall if wall > 0 else float("nan"),
        "achieved_speedup_after_warmup": steady,
        "sim_time_s": sim_elapsed,
        "wall_time_s": wall,
        "ticks": ticks,
        "idle_fraction": sleep_s / wall if wall > 0 else 0.0,
        "late_resets": late_resets,
        "held_for_peer_s": held_s,
        "crashed": bool(sim.crashed),
    }


def _hold_until_peer(endpoint, stop) -> float:
    """Serve the links at sim time 0, a heartbeat each wall second, until one peer speaks;
    returns the wall seconds held."""
    log.info("waiting for a MAVLink peer (the sim clock holds at 0)")
    start = next_beat = time.monotonic()
    while not stop.stop and endpoint.stats.received == 0:
        if time.monotonic() >= next_beat:
            for link in endpoint.links:
                endpoint.send_named(link, "HEARTBEAT")
            next_beat += 1.0
        time.sleep(0.01)
        endpoint.service()
    if not stop.stop:
        log.info("MAVLink peer heard after %.2f s: the sim clock starts", time.monotonic() - start)
    return time.monotonic() - start


def _summary(args, scenario, seed, sim, endpoint, frames, recorder, pacing) -> dict[str, Any]:
    from importlib.metadata import version

    import jsbsim
    import pymavlink

    st = endpoint.stats
    return {
        "command": "flightsim run",
        "argv": sys.argv[1:],
        "scenario": str(scenario.path),
        "seed": seed,
        "vehicle": args.vehicle,
        "max_telemetry_hz": args.max_telemetry_hz,
        "pacing": pacing,
        "mavlink": {
            "links": [link.url for link in endpoint.links],
            "received": st.received,
            "sent": st.sent,
            "bad_packets": st.bad_packets,
            "rejected_signature": st.rejected_signature,
            "commands": st.commands,
            "commands_unsupported": st.commands_unsupported,
            "attitude_targets": st.attitude_targets,
            "attitude_targets_ignored": st.attitude_targets_ignored,
            "attitude_targets_invalid": st.attitude_targets_invalid,
            "gimbal": None if endpoint.gimbal is None else endpoint.gimbal.stats.as_dict(),
            "input_deferred": st.input_deferred,
            "signing": endpoint.signing_key is not None,
            "autopilot_targets_accepted": sim.autopilot.targets_accepted,
            "autopilot_targets_ignored": sim.autopilot.targets_ignored,
            "autopilot_targets_rejected": sim.autopilot.targets_rejected,
            "by_type": st.by_type,
        },
        "frames": None if frames is None else frames.stats(),
        "recorded_frames": None if recorder is None else recorder.count,
        "versions": {
            "infotrack": version("infotrack"),
            "jsbsim": getattr(jsbsim, "__version__", "?"),
            "pymavlink": getattr(pymavlink, "__version__", "?"),
            "python": sys.version.split()[0],
        },
    }
