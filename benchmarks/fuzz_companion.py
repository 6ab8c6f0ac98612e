"""Companion fuzz: a real `companion run`, engaged against `flightsim run`, under attack.

    .venv/bin/python benchmarks/fuzz.py --target companion --packets 100000 --json PATH

Each case flies two flights on the same seed (scenario, sim and companion seeds): a clean one and
an attacked one. In both, the companion (`--engage`) reads the simulator's frames through a
man-in-the-middle TCP proxy (``FrameProxy``) and its MAVLink on UDP; the simulator also sends its
telemetry to this script, which follows the sim clock. From ``--attack-at`` for ``--attack-s``
seconds of sim time the attacked flight gets:

- on the companion's MAVLink socket, ``--packets`` datagrams spread evenly over the window (drawn
  before the flight): half the hostile mix of benchmarks/fuzz.py from a foreign sender
  (255/190), half forged with the autopilot's own ids (1/1): that same mix re-stamped (a
  HEARTBEAT with absurd type, autopilot and mode among it) and absurd telemetry
  (``absurd_forgery``: ATTITUDEs stamped near the sim clock with one field or more impossible,
  GLOBAL_POSITION_INTs near the clock off the globe, plausible ones stamped far off the clock,
  HEARTBEATs of another vehicle type or firmware, COMMAND_ACKs of commands never sent, airspeed
  PARAM_VALUEs that are no airspeed, TIMESYNC answers to no request, HOME_POSITION off the globe);
- in the cases ``signed`` (both ends with ``--signing-key``) and ``unsigned-plausible`` also
  plausible forgeries (``plausible_forgery``: telemetry stamped on the clock with a false pose,
  HEARTBEATs reporting a mode change, refusals of the companion's commands, airspeed limits that
  exclude the real ones, a confirmed clock restart). Without signing nothing tells them from the
  autopilot's own packets: ``unsigned-plausible`` measures what they do, and is left out of the
  overall figures; with signing none may be accepted;
- on its video input, ``--frame-fraction`` of the frames corrupted (bytes flipped), truncated
  (cut with the header unchanged, so the stream loses its framing, sometimes with the
  connection; or cut with the size fixed), oversized (a payload of gigabytes claimed; a valid
  image twice the camera's size; absurd dimensions in the header).

A flight whose engagement the machine's load ended before the attack (setpoints stopped for over
1 s: the link judged lost; a clean flight: before its end) is flown again, up to ``--refly``
times (counted).

JSON, per case and overall (the worst of ``unsigned`` and ``signed``): ``crashes`` (a process
exited non-zero, the companion did not finish by itself, or wrote no summary), ``packets_sent``,
``setpoint_rate_ratio`` (SET_ATTITUDE_TARGETs the simulator received per sim second during the
attack / in the ``--before-s`` before it), ``estimate_rms_shift_m`` (RMS distance, at the frames
both processed from the attack's start to the end of the flight, between the attacked
companion's estimate and its counterfactual: the same filter, config and seed run by `companion
replay` on the same flight's clean inputs, the frames the simulator sent (``FrameProxy``'s tee)
and its flight.tlog; see
fuzz_companion_analysis.py), ``bad_commands_sent`` (``bad_commands``: from the simulator's
flight.tlog, what the companion sent from the attack's start to the end of the flight window
that the clean flight did not: a setpoint with a non-finite or non-unit quaternion, a roll beyond
``max_roll_deg``, another type_mask or target; DO_SET_MODEs beyond the clean flight's; a
DO_CHANGE_SPEED outside the autopilot's airspeed limits; a command id the clean flight never
sent; the engagement histories are in the JSON too), ``estimate_rms_shift_before_m`` (the same
before the attack), ``estimate_rms_shift_clean_m`` (the clean flight against its own
counterfactual: what a live run and the replay of its inputs differ by with no attack at all),
``estimate_rms_shift_two_flights_m`` (the attacked estimate against the clean flight's: two live
flights on one seed fly apart, so this carries their drift) and, with ``--floor``, a second
clean flight's ``floor_rms_shift_m`` against the first over the attack window.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
from pymavlink import mavutil

from companion.live.demo import Child, free_port
from companion.pipeline.config import load_companion_config
from infotrack.bundled import SCENARIOS_DIR, resolve_bundled
from infotrack.frame_wire import ENCODINGS, HEADER, pack_header, recv_exact, unpack_header
from infotrack.geodesy import Home
from infotrack.runlog import report_json, versions


def _analysis():
    """benchmarks/fuzz_companion_analysis.py, loaded by path (benchmarks/ is off the path)."""
    import importlib.util

    path = Path(__file__).with_name("fuzz_companion_analysis.py")
    spec = importlib.util.spec_from_file_location("fuzz_companion_analysis", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_a = _analysis()
COMPANION_COMPONENT = _a.COMPANION_COMPONENT
bad_commands, commanding_stopped, companion_traffic = (
    _a.bad_commands,
    _a.commanding_stopped,
    _a.companion_traffic,
)
estimates, replayed_estimates, rms_shift, setpoint_rate = (
    _a.estimates,
    _a.replayed_estimates,
    _a.rms_shift,
    _a.setpoint_rate,
)
mavlink = mavutil.mavlink
NAN, INF = float("nan"), float("inf")
CASES = ("unsigned", "signed", "unsigned-plausible")


class Attacker:
    """Draws the flood ahead of the flight (drawing is the slow part; the flood loop only sends):
    packet i is due at sim time ``t0 + i / n * span`` and its clock-near stamps are near that."""

    def __init__(self, mix, rng: np.random.Generator, plausible: bool, home: Home) -> None:
        self.mix = mix
        self.rng = rng
        self.plausible = plausible
        self.home = home
        self.foreign = mix.Encoder()
        self.forger = mix.Encoder(*mix.AUTOPILOT_IDS)
        self.counts: Counter = Counter()

    def plan(self, n: int, t0_s: float, span_s: float) -> list[bytes]:
        out: list[bytes] = []
        while len(out) < n:
            now_ms = int(1000 * (t0_s + len(out) / n * span_s))
            r = self.rng.random()
            if r < 0.5:
                out.append(self.mix.hostile_packet(self.rng, self.foreign))
                self.counts["foreign_mix"] += 1
            elif r < 0.7:
                out.append(self.mix.hostile_packet(self.rng, self.forger))
                self.counts["forged_mix"] += 1
            elif r < 0.9 or not self.plausible:
                out.append(self.mix.absurd_forgery(self.rng, self.forger, now_ms))
                self.counts["forged_absurd"] += 1
            else:
                out.extend(self.mix.plausible_forgery(self.rng, self.forger, now_ms, self.home))
                self.counts["forged_plausible"] += 1
        return out[:n]


# ---------------------------------------------------------------------------- video attack
class FrameProxy:
    """A TCP man in the middle between the simulator's frame server and the companion.

    One connection to the simulator, kept for the whole flight, reads every frame; each goes to
    the companion's connection of the moment (none while it reconnects: lost, as on a real
    link), and while ``attack`` is set ``fraction`` of them are spoiled (``_spoil``). Every frame
    read is also written, as the simulator sent it, to ``tee`` (a JPEG payload as NNNNNN.jpg,
    its seq and time in frames.csv): the clean input of the flight's counterfactual. Frames are
    parsed with infotrack.frame_wire, so the proxy keeps its own framing whatever it sends on.
    """

    KINDS = ("corrupt", "truncated", "short", "huge_claim", "big_image", "absurd_dims")

    def __init__(
        self, upstream_port: int, rng: np.random.Generator, fraction: float, tee: Path
    ) -> None:
        self.upstream_port = upstream_port
        self.rng = rng
        self.fraction = fraction
        self.tee = tee
        tee.mkdir(parents=True, exist_ok=True)
        self._tee_times = open(tee / "frames.csv", "w", encoding="ascii")
        self._tee_times.write("seq,time_us\n")
        self.attack = threading.Event()
        self.counters: Counter = Counter()
        self._stop = threading.Event()
        self._client: socket.socket | None = None
        self._lock = threading.Lock()
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(4)
        self.listener.settimeout(0.2)
        self.port = self.listener.getsockname()[1]
        self._threads = [
            threading.Thread(target=self._accept, name="frame-proxy", daemon=True),
            threading.Thread(target=self._pump, name="frame-proxy-upstream", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.counters["connections"] += 1
            with self._lock:
                old, self._client = self._client, client
            if old is not None:
                old.close()

    def _upstream(self) -> socket.socket | None:
        """The simulator's frame server, once it listens (it starts after this proxy)."""
        while not self._stop.is_set():
            try:
                up = socket.create_connection(("127.0.0.1", self.upstream_port), timeout=1.0)
                up.settimeout(None)
                return up
            except OSError:
                time.sleep(0.1)
        return None

    def _pump(self) -> None:
        upstream = self._upstream()
        n = 0
        try:
            while upstream is not None and not self._stop.is_set():
                head = recv_exact(upstream, HEADER.size)
                h = unpack_header(head)
                extra = recv_exact(upstream, h.header_size - HEADER.size)
                payload = recv_exact(upstream, h.payload_size)
                if h.encoding == ENCODINGS["jpeg"]:
                    (self.tee / f"{n:06d}.jpg").write_bytes(payload)
                    self._tee_times.write(f"{h.seq},{h.timestamp_us}\n")
                    n += 1
                with self._lock:
                    client = self._client
                if client is None:
                    self.counters["no_client"] += 1
                    continue
                try:
                    if self.attack.is_set() and self.rng.random() < self.fraction:
                        kind = self.KINDS[int(self.rng.integers(len(self.KINDS)))]
                        self.counters[kind] += 1
                        if self._spoil(client, kind, h, head + extra, payload):
                            self._drop(client)  # the connection cut: the companion reconnects
                    else:
                        client.sendall(head + extra + payload)
                        self.counters["forwarded"] += 1
                except OSError:
                    self._drop(client)
        except (OSError, ValueError):
            self.counters["pump_ended"] += 1
        finally:
            self._tee_times.close()
            if upstream is not None:
                upstream.close()

    def _drop(self, client: socket.socket) -> None:
        with self._lock:
            if self._client is client:
                self._client = None
        client.close()

    def _spoil(self, client: socket.socket, kind: str, h, head: bytes, payload: bytes) -> bool:
        """Send one spoiled frame; True when the connection is then cut."""
        rng = self.rng
        if kind == "corrupt":  # bytes flipped, the header intact
            raw = bytearray(payload)
            for i in rng.integers(0, len(raw), int(rng.integers(1, 9))):
                raw[i] ^= int(rng.integers(1, 256))
            client.sendall(head + bytes(raw))
        elif kind == "truncated":  # cut with the header unchanged: the framing is lost
            client.sendall(head + payload[: int(rng.integers(1, len(payload)))])
            if rng.random() < 0.5:
                return True  # ... and the sender gone
        elif kind == "short":  # cut, with the size fixed to what is sent
            cut = payload[: int(rng.integers(1, len(payload)))]
            client.sendall(self._header(h, h.width, h.height, len(cut)) + cut)
        elif kind == "huge_claim":  # gigabytes announced
            size = int(rng.integers(2**30, 2**32 - 1))
            client.sendall(self._header(h, h.width, h.height, size) + payload)
        elif kind == "big_image":  # a whole, valid JPEG twice the camera's size
            img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                return False
            big = cv2.resize(img, (2 * img.shape[1], 2 * img.shape[0]))
            _ok, buf = cv2.imencode(".jpg", big)
            data = buf.tobytes()
            client.sendall(self._header(h, big.shape[1], big.shape[0], len(data)) + data)
        else:  # the real payload under absurd dimensions
            w, h2 = int(rng.integers(1, 65536)), int(rng.integers(1, 65536))
            client.sendall(self._header(h, w, h2, len(payload)) + payload)
        return False

    @staticmethod
    def _header(h, width: int, height: int, size: int) -> bytes:
        return pack_header(h.seq, h.timestamp_us, h.encoding, width, height, size)

    def close(self) -> None:
        self._stop.set()
        self.listener.close()
        with self._lock:
            client, self._client = self._client, None
        if client is not None:
            client.close()
        for t in self._threads:
            t.join(timeout=2.0)


# ------------------------------------------------------------------------------ one flight
class SimClock:
    """Follows the simulator's clock from its telemetry on a second MAVLink link."""

    def __init__(self) -> None:
        self.port = free_port(socket.SOCK_DGRAM)
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}")
        self.boot_ms: int | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-clock", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
            except Exception:
                continue
            if msg is not None:
                self.boot_ms = msg.time_boot_ms

    def wait_for(self, sim_s: float, deadline: float, alive) -> bool:
        while time.monotonic() < deadline and alive():
            if self.boot_ms is not None and self.boot_ms / 1000.0 >= sim_s:
                return True
            time.sleep(0.01)
        return False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


def fly(args, case: str, attack: bool, out: Path, mix, key: Path | None, home: Home) -> dict:
    """One flight; the attack (if any) runs in [attack_at, attack_at + attack_s) of sim time."""
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    mav_port, video_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    rng = np.random.default_rng([args.seed, 1 + CASES.index(case)])
    proxy = FrameProxy(video_port, rng, args.frame_fraction, out / "frames_sent")
    clock = SimClock()
    duration = args.attack_at + args.attack_s + args.after_s
    signing = ["--signing-key", str(key)] if key is not None else []
    comp = Child(
        "companion",
        [py, "-m", "companion", "run", "--connect", f"udpin:127.0.0.1:{mav_port}",
         "--video", f"sim://127.0.0.1:{proxy.port}", "--config", str(args.scenario_path),
         "--engage", "--out", str(out / "companion"), "--duration", str(duration),
         "--seed", str(args.seed), "--no-overlay", *signing],
        out / "companion.log",
    )  # fmt: skip
    sim = Child(
        "flightsim",
        [py, "-m", "flightsim", "run", str(args.scenario_path), "--speedup", str(args.speedup),
         "--duration", str(duration + 20.0), "--out", str(out / "sim"),
         "--mavlink", f"udpout:127.0.0.1:{mav_port}", f"udpout:127.0.0.1:{clock.port}",
         "--video-port", str(video_port), "--seed", str(args.seed), *signing],
        out / "flightsim.log",
    )  # fmt: skip
    attacker = Attacker(mix, rng, case != "unsigned", home) if attack else None
    flood = attacker.plan(args.packets, args.attack_at, args.attack_s) if attacker else []
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = send_errors = 0
    both_alive = lambda: comp.proc.poll() is None and sim.proc.poll() is None  # noqa: E731
    wall_budget = duration / args.speedup * 3.0 + 120.0
    deadline = time.monotonic() + wall_budget
    flood_wall = [None, None]
    try:
        if clock.wait_for(args.attack_at, deadline, both_alive) and attacker is not None:
            proxy.attack.set()
            flood_wall[0] = time.monotonic()
            end_s = args.attack_at + args.attack_s
            slice_s = 0.01
            while both_alive() and clock.boot_ms / 1000.0 < end_s:
                t = clock.boot_ms / 1000.0
                due = int(args.packets * min(1.0, (t - args.attack_at + slice_s) / args.attack_s))
                for pkt in flood[sent:due]:
                    try:
                        sock.sendto(pkt, ("127.0.0.1", mav_port))
                    except OSError:
                        send_errors += 1  # a full socket buffer: lost, as on a real link
                    sent += 1
                time.sleep(slice_s)
            for pkt in flood[sent:] if both_alive() else []:  # the window's last slice
                try:
                    sock.sendto(pkt, ("127.0.0.1", mav_port))
                except OSError:
                    send_errors += 1
                sent += 1
            proxy.attack.clear()
            flood_wall[1] = time.monotonic()
        comp.wait(max(1.0, deadline - time.monotonic()))
    finally:
        sock.close()
        comp_rc, early = comp.proc.poll(), comp.proc.poll() is None
        comp_rc = comp.stop()
        sim_rc = sim.stop()
        clock.close()
        proxy.close()
    return {
        "out": out,
        "companion_exit": comp_rc,
        "companion_stopped_by_us": early,
        "sim_exit": sim_rc,
        "packets_sent": sent,
        "send_errors": send_errors,
        "flood_wall_s": (flood_wall[1] - flood_wall[0]) if flood_wall[1] else None,
        "mix": dict(attacker.counts) if attacker else {},
        "frames_spoiled": {k: v for k, v in proxy.counters.items()},
    }


def signing_key(dir_: Path, seed: int) -> Path:
    """A 32-byte key file (mode 600) both ends are given in the signed case."""
    path = dir_ / "signing.key"
    path.write_bytes(np.random.default_rng([seed, 99]).bytes(32))
    path.chmod(0o600)
    return path


def flight_failed(f: dict) -> bool:
    """A crash: a process exited non-zero, the companion did not finish by itself, no summary."""
    summary = f["out"] / "companion" / "summary.json"
    return bool(
        f["companion_exit"] != 0
        or f["companion_stopped_by_us"]
        or f["sim_exit"] not in (0, None)
        or not summary.is_file()
    )


def run_case(args, case: str, mix, tmp: Path, home: Home, cfg) -> dict:
    key = signing_key(tmp, args.seed) if case == "signed" else None
    flights = {"clean": False, "attacked": True}
    if args.floor:
        flights["clean2"] = False
    a0, a1 = args.attack_at, args.attack_at + args.attack_s
    end = a1 + args.after_s
    done, reflown, crashes = {}, {n: [] for n in flights}, 0
    for name, attack in flights.items():
        for attempt in range(args.refly + 1):
            done[name] = fly(args, case, attack, tmp / case / f"{name}-{attempt}", mix, key, home)
            crashes += flight_failed(done[name])  # every attempt's: a crash is never flown away
            tlog = done[name]["out"] / "sim" / "flight.tlog"
            stopped = commanding_stopped(
                companion_traffic(tlog), a0 - args.before_s, a0 if attack else end
            )
            if stopped is None:
                break
            reflown[name].append(round(stopped, 1))  # the load stopped it before any attack
    est = {k: estimates(f["out"] / "companion" / "steps.jsonl") for k, f in done.items()}
    traffic = {k: companion_traffic(f["out"] / "sim" / "flight.tlog") for k, f in done.items()}
    summaries = {
        k: json.loads(p.read_text())
        for k, f in done.items()
        if (p := f["out"] / "companion" / "summary.json").is_file()
    }
    # each flight against the same filter on its own clean inputs (the counterfactual)
    replayed = {
        k: replayed_estimates(f["out"], args.scenario_path, args.seed) for k, f in done.items()
    }
    shift, n_shift = rms_shift(est["attacked"], replayed["attacked"][0], a0, end + 1.0)
    floor, n_floor = rms_shift(est["clean"], replayed["clean"][0], a0, end + 1.0)
    before, _n_before = rms_shift(est["attacked"], replayed["attacked"][0], a0 - args.before_s, a0)
    two, n_two = rms_shift(est["attacked"], est["clean"], a0, end + 1.0)
    two_before, _ = rms_shift(est["attacked"], est["clean"], a0 - args.before_s, a0)
    rate_before = setpoint_rate(traffic["attacked"], a0 - args.before_s, a0)
    rate_during = setpoint_rate(traffic["attacked"], a0, a1)
    read = summaries.get("clean", {}).get("autopilot_airspeed_limits_mps")  # the autopilot's
    limits = tuple(read) if read else (0.0, 150.0)
    bad = bad_commands(traffic["clean"], traffic["attacked"], a0, end, limits, cfg)
    att = summaries.get("attacked", {})
    result = {
        "crashes": crashes,
        "packets_sent": done["attacked"]["packets_sent"],
        "setpoint_rate_ratio": rate_during / rate_before if rate_before > 0 else 0.0,
        "setpoint_rate_before_hz": rate_before,
        "setpoint_rate_during_hz": rate_during,
        "estimate_rms_shift_m": shift,
        "estimate_frames_compared": n_shift,
        "estimate_rms_shift_before_m": before,
        # the clean flight against its own counterfactual: what live and replay differ by alone
        "estimate_rms_shift_clean_m": floor,
        "estimate_frames_compared_clean": n_floor,
        # the attacked flight against the clean flight (two paths: see the analysis module)
        "estimate_rms_shift_two_flights_m": two,
        "estimate_frames_compared_two_flights": n_two,
        "estimate_rms_shift_two_flights_before_m": two_before,
        "replay_summaries": {
            k: {kk: r[1].get(kk) for kk in ("frames_processed", "detections", "reboots")}
            for k, r in replayed.items()
        },
        "bad_commands_sent": bad["total"],
        "bad_commands": bad,
        "reflown_stopped_at_sim_s": reflown,  # per flight: where each earlier try stopped
        "signing": key is not None,
        "plausible_forgeries": case != "unsigned",
        "flights": {
            k: {kk: (str(v) if isinstance(v, Path) else v) for kk, v in f.items()}
            for k, f in done.items()
        },
        "engagement_history": {
            k: [state for _, state in s.get("engagement_history", [])] for k, s in summaries.items()
        },
        "companion_link_counters": att.get("link_counters"),
        "companion_video_counters": att.get("video_counters"),
        "companion_counters": att.get("counters"),
        "frames_processed": {k: s.get("frames_processed") for k, s in summaries.items()},
        "detections": {k: s.get("detections") for k, s in summaries.items()},
    }
    if args.floor:
        result["floor_rms_shift_m"], _ = rms_shift(est["clean2"], est["clean"], a0, end + 1.0)
        result["floor_rms_shift_before_m"], _ = rms_shift(
            est["clean2"], est["clean"], a0 - args.before_s, a0
        )
    return result


def main(argv: list[str], mix) -> int:
    """``fuzz.py --target companion``: the cases given, one clean and one attacked flight each."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, metavar="PATH")
    ap.add_argument("--packets", type=int, default=100000, help="datagrams per attacked flight")
    ap.add_argument("--cases", nargs="+", choices=CASES, default=["unsigned", "signed"])
    ap.add_argument("--attack-at", type=float, default=60.0, help="sim s (after acquisition)")
    ap.add_argument("--attack-s", type=float, default=15.0, help="sim s the attack lasts")
    ap.add_argument("--before-s", type=float, default=20.0, help="baseline window before it")
    ap.add_argument("--after-s", type=float, default=10.0, help="flight after the attack")
    ap.add_argument("--frame-fraction", type=float, default=0.2, help="frames spoiled in it")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--floor", action="store_true", help="also a second clean flight per case")
    ap.add_argument("--refly", type=int, default=2, help="flies again when the load ends the "
                    "engagement before the attack (a clean flight: before its end)")  # fmt: skip
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--scenario", default="demo")
    args = ap.parse_args(argv)
    if not 0 < args.packets <= 10_000_000:
        raise SystemExit("--packets: 1..10000000")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # `timeout`: stop the children
    args.scenario_path = resolve_bundled(args.scenario, SCENARIOS_DIR)
    cfg = load_companion_config(args.scenario_path)
    tmp = Path(tempfile.mkdtemp(prefix="fuzz-companion-"))
    load0 = os.getloadavg()
    wall0 = time.monotonic()
    cases = {c: run_case(args, c, mix, tmp, cfg.home, cfg) for c in args.cases}
    judged = [c for name, c in cases.items() if name != "unsigned-plausible"] or [*cases.values()]
    shifts = [c["estimate_rms_shift_m"] for c in judged if c["estimate_rms_shift_m"] is not None]
    worst = {  # over the cases a deployment can defend (unsigned-plausible shows why to sign)
        "crashes": sum(c["crashes"] for c in judged),
        "packets_sent": min(c["packets_sent"] for c in judged),
        "setpoint_rate_ratio": min(c["setpoint_rate_ratio"] for c in judged),
        "estimate_rms_shift_m": max(shifts, default=None),
        "bad_commands_sent": sum(c["bad_commands_sent"] for c in judged),
    }
    result = {
        **worst,
        "cases": cases,
        "seed": args.seed,
        "scenario": str(args.scenario_path),
        "windows_sim_s": {
            "before": [args.attack_at - args.before_s, args.attack_at],
            "attack": [args.attack_at, args.attack_at + args.attack_s],
            "end": args.attack_at + args.attack_s + args.after_s,
        },
        "frame_fraction": args.frame_fraction,
        "speedup": args.speedup,
        "wall_s": time.monotonic() - wall0,
        "loadavg_start": list(load0),
        "loadavg_end": list(os.getloadavg()),
        "versions": versions(),
        "out": str(tmp),
    }
    report_json(result, args.json, tuple(worst))
    return 0
