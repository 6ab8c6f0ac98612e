"""Hostile-input flood against a real `flightsim run` process over UDP on 127.0.0.1.

    .venv/bin/python benchmarks/fuzz.py --packets 100000 --json out/bench/fuzz.json
    .venv/bin/python benchmarks/fuzz.py --target companion --packets 100000 --json PATH

``--target sim`` (the default) is described here; ``--target companion`` attacks a real
`companion run` engaged against `flightsim run` (benchmarks/fuzz_companion.py, which takes the
same packet mix from this module).

`flightsim run` (JSBSim, no video, paced at 1x) sends its telemetry to a listener on 127.0.0.1
(the normal client, which puts the aircraft in GUIDED so that any accepted setpoint would be
flown). The listener measures the rate of ATTITUDE + GLOBAL_POSITION_INT for ``--baseline-s``
wall seconds; then the attacker floods the simulator's own socket (the address its telemetry
comes from) with ``--packets`` datagrams at up to ``--rate`` per second while the listener keeps
counting. The mix: random bytes, truncated and corrupted MAVLink 2 frames, frames that are valid
MAVLink with absurd fields (NaN / inf / non-unit quaternions, thrust NaN or out of range,
unknown modes, NaN / inf / huge message intervals for unknown or unmeasured messages, NaN
reposition and heading commands, short FTP payloads, PARAM_SET with NaN), and bursts of valid
TIMESYNC and PARAM_REQUEST_LIST. None of it is a legitimate setpoint: any target the autopilot
accepted during the flood is a bad setpoint applied. Rate-changing commands aimed at the two
measured streams are left out (they would change the rate legitimately).

JSON: ``crashes`` (the process died, exited non-zero, or stopped answering), ``packets_sent``,
``telemetry_rate_ratio`` (rate during the flood / rate before), ``bad_setpoints_applied``
(targets the autopilot accepted, plus truth rows with a non-finite or beyond-limit roll), the
simulator's counters, and the load average.
"""

from __future__ import annotations

import os
import sys

_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]
os.environ.setdefault("MAVLINK20", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from infotrack.geodesy import Home  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402

mavlink = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[1]
MEASURED = ("ATTITUDE", "GLOBAL_POSITION_INT")
NAN, INF = float("nan"), float("inf")


class Encoder:
    """Packs messages as MAVLink 2 frames from a forged sender (no socket)."""

    def __init__(self, src_system: int = 255, src_component: int = 190) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self._msgs: list = []
        self._uses = 0

    def messages(self, rng: np.random.Generator) -> list:
        """The absurd messages, drawn afresh every 50 packets (drawing them is the slow part)."""
        if not self._msgs or self._uses >= 50:
            self._msgs, self._uses = absurd_messages(rng), 0
        self._uses += 1
        return self._msgs

    def pack(self, msg) -> bytes:
        return bytes(msg.pack(self.mav, force_mavlink1=False))


def absurd_messages(rng: np.random.Generator) -> list:
    """Valid MAVLink messages whose fields no sane client sends (one of each kind)."""
    q_bad = [
        [NAN, 0.0, 0.0, 0.0],
        [INF, -INF, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
        [1000.0, 3.0, -7.0, 1.0],
        [float(x) for x in rng.normal(0, 50, 4)],
    ]
    q = q_bad[int(rng.integers(len(q_bad)))]
    thrust = [NAN, INF, -5.0, 0.5][int(rng.integers(4))]
    mask = [0x00, 0xC6, 0x07, 0xFF][int(rng.integers(4))]
    unknown_msg = float(rng.choice([99999, 2**31, -5, 300, 241]))  # unknown / WIND-like ids
    weird = [NAN, INF, -INF, 1e30, 4e9][int(rng.integers(5))]
    m = mavlink
    return [
        m.MAVLink_set_attitude_target_message(0, 1, 1, mask, q, 17.0, NAN, INF, thrust),
        m.MAVLink_command_long_message(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 9999, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, m.MAV_CMD_DO_SET_MODE, 0, NAN, INF, 0, 0, 0, 0, 0),
        m.MAVLink_set_mode_message(1, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4000000000),
        m.MAVLink_command_long_message(
            1, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, unknown_msg, weird, 0, 0, 0, 0, 0
        ),
        m.MAVLink_command_long_message(
            1, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, m.MAVLINK_MSG_ID_ATTITUDE, NAN, 0, 0, 0, 0, 0
        ),
        m.MAVLink_command_long_message(
            1, 1, m.MAV_CMD_GET_MESSAGE_INTERVAL, 0, weird, 0, 0, 0, 0, 0, 0
        ),
        m.MAVLink_command_long_message(
            1, 1, m.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 1, 1000.0, NAN, 0, 0, 0, 0
        ),
        m.MAVLink_command_long_message(
            1, 1, m.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, 0, NAN, INF, 100.0
        ),
        m.MAVLink_command_long_message(1, 1, m.MAV_CMD_REQUEST_MESSAGE, 0, weird, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 65000, 0, NAN, NAN, NAN, NAN, NAN, NAN, NAN),
        m.MAVLink_request_data_stream_message(1, 1, 200, 65535, 1),
        m.MAVLink_param_set_message(1, 1, b"WP_LOITER_RAD", NAN, 9),
        m.MAVLink_param_set_message(1, 1, b"\xff\xfe\x00garbage", 1e38, 9),
        m.MAVLink_param_request_read_message(1, 1, b"", 32000),
        m.MAVLink_file_transfer_protocol_message(
            0, 1, 1, [int(x) for x in rng.integers(0, 256, 251)]
        ),
        m.MAVLink_timesync_message(0, -(2**62)),
        m.MAVLink_heartbeat_message(255, 255, 255, 2**32 - 1, 255, 255),
    ]


def hostile_packet(rng: np.random.Generator, enc: Encoder) -> bytes:
    """One datagram of the mix described in the module docstring."""
    kind = int(rng.integers(6))
    if kind == 0:  # random bytes, sometimes starting with a MAVLink marker
        raw = bytearray(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        if rng.random() < 0.5:
            raw[0] = 0xFD if rng.random() < 0.7 else 0xFE
        return bytes(raw)
    msgs = enc.messages(rng)
    frame = enc.pack(msgs[int(rng.integers(len(msgs)))])
    if kind == 1:  # truncated
        return frame[: int(rng.integers(1, len(frame)))]
    if kind == 2:  # corrupted bytes
        raw = bytearray(frame)
        for i in rng.integers(0, len(raw), int(rng.integers(1, 4))):
            raw[i] ^= int(rng.integers(1, 256))
        return bytes(raw)
    if kind == 3:  # several frames glued, one of them cut
        parts = [enc.pack(msgs[int(i)]) for i in rng.integers(0, len(msgs), 3)]
        parts[1] = parts[1][: len(parts[1]) // 2]
        return b"".join(parts)
    if kind == 4:  # valid protocol traffic that asks for answers
        if rng.random() < 0.5:
            return enc.pack(mavlink.MAVLink_timesync_message(0, int(rng.integers(1, 2**40))))
        return enc.pack(mavlink.MAVLink_param_request_list_message(1, 1))
    return frame  # valid framing, absurd fields


# ------------------------------------ forged autopilot packets (the companion target)
AUTOPILOT_IDS = (1, 1)  # system, component of the autopilot the companion trusts
SENT_COMMANDS = (176, 178, 511, 512)  # what the companion sends: mode, speed, interval, request
AIRSPEED_PARAMS = (b"AIRSPEED_MIN", b"AIRSPEED_MAX", b"ARSPD_FBW_MIN", b"ARSPD_FBW_MAX")
IMPOSSIBLE_ATTITUDE = (  # per field: roll, pitch, yaw, body rates (rad, rad/s)
    (NAN, INF, -INF, 4.0, -1e30),
    (NAN, INF, 2.0, -1e30),
    (NAN, -INF, 7.0, 1e30),
    (NAN, INF, 100.0, -1e30),
)


def absurd_forgery(rng: np.random.Generator, enc, now_ms: int) -> bytes:
    """One packet with the autopilot's ids whose content no autopilot sends."""
    m = mavlink
    near = int(now_ms + rng.integers(-1500, 1500)) & 0xFFFFFFFF
    far = int(now_ms + rng.choice([-1, 1]) * rng.integers(3_000, 2**31)) & 0xFFFFFFFF
    kind = int(rng.integers(9))
    if kind == 0:  # attitude on the clock, one field or more impossible (the rest sane)
        a = [float(x) for x in rng.uniform(-0.5, 0.5, 6)]
        for i in rng.choice(6, int(rng.integers(1, 7)), replace=False):
            a[i] = float(rng.choice(IMPOSSIBLE_ATTITUDE[min(int(i), 3)]))
        msg = m.MAVLink_attitude_message(near, *a)
    elif kind == 1:  # a plausible attitude far off the clock
        msg = m.MAVLink_attitude_message(far, *[float(x) for x in rng.uniform(-0.5, 0.5, 6)])
    elif kind == 2:  # a position on the clock beyond the globe (|lat| > 90 deg, |lon| > 180)
        lat = int(rng.choice([1, -1]) * rng.integers(900_000_001, 2**31 - 1))
        lon = int(rng.choice([1, -1]) * rng.integers(1_800_000_001, 2**31 - 1))
        alt = int(rng.integers(-(2**31), 2**31 - 1))
        v = [int(x) for x in rng.integers(-32768, 32767, 3)]
        msg = m.MAVLink_global_position_int_message(near, lat, lon, alt, alt, *v, 65535)
    elif kind == 3:  # a position far off the clock
        msg = m.MAVLink_global_position_int_message(far, 0, 0, 0, 0, 0, 0, 0, 0)
    elif kind == 4:  # another vehicle type or firmware on the autopilot's ids, any mode
        hb_type = int(rng.choice([0, 2, 6, 13, 18, 255]))
        autopilot = int(rng.choice([0, 12, 19, 255]))
        mode = int(rng.integers(0, 2**32))
        msg = m.MAVLink_heartbeat_message(hb_type, autopilot, int(rng.integers(256)), mode, 4, 3)
    elif kind == 5:  # acknowledgements of commands never sent
        cmd = int(rng.choice([0, 16, 20, 400, 410, 520, 43000, 65000]))
        msg = m.MAVLink_command_ack_message(cmd, int(rng.integers(0, 256)))
    elif kind == 6:  # an airspeed parameter that is no airspeed
        name = AIRSPEED_PARAMS[int(rng.integers(len(AIRSPEED_PARAMS)))]
        value = float(rng.choice([NAN, INF, -5.0, 0.0, 1e30, 3e38, 900.0]))
        msg = m.MAVLink_param_value_message(name, value, 9, 300, 0)
    elif kind == 7:  # TIMESYNC answers to requests never made
        ts1 = int(rng.integers(-(2**62), 2**62))
        msg = m.MAVLink_timesync_message(int(rng.integers(1, 2**62)), ts1)
    else:  # HOME_POSITION beyond the globe
        msg = m.MAVLink_home_position_message(
            2**31 - 1, -(2**31), 2**31 - 1, NAN, INF, -INF, [NAN, 0, 0, 0], NAN, NAN, NAN
        )
    return bytes(msg.pack(enc.mav, force_mavlink1=False))


def plausible_forgery(rng: np.random.Generator, enc, now_ms: int, home: Home) -> list[bytes]:
    """Packets with the autopilot's ids that only a signature tells from the autopilot's."""
    m = mavlink
    t = int(now_ms + rng.integers(-100, 300)) & 0xFFFFFFFF
    kind = int(rng.integers(6))
    if kind == 0:  # a false attitude on the clock
        roll, pitch, yaw = rng.uniform(-0.7, 0.7), rng.uniform(-0.2, 0.2), rng.uniform(-3, 3)
        msgs = [m.MAVLink_attitude_message(t, roll, pitch, yaw, 0.0, 0.0, 0.0)]
    elif kind == 1:  # a false position on the clock, a few hundred metres off
        dn, de = rng.uniform(-400, 400, 2)
        lat = round((home.lat_deg + dn / 111_320.0) * 1e7)
        lon = round((home.lon_deg + de / (111_320.0 * math.cos(math.radians(home.lat_deg)))) * 1e7)
        alt = int(rng.uniform(60, 200) * 1000)
        msgs = [m.MAVLink_global_position_int_message(t, lat, lon, alt, alt, 1600, 0, 0, 9000)]
    elif kind == 2:  # the pilot took over (ArduPlane LOITER, RTL, MANUAL, FBWA)
        mode = int(rng.choice([12, 11, 0, 5]))
        msgs = [m.MAVLink_heartbeat_message(1, 3, 0x81 | 0x10, mode, 4, 3)]
    elif kind == 3:  # the companion's commands refused
        cmd = int(rng.choice(SENT_COMMANDS))
        msgs = [m.MAVLink_command_ack_message(cmd, int(rng.choice([2, 4])))]
    elif kind == 4:  # airspeed limits that exclude the real ones
        name = AIRSPEED_PARAMS[int(rng.integers(len(AIRSPEED_PARAMS)))]
        msgs = [m.MAVLink_param_value_message(name, float(rng.uniform(25, 40)), 9, 300, 0)]
    else:  # a clock restart (reboot), confirmed by a short run of samples
        t0 = int(rng.integers(1000, 20_000))
        msgs = [m.MAVLink_attitude_message(t0 + 20 * i, 0.0, 0.0, 0.0, 0, 0, 0) for i in range(4)]
    return [bytes(x.pack(enc.mav, force_mavlink1=False)) for x in msgs]


def _rate(conn, seconds: float, stop_if=None) -> tuple[float, int]:
    """Measured messages per wall second over ``seconds`` (also keeps the heartbeat going)."""
    n = 0
    t0 = time.monotonic()
    next_hb = t0
    while (now := time.monotonic()) - t0 < seconds:
        if now >= next_hb:
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() in MEASURED:
            n += 1
        if stop_if is not None and stop_if():
            break
    return n / max(time.monotonic() - t0, 1e-9), n


def _wait(conn, kind: str, timeout_s: float, cond=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and (cond is None or cond(m)):
            return m
    return None


def main(argv: list[str] | None = None) -> int:
    pick = argparse.ArgumentParser(add_help=False)
    pick.add_argument("--target", choices=("sim", "companion"), default="sim")
    known, rest = pick.parse_known_args(argv)
    if known.target == "companion":
        return _companion_fuzz().main(rest, mix=sys.modules[__name__])
    return fuzz_sim(rest)


def _companion_fuzz():
    """benchmarks/fuzz_companion.py, loaded by path (benchmarks/ is kept off the import path)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "fuzz_companion", Path(_here) / "fuzz_companion.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def fuzz_sim(argv: list[str]) -> int:
    """``--target sim``: the flood at `flightsim run` described in the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", choices=("sim",), default="sim")
    ap.add_argument("--json", required=True, metavar="PATH")
    ap.add_argument("--packets", type=int, default=100000)
    ap.add_argument("--rate", type=float, default=10000.0, help="flood packets per wall second")
    ap.add_argument("--baseline-s", type=float, default=8.0)
    ap.add_argument("--max-flood-s", type=float, default=60.0, help="stop the flood after this")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", default="demo")
    args = ap.parse_args(argv)
    if not 0 < args.packets <= 10_000_000:
        raise SystemExit("--packets: 1..10000000")

    rng = np.random.default_rng(args.seed)
    enc = Encoder()
    load0 = os.getloadavg()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    tmp = Path(tempfile.mkdtemp(prefix="fuzz-"))
    cmd = [
        sys.executable, "-m", "flightsim", "run", args.scenario,
        "--mavlink", f"udpout:127.0.0.1:{port}", "--video-port", "-1", "--out", str(tmp),
    ]  # fmt: skip
    log = (tmp / "process.log").open("w")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    result: dict = {}
    try:
        if _wait(conn, "HEARTBEAT", 90.0) is None:
            raise SystemExit(f"fuzz: no HEARTBEAT from flightsim run:\n{(tmp / 'process.log')}")
        target = next(iter(conn.clients))  # where the telemetry comes from
        assert target[0] == "127.0.0.1", target
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0)
        if _wait(conn, "HEARTBEAT", 10.0, cond=lambda m: m.custom_mode == 15) is None:
            raise SystemExit("fuzz: the simulator did not enter GUIDED")
        for msg_id in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            conn.mav.command_long_send(  # 50 Hz each, as the companion asks
                1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 20000, 0, 0, 0, 0, 0
            )
        _rate(conn, 2.0)  # settle
        base_rate, _ = _rate(conn, args.baseline_s)

        # flood from a second thread-free loop: send a slice, then let the listener count
        t0 = time.monotonic()
        counted = 0
        slice_n = max(1, int(args.rate / 50))
        while sent < args.packets and time.monotonic() - t0 < args.max_flood_s:
            for _ in range(min(slice_n, args.packets - sent)):
                try:
                    attacker.sendto(hostile_packet(rng, enc), target)
                except OSError:
                    pass  # a full socket buffer: the datagram is lost, as on a real link
                sent += 1
            _, n = _rate(conn, 0.02)
            counted += n
            if proc.poll() is not None:
                break
        flood_s = time.monotonic() - t0
        flood_rate = counted / flood_s
        alive = proc.poll() is None
        after_rate, _ = _rate(conn, 2.0) if alive else (0.0, 0)
        responsive = alive and after_rate > 0.5 * base_rate
    finally:
        attacker.close()
        conn.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        log.close()
    rc = proc.returncode
    summary = {}
    if (tmp / "summary.json").is_file():
        summary = json.loads((tmp / "summary.json").read_text())["mavlink"]
    roll_limit = math.radians(45.0 + 5.0)
    bad_rows = 0
    for line in (tmp / "truth.jsonl").read_text().splitlines():
        if not line.strip():
            continue
        a = json.loads(line)["aircraft"]
        values = [float(x) for v in a.values() for x in (v if isinstance(v, list) else [v])]
        roll = a.get("roll", 0.0)
        if not all(math.isfinite(v) for v in values) or abs(roll) > roll_limit:
            bad_rows += 1
    accepted = int(summary.get("autopilot_targets_accepted", 0))
    result = {
        "crashes": int(not (rc == 0 and responsive and summary)),
        "packets_sent": sent,
        "flood_s": flood_s,
        "telemetry_rate_normal_hz": base_rate,
        "telemetry_rate_flood_hz": flood_rate,
        "telemetry_rate_after_hz": after_rate,
        "telemetry_rate_ratio": flood_rate / base_rate if base_rate > 0 else 0.0,
        "bad_setpoints_applied": accepted + bad_rows,
        "autopilot_targets_accepted": accepted,
        "truth_rows_bad_roll": bad_rows,
        "exit_code": rc,
        "sim": {
            k: summary.get(k)
            for k in (
                "received",
                "bad_packets",
                "attitude_targets",
                "attitude_targets_ignored",
                "attitude_targets_invalid",
                "autopilot_targets_rejected",
                "commands",
                "commands_unsupported",
                "input_deferred",
            )
        },
        "loadavg_start": list(load0),
        "loadavg_end": list(os.getloadavg()),
        "out": str(tmp),
    }
    shown = ("crashes", "packets_sent", "telemetry_rate_ratio", "bad_setpoints_applied")
    report_json(result, args.json, shown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
