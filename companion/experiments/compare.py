"""``companion experiment compare A.json B.json``: two experiment results paired seed by seed.

The experiments pair their own controllers (``paired_vs``) and offsets (``paired_vs_reference``)
within one run; this pairs one controller (or one pass offset) across two runs made on the same
seeds with something else changed, for example ``--camera gimbal`` against ``--camera fixed``:
the mean of A - B on a metric with its t-based 95 % interval (``stats.paired_difference``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from companion.experiments.stats import paired_difference
from infotrack.config import UserError
from infotrack.runlog import write_output_json


def _load(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not JSON: {exc.msg} (line {exc.lineno})") from None
    if not isinstance(data, dict) or not isinstance(
        data.get("controllers", data.get("passes")), dict
    ):
        raise UserError(f"{path}: not a `companion experiment` result (no controllers or passes)")
    return data


def _runs(data: dict[str, Any]) -> dict[str, Any]:
    """Controller name (sim2-sim4) or pass offset (sim3-passes) -> its result."""
    return data["controllers"] if "controllers" in data else data["passes"]


def pair_results(
    a: dict[str, Any], b: dict[str, Any], name: str | None = None, metric: str | None = None
) -> dict[str, Any]:
    """A - B on ``metric`` for the controller (or offset) ``name``, paired by seed; the defaults
    are A's first controller and the experiment's own paired metric (sim3-passes: mean
    entropy). Seeds where either value is null are left out (``dropped``)."""
    runs_a, runs_b = _runs(a), _runs(b)
    name = name if name is not None else next(iter(runs_a))
    for label, runs in (("A", runs_a), ("B", runs_b)):
        if name not in runs:
            raise UserError(f"--controller {name}: not in {label} (it has {', '.join(runs)})")
    if metric is None:
        metric = (a.get("paired") or {}).get("metric") or a.get("metric") or "mean_entropy"
    seeds_a = {r["seed"]: r for r in runs_a[name]["per_seed"]}
    seeds_b = {r["seed"]: r for r in runs_b[name]["per_seed"]}
    if sorted(seeds_a) != sorted(seeds_b):
        raise UserError(
            f"seeds differ: A has {sorted(seeds_a)}, B has {sorted(seeds_b)} (pairing needs both)"
        )
    if any(metric not in r for r in (*seeds_a.values(), *seeds_b.values())):
        keys = sorted(k for k in next(iter(seeds_a.values())) if k != "seed")
        raise UserError(f"--metric {metric}: not in the per-seed results ({', '.join(keys)})")
    seeds = [
        s
        for s in sorted(seeds_a)
        if seeds_a[s][metric] is not None and seeds_b[s][metric] is not None
    ]
    if len(seeds) < 2:
        raise UserError(f"--metric {metric}: fewer than 2 seeds with a value in both results")
    va = [float(seeds_a[s][metric]) for s in seeds]
    vb = [float(seeds_b[s][metric]) for s in seeds]
    mean_b = float(np.mean(vb))
    return {
        "metric": metric,
        "controller": name,
        "camera_a": (a.get("camera") or {"mode": "fixed"})["mode"],
        "camera_b": (b.get("camera") or {"mode": "fixed"})["mode"],
        "seeds": seeds,
        "n": len(seeds),
        "dropped": len(seeds_a) - len(seeds),
        "mean_a": float(np.mean(va)),
        "mean_b": mean_b,
        **paired_difference(va, vb),
        "ratio_a_over_b": float(np.mean(va)) / mean_b if mean_b else None,
        "a_lower_on": int(np.sum(np.asarray(va) < np.asarray(vb))),
    }


def register(sub: Any) -> None:
    """``companion experiment compare``."""
    text = "Pair two experiment results (same seeds) on one controller's metric: A - B"
    p = sub.add_parser("compare", help=text, description=text + ". Prints the JSON.")
    p.add_argument("a", type=Path, help="result JSON A (an experiment's --json)")
    p.add_argument("b", type=Path, help="result JSON B, on the same seeds")
    p.add_argument(
        "--controller",
        default=None,
        help="controller (sim2-sim4) or pass offset (sim3-passes) to pair (default A's first)",
    )
    p.add_argument(
        "--metric",
        default=None,
        help="per-seed metric (default the experiment's paired metric: sim4 time_avg_cost, "
        "sim3 and sim3-passes mean_entropy)",
    )
    p.add_argument("--json", type=Path, help="write the comparison JSON here")

    def run(args: argparse.Namespace) -> int:
        out = pair_results(_load(args.a), _load(args.b), args.controller, args.metric)
        out["a"], out["b"] = str(args.a), str(args.b)
        if args.json is not None:
            write_output_json(args.json, out, "--json")
        print(json.dumps(out, indent=2))
        return 0

    p.set_defaults(func=run)
