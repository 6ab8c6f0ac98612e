"""`companion experiment sim2|sim3|sim4`: the subcommands (``SIM_EXPERIMENTS``, one ``register``
each) and ``experiment_outputs``, which runs one with the CLI's arguments and writes its --json,
--plot and --out files. It composes the specs, the runner and the figures."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

from companion.experiments.camera_modes import add_camera_flags, camera_setup
from companion.experiments.sim import paper_specs
from companion.experiments.sim_plots import (
    calibration_path,
    plot_calibration_figure,
    plot_experiment,
)
from companion.experiments.sim_runner import camera_record, run_experiment
from companion.planning.options import PLANNER_ESTIMATORS
from companion.tracking.entropy import ESTIMATORS
from infotrack.config import UserError
from infotrack.runlog import output_path, write_output_json


def experiment_outputs(args: argparse.Namespace, name: str) -> dict[str, Any]:
    """Run ``name`` with the CLI arguments and write --json / --plot / --out (the calibration
    figure beside each figure: ``PLOT_calibration.png``, ``OUT/NAME_calibration.png``)."""
    from infotrack.runlog import versions

    if args.seeds < 1:
        raise UserError(f"--seeds: must be >= 1, got {args.seeds}")
    if args.particles < 10:
        raise UserError(f"--particles: must be >= 10, got {args.particles}")
    if args.samples < 2:
        raise UserError(f"--samples: must be >= 2, got {args.samples}")
    if args.duration_s is not None and not args.duration_s > 0:
        raise UserError(f"--duration-s: must be > 0, got {args.duration_s}")
    fidelity = getattr(args, "fidelity", "paper")
    sensor = getattr(args, "sensor", "azimuth")  # sim3's option; sim2/sim4 keep bearing2
    if getattr(args, "rollout_steps", 0) < 0:
        raise UserError(f"--rollout-steps: must be >= 0, got {args.rollout_steps}")
    if args.predictive_runs < 0:
        raise UserError(f"--predictive-runs: must be >= 0, got {args.predictive_runs}")
    spec = paper_specs(
        args.samples,
        args.mode,
        args.tie_break,
        sensor,
        args.estimator,
        args.predictive_runs,
        args.entropy,
        getattr(args, "adaptive", False),
        getattr(args, "rollout_steps", 0),
    )[name]
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    camera = camera_setup(args)
    log_fh = None
    if args.out is not None:
        try:
            args.out.mkdir(parents=True, exist_ok=True)
            log_fh = (args.out / "steps.jsonl").open("w")
        except OSError as exc:
            raise UserError(f"--out {args.out}: cannot write: {exc.strerror}") from None

    def on_step(rec: dict[str, Any]) -> None:
        if log_fh is not None:
            log_fh.write(json.dumps(rec) + "\n")
            log_fh.flush()

    try:
        result, logs = run_experiment(
            spec,
            seeds,
            n_particles=args.particles,
            fidelity=fidelity,
            duration_s=args.duration_s,
            on_step=on_step,
            road_prior=args.prior == "road",
            camera=camera,
        )
    finally:
        if log_fh is not None:
            log_fh.close()
    if args.json is not None:
        write_output_json(args.json, result, "--json")
    if args.plot is not None:
        plot_experiment(spec, result, logs, output_path(args.plot, "--plot"))
        plot_calibration_figure(logs, calibration_path(args.plot))
    if args.out is not None:
        write_output_json(args.out / f"{name}.json", result, "--out")
        plot_experiment(spec, result, logs, args.out / f"{name}.png")
        plot_calibration_figure(logs, calibration_path(args.out / f"{name}.png"))
        summary = {
            "experiment": name,
            "seeds": seeds,
            "config": {
                "scenario": spec.scenario,
                "fidelity": fidelity,
                "particles": args.particles,
                "samples": args.samples,
                "mode": args.mode,
                "tie_break": args.tie_break,
                "duration_s": args.duration_s,
                "prior": args.prior,
                "measurement": spec.measurement,
                "camera": camera_record(spec.scenario, camera),
                "controllers": [
                    {
                        "name": c.name,
                        "kind": c.kind,
                        "rhc": None if c.rhc is None else dataclasses.asdict(c.rhc),
                        "rollout_steps": c.rollout_steps,
                    }
                    for c in spec.controllers
                ],
                "prior_half_extent_m": list(spec.prior_half_extent_m),
            },
            "versions": versions(),
            "result": result,
        }
        write_output_json(args.out / "summary.json", summary, "--out")
    return result


def _register(name: str, help_text: str) -> Any:
    def register(sub: Any) -> None:
        p = sub.add_parser(name, help=help_text, description=help_text + ". Prints the JSON.")
        p.add_argument("--seeds", type=int, default=20, help="number of seeds (paired runs)")
        p.add_argument("--first-seed", type=int, default=1, help="first seed")
        p.add_argument("--particles", type=int, default=500, help="particles (Table 2: 500)")
        p.add_argument("--samples", type=int, default=20, help="N_s observation samples")
        p.add_argument(
            "--mode",
            choices=("fast", "faithful"),
            default="fast",
            help="planner mode (default fast)",
        )
        p.add_argument(
            "--tie-break",
            choices=("intercept", "distance", "mass", "none"),
            default="intercept",
            help="RHC choice among statistically tied candidates: intercept (soonest in view "
            "under a base policy beyond the horizon, the default), distance (ending nearest the "
            "predicted target), mass (the most predicted mass soon in reach of its end) or none "
            "(the paper's plain argmin)",
        )
        p.add_argument(
            "--estimator",
            choices=PLANNER_ESTIMATORS,
            default="boers",
            help="the planner's step entropy (default boers; quadrature: the filter's own "
            "estimator batched, accurate to 0.02 nat and 2-3x slower; piecewise-linear: the "
            "paper's)",
        )
        p.add_argument(
            "--entropy",
            choices=tuple(ESTIMATORS),
            default="quadrature",
            help="the filter's realised entropy (default quadrature, the project's default; "
            "the paper: piecewise-linear, with --estimator piecewise-linear)",
        )
        p.add_argument(
            "--predictive-runs",
            type=int,
            default=20,
            help="independent re-evaluations of each chosen sequence (its own particle "
            "propagation each) that give the calibration's predictive spread (default 20; 0: "
            "the search's own samples, which share one propagation)",
        )
        p.add_argument(
            "--duration-s", type=float, default=None, help="override the scenario duration"
        )
        if name != "sim3":
            p.add_argument(
                "--prior",
                choices=("box", "road"),
                default="box",
                help="box: uniform over the 300 m x 200 m rectangle; road: the same rectangle "
                "restricted to the road corridor (the target is a road vehicle)",
            )
        else:
            p.set_defaults(prior="box")
            p.add_argument(
                "--sensor",
                choices=("azimuth", "bearing2"),
                default="azimuth",
                help="camera measurement: azimuth (one ground-plane angle, bearing-only: eq. "
                "(18)'s scalar, the default) or bearing2 (two angles in the camera frame, as "
                "sim2/sim4)",
            )
        if name in ("sim3", "sim4"):
            add_camera_flags(p)
        if name == "sim4":
            p.add_argument(
                "--adaptive",
                action="store_true",
                help="RHC: further batches of N_s samples until the best candidate separates "
                "from the runner-up, up to 100 (section III-A; the greedy baseline unchanged)",
            )
            p.add_argument(
                "--rollout-steps",
                type=int,
                default=0,
                help="RHC: score each candidate over its horizon plus this many steps of the "
                "proportional base policy after it (a rollout cost-to-go, planning/rollout.py; "
                "default 0, the plain planner)",
            )
            p.add_argument(
                "--fidelity",
                choices=("paper", "full"),
                default="paper",
                help="paper: kinematic vehicle + sensor model; full: JSBSim + "
                "rendered camera + colour classifier",
            )
        p.add_argument("--json", type=Path, help="write the result JSON here")
        p.add_argument("--plot", type=Path, help="write the figure (PNG) here")
        p.add_argument("--out", type=Path, help="run directory: summary.json, steps.jsonl, plot")

        def run(args: argparse.Namespace) -> int:
            print(json.dumps(_strip_per_seed(experiment_outputs(args, name)), indent=2))
            return 0

        p.set_defaults(func=run)

    return register


def _strip_per_seed(result: dict[str, Any]) -> dict[str, Any]:
    out = {"controllers": {}, "paired": result["paired"], "paired_vs": result.get("paired_vs")}
    for k, v in result["controllers"].items():
        out["controllers"][k] = {m: x for m, x in v.items() if m != "per_seed"}
    if "paired_approach" in result:
        out["paired_approach"] = result["paired_approach"]
    return out


SIM_EXPERIMENTS = [
    _register("sim2", "Simulation 2: proportional control of the road target (Figure 6)"),
    _register("sim3", "Simulation 3: long against short horizon, random-walk target (Figure 7)"),
    _register("sim4", "Simulation 4: receding-horizon control against proportional (Figs. 8-9)"),
]
