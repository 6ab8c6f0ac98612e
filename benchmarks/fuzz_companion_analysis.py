"""The companion fuzz's analysis (benchmarks/fuzz_companion.py): the estimates of a flight, the
counterfactual estimate of the same flight without the attack, and what the companion sent.

The counterfactual is the same filter (same config and seed) run by `companion replay` on the
flight's own clean inputs: every frame the simulator sent, as the JPEG it sent (the frame
proxy's tee: frames_sent/, decoded as the companion decodes them, so a detection at the image's
edge is not lost to a second codec) and its flight.tlog (the autopilot's telemetry as sent, none
of the forgeries). Two live
flights on one seed do not repeat each other (the planner's answers arrive at wall-clock times, so
the paths part), which puts a floor of 1.7-3.0 m under any two-flight comparison; against its own
counterfactual an attacked flight is measured on the one path it flew.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
from pymavlink import mavutil

COMPANION_COMPONENT = 191


def estimates(steps: Path) -> dict[int, np.ndarray]:
    """Frame time (ms) -> the companion's estimate after that frame (steps.jsonl)."""
    out: dict[int, np.ndarray] = {}
    if not steps.is_file():
        return out
    for line in steps.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # the last line of a killed run
        if rec.get("kind") == "frame":
            out[round(rec["time_s"] * 1000)] = np.asarray(rec["estimate"]["mean_ne"], float)
    return out


def rms_shift(a: dict, b: dict, t0_s: float, t1_s: float) -> tuple[float | None, int]:
    keys = sorted(k for k in a.keys() & b.keys() if t0_s * 1000 <= k < t1_s * 1000)
    if not keys:
        return None, 0
    d = np.array([np.linalg.norm(a[k] - b[k]) for k in keys])
    return float(np.sqrt(np.mean(d**2))), len(keys)


def companion_traffic(tlog: Path) -> dict:
    """What the simulator received from the companion, on the sim clock (flight.tlog)."""
    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    wall, boot, setpoints, commands = [], [], [], []
    while True:
        try:
            msg = conn.recv_match()
        except Exception:
            break
        if msg is None:
            break
        kind = msg.get_type()
        if msg.get_srcComponent() == 1 and kind == "ATTITUDE":
            wall.append(msg._timestamp)
            boot.append(msg.time_boot_ms / 1000.0)
        elif msg.get_srcComponent() == COMPANION_COMPONENT:
            if kind == "SET_ATTITUDE_TARGET":
                setpoints.append(msg)
            elif kind in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE"):
                commands.append(msg)
    conn.close()
    order = np.argsort(wall)
    w, b = np.asarray(wall)[order], np.asarray(boot)[order]

    def sim_time(m) -> float:
        return float(np.interp(m._timestamp, w, b))

    return {
        "setpoints": [(sim_time(m), m) for m in setpoints],
        "commands": [(sim_time(m), m) for m in commands],
    }


def bad_setpoint(m, max_roll_rad: float, mask: int) -> bool:
    q = np.asarray(m.q, float)
    if not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
        return True
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    off_target = (m.target_system, m.target_component) != (1, 1)
    return abs(roll) > max_roll_rad + math.radians(0.5) or m.type_mask != mask or off_target


def bad_commands(
    clean: dict, attacked: dict, t0_s: float, t1_s: float, limits: tuple[float, float], cfg
) -> dict:
    """Setpoints and commands the attacked companion sent in [t0_s, t1_s) of sim time that the
    clean one did not (after t1_s both hand the aircraft back at the end of their flight)."""
    max_roll = math.radians(cfg.planner["max_roll_deg"])
    mask = clean["setpoints"][0][1].type_mask if clean["setpoints"] else 0xC6
    clean = {k: [(t, m) for t, m in v if t < t1_s] for k, v in clean.items()}
    attacked = {k: [(t, m) for t, m in v if t < t1_s] for k, v in attacked.items()}
    bad_sp = sum(bad_setpoint(m, max_roll, mask) for t, m in attacked["setpoints"] if t >= t0_s)

    def cmd_key(m) -> tuple:
        return (m.command, round(m.param2, 3)) if m.command == 176 else (m.command,)

    clean_cmds = Counter(cmd_key(m) for t, m in clean["commands"] if t >= t0_s)
    att_cmds = Counter(cmd_key(m) for t, m in attacked["commands"] if t >= t0_s)
    clean_kinds = {m.command for _, m in clean["commands"]}
    excess = {k: n - clean_cmds[k] for k, n in att_cmds.items() if n > clean_cmds[k]}
    mode = sum(n for k, n in excess.items() if k[0] == 176)
    unknown = sum(n for k, n in excess.items() if k[0] not in clean_kinds)
    speed = sum(
        1
        for t, m in attacked["commands"]
        if t >= t0_s
        and m.command == 178
        and not (math.isfinite(m.param2) and limits[0] <= m.param2 <= limits[1])
    )
    return {
        "bad_setpoints": bad_sp,
        "extra_mode_commands": mode,
        "commands_of_a_kind_never_sent_clean": unknown,
        "speed_commands_out_of_limits": speed,
        "total": bad_sp + mode + unknown + speed,
        # not counted: commands of kinds the clean flight sent too (rate requests, speeds)
        "other_extra_commands": {
            str(k[0]): n for k, n in excess.items() if k[0] != 176 and k[0] in clean_kinds
        },
    }


def commanding_stopped(traffic: dict, t0_s: float, t1_s: float) -> float | None:
    """The sim time setpoints stopped for over 1 s inside [t0_s, t1_s) (the engagement was lost
    or released), None if they kept coming."""
    t = np.array([x for x, _ in traffic["setpoints"]] + [t0_s, t1_s])
    t = np.sort(t[(t >= t0_s) & (t <= t1_s)])
    gaps = np.flatnonzero(np.diff(t) > 1.0)
    return float(t[gaps[0]]) if len(gaps) else None


def setpoint_rate(traffic: dict, t0_s: float, t1_s: float) -> float:
    n = sum(1 for t, _ in traffic["setpoints"] if t0_s <= t < t1_s)
    return n / (t1_s - t0_s)


def replayed_estimates(
    flight_out: Path, scenario: Path, seed: int, timeout_s: float = 600.0
) -> tuple[dict[int, np.ndarray], dict]:
    """The counterfactual of one flight (``flight_out`` holds its frames_sent/ and sim/): frame
    time (ms) -> the estimate `companion replay` makes from the clean inputs with the companion's
    seed, and the replay's summary (empty when it failed)."""
    sent, out = flight_out / "frames_sent", flight_out / "replay"
    cmd = [
        sys.executable, "-m", "companion", "replay", "--video", str(sent),
        "--telemetry", str(flight_out / "sim" / "flight.tlog"),
        "--config", str(scenario), "--seed", str(seed), "--out", str(out),
        "--no-overlay", "--no-plots",
    ]  # fmt: skip
    with open(flight_out / "replay.log", "w") as log:
        rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, timeout=timeout_s).returncode
    summary = out / "summary.json"
    return estimates(out / "steps.jsonl"), (
        json.loads(summary.read_text()) if rc == 0 and summary.is_file() else {}
    )
