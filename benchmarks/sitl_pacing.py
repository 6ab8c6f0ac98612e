"""SITL pacing benchmark: `flightsim run --speedup K` as a real process on 127.0.0.1.

Usage: ``python benchmarks/sitl_pacing.py --json PATH [--scenario demo] [--k-max 40]``.

Each run is a fresh `flightsim run` (JSBSim vehicle, rendered camera; 30 s of sim time at K = 1,
20 s of wall time at the higher K) with a MAVLink UDP link and the frame stream; a client thread
reads every frame (JPEG, 10 fps of sim time) so the video path is really exercised (whole
messages, not decoded: the client's CPU is not the simulator's). Keys written:
- ``runs``: one row per K: ``speedup`` asked, ``achieved_speedup`` (sim time / wall time over the
  whole run, from the run's summary.json), ``achieved_speedup_after_warmup`` (from 2 s of sim time
  on: the first renders generate ground tiles; it includes catching up the warm-up lag, so it
  can exceed K), ``frames_received`` by the client,
  ``frames_dropped`` by the server, ``idle_fraction`` (time the loop slept), ``late_resets``.
- ``k1_error``: |achieved / 1 - 1| at K = 1 (the issue asks <= 1 %).
- ``k10_achieved``: achieved speedup at K = 10 with video (the issue asks >= 10).
- ``highest_k_keeping_pace``: the largest K tried (10, then up in steps of 2) whose whole-run
  achieved speedup is within 1 % of K while streaming video.
- ``loadavg``: os.getloadavg() before and after (the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from infotrack.frame_wire import HEADER, unpack_header  # noqa: E402
from infotrack.frame_wire import recv_exact as _exact  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _reader(port: int, counter: list[int], stop: threading.Event) -> None:
    deadline = time.monotonic() + 60.0
    while not stop.is_set():
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
            break
        except OSError:
            if time.monotonic() > deadline:
                return
            time.sleep(0.05)
    sock.settimeout(30.0)
    try:
        while True:  # whole messages, not decoded: the client's CPU is not the sim's to measure
            header = unpack_header(_exact(sock, HEADER.size))
            _exact(sock, header.header_size - HEADER.size + header.payload_size)
            counter[0] += 1
    except (ConnectionError, OSError):
        pass
    finally:
        sock.close()


def run_once(scenario: str, k: float, sim_s: float, out: Path) -> dict:
    """One paced run with a video client; the run's pacing figures and frame counts."""
    video = _free_port(socket.SOCK_STREAM)
    udp = _free_port(socket.SOCK_DGRAM)
    cmd = [
        sys.executable, "-m", "flightsim", "run", scenario,
        "--mavlink", f"udpout:127.0.0.1:{udp}", "--video-port", str(video),
        "--speedup", str(k), "--duration", str(sim_s), "--out", str(out),
    ]  # fmt: skip
    counter = [0]
    stop = threading.Event()
    reader = threading.Thread(target=_reader, args=(video, counter, stop), daemon=True)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    reader.start()
    try:
        _, err = proc.communicate(timeout=sim_s / k + 120.0)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20.0)
    stop.set()
    reader.join(timeout=10.0)
    if proc.returncode != 0:
        raise SystemExit(f"flightsim run failed (K={k}): {err.decode()[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    p = summary["pacing"]
    return {
        "speedup": k,
        "sim_time_s": p["sim_time_s"],
        "achieved_speedup": p["achieved_speedup"],
        "achieved_speedup_after_warmup": p["achieved_speedup_after_warmup"],
        "idle_fraction": p["idle_fraction"],
        "late_resets": p["late_resets"],
        "frames_received": counter[0],
        "frames_dropped": summary["frames"]["dropped"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="where to write the figures")
    ap.add_argument("--scenario", default="demo")
    ap.add_argument("--k-max", type=float, default=40.0, help="stop raising K here")
    args = ap.parse_args()
    load_before = os.getloadavg()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        runs.append(run_once(args.scenario, 1.0, 30.0, Path(tmp) / "k1"))
        k, best = 10.0, None
        while k <= args.k_max:
            r = run_once(args.scenario, k, 20.0 * k, Path(tmp) / f"k{k:g}")  # 20 s of wall time
            runs.append(r)
            if r["achieved_speedup"] < 0.99 * k:
                break
            best = k
            k += 2.0
    k1 = runs[0]["achieved_speedup_after_warmup"] or runs[0]["achieved_speedup"]
    result = {
        "runs": runs,
        "k1_error": abs(runs[0]["achieved_speedup"] - 1.0),
        "k1_error_after_warmup": abs(k1 - 1.0),
        "k10_achieved": runs[1]["achieved_speedup"],
        "k10_achieved_after_warmup": runs[1]["achieved_speedup_after_warmup"],
        "highest_k_keeping_pace": best,
        "loadavg": {"before": load_before, "after": os.getloadavg()},
        "cpus": os.cpu_count(),
    }
    report_json(result, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
