"""``companion experiment sim3-passes``: how much a straight pass beside the target, rather than
over it, is worth in Simulation 3's model.

Figure 7's long horizon "curves away from the target for better triangulation with the
bearing-only sensor, and then approaches it". Curving away only pays if passing the target at a
lateral offset (the bearing sweeps, the classic triangulation geometry) leaves a lower entropy
than flying over it. This study measures that directly, without a planner: the aircraft flies
wings level (u = 0, so no bank moves the footprint) on a line ``d`` metres beside the target's
start, for each offset ``d``, with sim3's target, prior, sensor and filter on the same seeds
(paired). A straight offset line is the best case for triangulation: a curving path has the
same bearing geometry plus the bank, which swings the fixed camera's footprint away.

Output: per offset the mean filtering entropy (sim3's metric), the detections, and the paired
difference from the overflight (d = 0) with its 95 % interval.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.experiments.camera_modes import CameraSetup, add_camera_flags
from companion.experiments.sim import ControllerSpec, paper_specs
from companion.experiments.sim_runner import camera_record, run_one
from companion.experiments.stats import RunLog, paired_difference
from infotrack.config import UserError
from infotrack.plotting import pyplot
from infotrack.runlog import output_path, write_output_json

STRAIGHT = ControllerSpec("straight", "straight")


@dataclass(frozen=True)
class PassStudy:
    """The passes to fly: lateral offsets (m, east of the target's start, the aircraft heading
    north from the scenario's start), the camera's horizontal field of view and the prior box."""

    offsets_m: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0)
    hfov_deg: float = 24.0  # Table 2's beta
    prior_half_extent_m: tuple[float, float] = (10.0, 10.0)  # sim3's
    duration_s: float | None = None  # the scenario's (60 s)
    n_particles: int = 500
    measurement: str = "azimuth"
    camera: str = "fixed"  # ``--camera``: fixed (the paper's), level or gimbal (look-at)

    def overrides(self, offset_m: float) -> dict[str, dict[str, Any]]:
        return {
            "initial": {"east_m": float(offset_m), "heading_deg": 0.0},
            "camera": {"hfov_deg": float(self.hfov_deg)},
        }


def run_passes(
    study: PassStudy, seeds: list[int]
) -> tuple[dict[str, Any], dict[str, list[RunLog]]]:
    """Every offset on every seed; the JSON result and the step logs per offset."""
    spec = dataclasses.replace(
        paper_specs(sim3_measurement=study.measurement)["sim3"],
        prior_half_extent_m=study.prior_half_extent_m,
        approach_metrics=False,
    )
    camera = CameraSetup(study.camera)
    passes: dict[str, Any] = {}
    logs: dict[str, list[RunLog]] = {}
    for d in study.offsets_m:
        per_seed, runs = [], []
        for seed in seeds:
            log, metrics = run_one(
                spec,
                STRAIGHT,
                seed,
                n_particles=study.n_particles,
                duration_s=study.duration_s,
                scenario_overrides=study.overrides(d),
                camera=camera,
            )
            per_seed.append(
                {
                    "seed": seed,
                    "mean_entropy": metrics["mean_entropy"],
                    "final_entropy": float(log.entropy[-1]),
                    "detections": int(np.count_nonzero(log.detected)),
                    "rms_position_error_m": metrics["rms_position_error_m"],
                }
            )
            runs.append(log)
        key = f"{d:g}"
        passes[key] = {
            "offset_m": float(d),
            **{
                m: float(np.mean([r[m] for r in per_seed]))
                for m in ("mean_entropy", "final_entropy", "detections", "rms_position_error_m")
            },
            "per_seed": per_seed,
        }
        logs[key] = runs
    base = f"{study.offsets_m[0]:g}"
    paired = {
        k: paired_difference(
            [r["mean_entropy"] for r in v["per_seed"]],
            [r["mean_entropy"] for r in passes[base]["per_seed"]],
        )
        for k, v in passes.items()
        if k != base
    }
    best = min(passes.values(), key=lambda v: v["mean_entropy"])
    result = {
        "metric": "mean_entropy",
        "reference_offset_m": float(study.offsets_m[0]),
        "passes": passes,
        "paired_vs_reference": paired,  # offset minus reference, per seed
        "best_offset_m": best["offset_m"],
    }
    if camera.mode != "fixed":
        result["camera"] = camera_record(spec.scenario, camera, study.overrides(0.0))
    return result, logs


def plot_passes(
    study: PassStudy, result: dict[str, Any], logs: dict[str, list[RunLog]], path: Path
) -> None:
    """Left: the passes of the first seed; middle: the paired difference of mean entropy from
    the reference offset with its 95 % interval; right: mean entropy over time per offset."""
    plt = pyplot()
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(17, 5))
    ref = f"{study.offsets_m[0]:g}"
    offsets, diffs, lo, hi = [], [], [], []
    for i, (key, runs) in enumerate(logs.items()):
        colour = f"C{i % 10}"
        p = np.asarray(runs[0].uav_ne)
        det = np.asarray(runs[0].detected)
        a1.plot(p[:, 1], p[:, 0], color=colour, lw=1, label=f"d = {key} m")
        a1.plot(p[det, 1], p[det, 0], "o", color=colour, ms=3)
        h = np.asarray([r.entropy for r in runs])
        a3.plot(runs[0].time_s, h.mean(axis=0), color=colour, label=f"d = {key} m")
        pr = result["paired_vs_reference"].get(key, {"mean_diff": 0.0, "ci95": [0.0, 0.0]})
        offsets.append(float(key))
        diffs.append(pr["mean_diff"])
        lo.append(pr["mean_diff"] - pr["ci95"][0])
        hi.append(pr["ci95"][1] - pr["mean_diff"])
    t = np.asarray(logs[ref][0].target_ne)
    a1.plot(t[:, 1], t[:, 0], "r-", lw=2, label="target")
    a1.set_aspect("equal", adjustable="datalim")
    a1.set_xlabel("east (m)")
    a1.set_ylabel("north (m)")
    a1.set_title("straight passes (first seed), dots: detections")
    a1.legend(fontsize=7)
    a2.errorbar(offsets, diffs, yerr=[lo, hi], fmt="o-", capsize=3)
    a2.axhline(0.0, color="k", lw=0.8)
    a2.set_xlabel("lateral offset of the pass (m)")
    a2.set_ylabel(f"mean entropy minus d = {ref} m's (nat), 95% interval")
    a2.set_title(
        f"hfov {study.hfov_deg:g} deg, prior +/-{study.prior_half_extent_m[0]:g} x "
        f"{study.prior_half_extent_m[1]:g} m (north x east), paired over seeds"
    )
    a2.grid(alpha=0.3)
    a3.set_xlabel("time (s)")
    a3.set_ylabel("filtering entropy (nat), mean of seeds")
    a3.grid(alpha=0.3)
    a3.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _floats(text: str, flag: str, count: int | None = None) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise UserError(f"{flag}: expected comma-separated numbers, got {text!r}") from None
    if count is not None and len(values) != count:
        raise UserError(f"{flag}: expected {count} numbers, got {text!r}")
    if not all(np.isfinite(values)):
        raise UserError(f"{flag}: values must be finite, got {text!r}")
    return values


def pass_outputs(args: argparse.Namespace) -> dict[str, Any]:
    """Run the study from the CLI arguments and write --json / --plot / --out."""
    from infotrack.runlog import versions

    if args.seeds < 2:
        raise UserError(f"--seeds: must be >= 2 (a paired interval), got {args.seeds}")
    if args.particles < 10:
        raise UserError(f"--particles: must be >= 10, got {args.particles}")
    offsets = _floats(args.offsets_m, "--offsets-m")
    if len(offsets) < 2 or len(set(offsets)) != len(offsets):
        raise UserError(f"--offsets-m: need two or more distinct offsets, got {args.offsets_m!r}")
    prior = _floats(args.prior_m, "--prior-m", 2)
    if min(prior) <= 0:
        raise UserError(f"--prior-m: half-sizes must be > 0, got {args.prior_m!r}")
    if not 1.0 <= args.hfov_deg <= 150.0:
        raise UserError(f"--hfov-deg: must be in [1, 150], got {args.hfov_deg}")
    if args.duration_s is not None and not args.duration_s > 0:
        raise UserError(f"--duration-s: must be > 0, got {args.duration_s}")
    study = PassStudy(
        offsets, args.hfov_deg, prior, args.duration_s, args.particles, args.sensor, args.camera
    )
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    result, logs = run_passes(study, seeds)
    if args.json is not None:
        write_output_json(args.json, result, "--json")
    if args.plot is not None:
        plot_passes(study, result, logs, output_path(args.plot, "--plot"))
    if args.out is not None:
        write_output_json(
            args.out / "summary.json",
            {
                "experiment": "sim3-passes",
                "seeds": seeds,
                "config": {**dataclasses.asdict(study), "scenario": "paper-sim3"},
                "versions": versions(),
                "result": result,
            },
            "--out",
        )
        plot_passes(study, result, logs, args.out / "sim3-passes.png")
    return result


def register(sub: Any) -> None:
    """``companion experiment sim3-passes``."""
    text = "Simulation 3's model: straight passes beside the target against over it"
    p = sub.add_parser("sim3-passes", help=text, description=text + ". Prints the JSON.")
    p.add_argument("--seeds", type=int, default=20, help="number of seeds (paired over offsets)")
    p.add_argument("--first-seed", type=int, default=1, help="first seed")
    p.add_argument(
        "--offsets-m",
        default="0,10,20,30",
        help="lateral offsets of the passes, metres, comma-separated; the first is the "
        "reference the others are paired against (default 0,10,20,30)",
    )
    p.add_argument("--hfov-deg", type=float, default=24.0, help="camera field of view (Table 2)")
    p.add_argument(
        "--prior-m",
        default="10,10",
        help="prior box half-sizes north,east around the target (sim3's 10,10)",
    )
    p.add_argument("--particles", type=int, default=500, help="particles (Table 2: 500)")
    p.add_argument("--sensor", choices=("azimuth", "bearing2"), default="azimuth", help="as sim3's")
    p.add_argument("--duration-s", type=float, default=None, help="override the 60 s duration")
    add_camera_flags(p, pointing=False)  # no planner here
    p.add_argument("--json", type=Path, help="write the result JSON here")
    p.add_argument("--plot", type=Path, help="write the figure (PNG) here")
    p.add_argument("--out", type=Path, help="run directory: summary.json and the figure")

    def run(args: argparse.Namespace) -> int:
        result = pass_outputs(args)
        brief = {k: v for k, v in result.items() if k != "passes"}
        brief["passes"] = {
            k: {m: x for m, x in v.items() if m != "per_seed"} for k, v in result["passes"].items()
        }
        print(json.dumps(brief, indent=2))
        return 0

    p.set_defaults(func=run)
