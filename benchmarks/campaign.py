"""Campaign throughput: runs per second with 1 and with 2 workers, and the speedup.

The same campaign (``--runs`` seeds of the RHC on the sim4 scenario, 200 particles, T = 3,
N_s = 10, ``--duration-s`` of sim time each: a few seconds per run, so that worker start-up is
amortised) into a fresh output directory per measurement, through ``run_campaign`` exactly as the
CLI does. Throughput = runs / wall time from opening the executor (workers start inside it) to the
last result. 1 and 2 workers alternate ``--repeats`` times; the load average is recorded beside
each measurement (other jobs on the machine lower the 2-worker figure most).

JSON: ``{"executor", "runs", "duration_s", "cpu_count", "measurements": [{"workers", "wall_s",
"runs_per_s", "mean_run_s", "mean_run_cpu_s", "cores_used", "load_before", "load_after"}, ...],
"runs_per_s_1", "runs_per_s_2" (medians), "speedup_2_over_1", "identical_results"}``.
``cores_used`` (CPU seconds of the runs per wall second) tells a busy machine (the workers got
less than ``workers`` cores) from contention inside the runs (``mean_run_cpu_s`` grows with 2).

Usage: ``benchmarks/campaign.py --json out/bench/campaign.json [--runs 12] [--repeats 1]
[--executor local|dask]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

# benchmarks/camera.py would shadow the camera package when this file runs as a script
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from companion.experiments.campaign.grid import campaign_from_dict  # noqa: E402
from companion.experiments.campaign.runner import run_campaign  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402


def bench_campaign(runs: int, duration_s: float) -> dict:
    """The benchmark's campaign table."""
    return {
        "name": "bench",
        "seeds": runs,
        "grid": {
            "scenarios": ["sim4"],
            "controllers": ["rhc"],
            "horizon_steps": [3],
            "particles": [200],
        },
        "scenarios": {"sim4": {"duration_s": duration_s}},
        "controllers": {"rhc": {"kind": "rhc", "n_u": 5, "n_c": 3, "n_samples": 10}},
    }


def measure(campaign, kind: str, workers: int) -> tuple[dict, list[dict]]:
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        outcome = run_campaign(campaign, Path(tmp), kind=kind, workers=workers)
    if outcome.failed:
        raise SystemExit(f"benchmark runs failed: {outcome.failed[0][1]}")
    n = len(outcome.records)
    row = {
        "workers": workers,
        "wall_s": outcome.wall_s,
        "runs_per_s": n / outcome.wall_s,
        "mean_run_s": statistics.fmean(r["wall_s"] for r in outcome.records),
        "mean_run_cpu_s": statistics.fmean(r["cpu_s"] for r in outcome.records),
        # CPU seconds of the runs per wall second: the cores the workers actually got
        "cores_used": sum(r["cpu_s"] for r in outcome.records) / outcome.wall_s,
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
    }
    return row, outcome.records


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the JSON here")
    ap.add_argument("--runs", type=int, default=12, help="runs per measurement")
    ap.add_argument("--duration-s", type=float, default=60.0, help="sim time per run")
    ap.add_argument("--repeats", type=int, default=1, help="alternations of 1 and 2 workers")
    ap.add_argument("--executor", choices=("local", "dask"), default="local")
    args = ap.parse_args(argv)
    campaign = campaign_from_dict(bench_campaign(args.runs, args.duration_s), Path("bench.toml"))
    rows, results = [], {}
    for _ in range(args.repeats):
        for workers in (1, 2):
            row, recs = measure(campaign, args.executor, workers)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr)
            strip = [{k: v for k, v in r.items() if k not in ("wall_s", "cpu_s")} for r in recs]
            results.setdefault(workers, strip)
    r1 = statistics.median(r["runs_per_s"] for r in rows if r["workers"] == 1)
    r2 = statistics.median(r["runs_per_s"] for r in rows if r["workers"] == 2)
    out = {
        "executor": args.executor,
        "runs": args.runs,
        "duration_s": args.duration_s,
        "cpu_count": os.cpu_count(),
        "measurements": rows,
        "runs_per_s_1": r1,
        "runs_per_s_2": r2,
        "speedup_2_over_1": r2 / r1,
        "identical_results": results[1] == results[2],
    }
    report_json(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
