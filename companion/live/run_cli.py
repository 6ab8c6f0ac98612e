"""The `companion run` command line: its arguments and the run's life (signals, start, run,
close, plots) around ``LiveRun``."""

from __future__ import annotations

import argparse
import logging
import signal
import time

from companion.live.checkpoint import add_checkpoint_arguments
from companion.live.run import LiveRun
from companion.pipeline.config import load_companion_config
from companion.web.options import add_web_arguments
from infotrack.bundled import SCENARIOS_DIR, resolve_bundled
from infotrack.config import UserError

log = logging.getLogger("companion.live.run")


def run_command(args: argparse.Namespace) -> int:
    cfg = load_companion_config(args.config)
    run = LiveRun(args, cfg)

    def on_signal(signum, _frame) -> None:
        if signum == signal.SIGUSR1 and run.engagement is not None:
            run.engagement.request_engage()
            log.info("SIGUSR1: engage requested")
        else:
            run.stop.set()

    previous = {
        s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1)
    }
    try:
        run.start()
        summary = run.run()
    finally:
        run.close()
        for s, h in previous.items():
            signal.signal(s, h)
    run.plots()
    print(
        f"companion run: {summary['frames_processed']} frames, {summary['detections']} detections, "
        f"{summary['setpoints_sent']} setpoints -> {run.out}"
    )
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser(
        "run",
        help="track live: MAVLink autopilot + video source",
        description="Live tracking against the bundled sim or a real ArduPlane/PX4 autopilot.",
    )
    p.add_argument(
        "--connect", required=True, help="pymavlink connection string, e.g. udpin:127.0.0.1:14550"
    )
    p.add_argument(
        "--video",
        required=True,
        help="rtp://HOST:PORT or FILE.sdp (H.264 over RTP), sim://HOST:PORT (the simulator's "
        "private stream), udp:// or rtsp:// URL, device index, /dev/videoN, a GStreamer "
        "pipeline (with '!'; needs an OpenCV built with GStreamer) or a video file",
    )
    p.add_argument(
        "--config",
        help="scenario TOML or bundled name (camera, roads, [prior], [tracker], [planner], "
        "[companion])",
    )
    p.add_argument("--autopilot", choices=("auto", "ardupilot", "px4"), default="auto")
    p.add_argument("--engage", action="store_true", help="command the aircraft (default: advisory)")
    p.add_argument("--out", default=None, help="run directory (default out/run-<time>)")
    p.add_argument("--signing-key", help="MAVLink 2 signing key file (32 bytes or a passphrase)")
    p.add_argument(
        "--duration", type=float, default=0.0, help="stop after S seconds of autopilot time"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the filter and planner")
    p.add_argument("--no-overlay", action="store_true", help="do not write overlay.mp4")
    add_web_arguments(p, live=True)
    add_checkpoint_arguments(p)

    def func(args: argparse.Namespace) -> int:
        if args.out is None:
            args.out = f"out/run-{time.strftime('%Y%m%d-%H%M%S')}"
        if args.duration < 0:
            raise UserError(f"--duration {args.duration}: must be >= 0")
        if args.config is not None and not resolve_bundled(args.config, SCENARIOS_DIR).is_file():
            raise UserError(f"--config {args.config}: file not found (nor a bundled scenario)")
        return run_command(args)

    p.set_defaults(func=func)
