"""`flightsim check SCENARIO` and `flightsim fly SCENARIO --duration S --pattern NAME`.

``check`` validates a scenario (and loads its JSBSim aircraft) and prints a one-line summary.
``fly`` flies the scenario in lockstep with a scripted roll pattern (GUIDED attitude targets, or
none for ``loiter``) and writes ``trajectory.jsonl`` (one flushed record per log period),
``trajectory.png`` and ``summary.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from flightsim.autopilot import GUIDED, MODE_NAMES, RTL
from flightsim.jsbsim_vehicle import STALL_ALPHA_RAD, STALL_SPEED_MPS
from flightsim.scenario import Scenario, load_scenario
from infotrack.config import UserError, in_file
from infotrack.runlog import versions

RollPattern = Callable[[float], float | None]


def roll_pattern(name: str, seed: int = 0) -> tuple[RollPattern | None, int | None]:
    """A scripted roll target (radians) as a function of time, and the mode it needs.

    loiter: no targets (the initial mode flies); steps: +-20 deg alternating every 10 s;
    random: uniform in +-30 deg, a new value every 5 s (seeded); sine: 25 deg sin(2 pi t / 30 s);
    timeout: 20 deg for 10 s, then no more targets (GUIDED falls back to loiter after 3 s);
    rtl: switches to RTL, no targets.
    """
    if name == "loiter":
        return None, None
    if name == "rtl":
        return None, RTL
    if name == "steps":
        return (lambda t: math.radians(20.0 if int(t // 10.0) % 2 == 0 else -20.0)), GUIDED
    if name == "sine":
        return (lambda t: math.radians(25.0) * math.sin(2.0 * math.pi * t / 30.0)), GUIDED
    if name == "timeout":
        return (lambda t: math.radians(20.0) if t < 10.0 else None), GUIDED
    if name == "random":
        rng = np.random.default_rng(seed)
        values: list[float] = []

        def random_roll(t: float) -> float:
            k = int(t // 5.0)
            while len(values) <= k:
                values.append(math.radians(float(rng.uniform(-30.0, 30.0))))
            return values[k]

        return random_roll, GUIDED
    raise UserError(f"unknown --pattern {name!r} (choose from {', '.join(PATTERNS)})")


PATTERNS = ("loiter", "steps", "random", "sine", "timeout", "rtl")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``check`` and ``fly``."""
    p = subparsers.add_parser("check", help="validate a scenario file (and load its aircraft)")
    p.add_argument("scenario", help="scenario TOML path or bundled name (e.g. paper-sim2)")
    p.set_defaults(func=cmd_check)

    p = subparsers.add_parser(
        "fly", help="fly a scenario in lockstep with a scripted roll pattern; write JSONL + plot"
    )
    p.add_argument("scenario", help="scenario TOML path or bundled name (e.g. paper-sim2)")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: scenario)")
    p.add_argument(
        "--pattern",
        choices=PATTERNS,
        default="steps",
        help="roll pattern: steps +-20 deg / 10 s, random +-30 deg / 5 s, sine 25 deg / 30 s, "
        "timeout (20 deg for 10 s then none), loiter, rtl (default steps)",
    )
    p.add_argument(
        "--vehicle",
        choices=("jsbsim", "kinematic"),
        default=None,
        help="flight-dynamics backend (default: the scenario's aircraft.vehicle)",
    )
    p.add_argument(
        "--camera",
        choices=("model", "rendered", "none"),
        default="none",
        help="model: eq. (18) detections; rendered: camera.render frames (default none)",
    )
    p.add_argument("--seed", type=int, default=None, help="override the scenario seed")
    p.add_argument("--log-hz", type=float, default=10.0, help="trajectory records per second")
    p.add_argument("--out", type=Path, default=None, help="output directory (default out/fly-NAME)")
    p.add_argument("--no-plot", action="store_true", help="skip trajectory.png")
    p.set_defaults(func=cmd_fly)


def cmd_check(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario)
    from flightsim.jsbsim_vehicle import JSBSimVehicle

    vehicle = JSBSimVehicle(sc.aircraft.model, sc.home, sc.rates.jsbsim_hz)
    in_file(sc.path, lambda: vehicle.reset(sc.initial, sc.wind, sc.seed))  # trims the start
    print(
        f"ok: {sc.path} ({sc.name}): aircraft {sc.aircraft.model}, {sc.duration_s:g} s, "
        f"seed {sc.seed}, {len(sc.roads)} road(s), target {sc.target.motion}, "
        f"start {MODE_NAMES[sc.initial_mode]} at {sc.initial.altitude_m:g} m"
    )
    return 0


def fly(
    sc: Scenario,
    duration_s: float,
    pattern: str,
    out: Path,
    *,
    vehicle: str | None = None,
    camera: str = "none",
    seed: int | None = None,
    log_hz: float = 10.0,
    plot: bool = True,
) -> dict[str, Any]:
    """Fly ``sc`` for ``duration_s`` under ``pattern``; write the run directory; return summary."""
    from flightsim.sim import Simulation

    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise UserError(f"--duration must be a positive number of seconds, got {duration_s!r}")
    if not log_hz > 0:
        raise UserError(f"--log-hz must be > 0, got {log_hz!r}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create directory: {exc}") from None
    sim = Simulation(sc, vehicle or sc.aircraft.vehicle, camera)
    sim.reset(seed)
    roll_of, mode = roll_pattern(pattern, sim.seed)
    if mode is not None:
        sim.autopilot.set_mode(mode)
    every = max(1, round(sim.scenario.rates.autopilot_hz / log_hz))
    rows: list[tuple[float, ...]] = []
    stalled = False
    frames = detections = 0
    path = out / "trajectory.jsonl"
    with path.open("w") as fh:
        ticks = round(duration_s * sc.rates.autopilot_hz)
        for k in range(ticks):
            t = sim.time_s
            target = roll_of(t) if roll_of is not None else None
            if target is not None and k % sc.rates.ticks_per_step == 0:
                sim.autopilot.set_attitude_target(t, target)
            for f in sim.tick():
                frames += 1
                detections += len(f.detections or [])
            s = sim.vehicle_state()
            stalled |= s.alpha_rad > STALL_ALPHA_RAD or s.airspeed_mps < STALL_SPEED_MPS
            if (k + 1) % every == 0 or sim.crashed:
                truth = sim.target_truth()
                d = sim.autopilot.last_demands
                rec = {
                    "state": s.to_dict(),
                    "mode": sim.autopilot.mode,
                    "roll_demand": None if d is None else d.roll_rad,
                    "roll_target": target,
                    "truth": truth.to_dict(),
                }
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                rows.append(
                    (
                        s.time_s,
                        *s.position_ned,
                        s.roll,
                        math.nan if target is None else target,
                        s.airspeed_mps,
                        *truth.position_ne,
                    )
                )
            if sim.crashed:
                break
    arr = np.asarray(rows)
    alt = -arr[:, 3]
    summary = {
        "scenario": str(sc.path),
        "name": sc.name,
        "seed": sim.seed,
        "pattern": pattern,
        "vehicle": sim.vehicle_kind,
        "camera": camera,
        "duration_s": float(sim.time_s),
        "crashed": sim.crashed,
        "stalled": bool(stalled),
        "altitude_min_m": float(alt.min()),
        "altitude_max_m": float(alt.max()),
        "altitude_band_m": float(np.max(np.abs(alt - sc.initial.altitude_m))),
        "airspeed_min_mps": float(arr[:, 6].min()),
        "airspeed_max_mps": float(arr[:, 6].max()),
        "frames": frames,
        "detections": detections,
        "final_mode": MODE_NAMES.get(sim.autopilot.mode, str(sim.autopilot.mode)),
        "targets_accepted": sim.autopilot.targets_accepted,
        "config": sc.raw,
        "versions": versions(),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    if plot:
        _plot(arr, sc, out / "trajectory.png", f"{sc.name}: {pattern} ({sim.vehicle_kind})")
    return summary


def cmd_fly(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario)
    duration = sc.duration_s if args.duration is None else args.duration
    out = args.out if args.out is not None else Path("out") / f"fly-{sc.name or 'scenario'}"
    s = fly(
        sc,
        duration,
        args.pattern,
        out,
        vehicle=args.vehicle,
        camera=args.camera,
        seed=args.seed,
        log_hz=args.log_hz,
        plot=not args.no_plot,
    )
    print(
        f"flew {s['duration_s']:.1f} s ({s['vehicle']}, {args.pattern}): altitude "
        f"{s['altitude_min_m']:.1f}-{s['altitude_max_m']:.1f} m, airspeed "
        f"{s['airspeed_min_mps']:.1f}-{s['airspeed_max_mps']:.1f} m/s, stalled {s['stalled']}, "
        f"crashed {s['crashed']} -> {out}"
    )
    return 1 if s["crashed"] else 0


def _plot(arr: np.ndarray, sc: Scenario, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.8))
    for road in sc.roads.roads:
        pts = np.vstack([road.points, road.points[:1]]) if road.closed else road.points
        ax[0].plot(pts[:, 1], pts[:, 0], color="0.6", lw=3, label="_road")
    ax[0].plot(arr[:, 2], arr[:, 1], label="aircraft")
    ax[0].plot(arr[:, 8], arr[:, 7], label="target truth")
    ax[0].set_xlabel("east (m)")
    ax[0].set_ylabel("north (m)")
    ax[0].set_aspect("equal", adjustable="datalim")
    ax[0].legend(loc="best")
    ax[0].set_title(title)
    ax[1].plot(arr[:, 0], np.degrees(arr[:, 4]), label="roll")
    ax[1].plot(arr[:, 0], np.degrees(arr[:, 5]), "--", label="roll target")
    ax[1].set_xlabel("time (s)")
    ax[1].set_ylabel("deg")
    ax[1].legend(loc="best")
    ax[2].plot(arr[:, 0], -arr[:, 3], label="altitude (m)")
    ax[2].plot(arr[:, 0], arr[:, 6], label="airspeed (m/s)")
    ax[2].set_xlabel("time (s)")
    ax[2].legend(loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
