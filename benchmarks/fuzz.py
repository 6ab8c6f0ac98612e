"""Hostile-input flood against a real `flightsim run` process over UDP on 127.0.0.1.

    .venv/bin/python benchmarks/fuzz.py --packets 100000 --json out/bench/fuzz.json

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

from infotrack.runlog import report_json  # noqa: E402

mavlink = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[1]
MEASURED = ("ATTITUDE", "GLOBAL_POSITION_INT")
NAN, INF = float("nan"), float("inf")


class _Encoder:
    """Packs messages as MAVLink 2 frames from a forged sender (no socket)."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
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


def hostile_packet(rng: np.random.Generator, enc: _Encoder) -> bytes:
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
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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
    enc = _Encoder()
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
