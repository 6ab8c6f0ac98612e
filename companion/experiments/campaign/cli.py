"""`companion campaign CAMPAIGN.toml`: the subcommand (``add_parser``). Loads the campaign, runs
it on the chosen executor (SIGTERM acts as Ctrl-C: the workers are stopped, finished lines kept),
writes the report and prints the aggregate table."""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path
from typing import Any

from companion.experiments.campaign.grid import load_campaign
from companion.experiments.campaign.report import write_outputs
from companion.experiments.campaign.runner import RESULTS, run_campaign
from infotrack.config import UserError

SCHEDULER_RE = re.compile(r"^(tcp|tls|ws|wss|inproc|ucx)://[^\s/]+(:\d+)?/?$")


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # SIGTERM as Ctrl-C: the workers are stopped, finished lines kept


def _cli(args: argparse.Namespace) -> int:
    import signal

    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        return _run_cli(args)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_cli(args: argparse.Namespace) -> int:
    campaign = load_campaign(args.campaign)
    if args.scheduler is not None:
        if args.executor != "dask":
            raise UserError("--scheduler: needs --executor dask")
        if not SCHEDULER_RE.match(args.scheduler):
            raise UserError(f"--scheduler: expected tcp://HOST:PORT, got {args.scheduler!r}")
        if args.workers is not None:
            raise UserError(
                "--workers: the scheduler's cluster has its own workers (drop --workers)"
            )
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise UserError(f"--workers: must be >= 1, got {workers}")
    out = args.out if args.out is not None else Path("out") / f"campaign-{campaign.name}"
    outcome = run_campaign(
        campaign,
        out,
        kind=args.executor,
        workers=workers,
        scheduler=args.scheduler,
        progress=sys.stderr,
    )
    meta = {
        "executor": args.executor,
        "workers": None if args.scheduler else workers,
        "scheduler": args.scheduler,
    }
    write_outputs(campaign, outcome, out, meta)
    print((out / "aggregate.md").read_text(), end="")
    print(
        f"campaign {campaign.name}: {len(outcome.records)}/{len(campaign.runs)} runs finished "
        f"({outcome.ran} now, {outcome.skipped} already done, {len(outcome.failed)} failed) "
        f"in {outcome.wall_s:.1f} s; outputs in {out}"
    )
    if outcome.pool_restarts:
        print(
            "note: a worker died; its unfinished runs were run again on a new pool "
            f"(pool restarts: {outcome.pool_restarts})"
        )
    if outcome.foreign:
        print(f"note: {outcome.foreign} lines of {out / RESULTS} belong to no run of this campaign")
    if outcome.failed:
        print(
            f"error: {len(outcome.failed)} runs failed (first: {outcome.failed[0][1]}); "
            "rerun to retry them",
            file=sys.stderr,
        )
        return 1
    return 0


def add_parser(subparsers: Any) -> None:
    """Register ``campaign``."""
    p = subparsers.add_parser(
        "campaign",
        help="run a Monte Carlo grid of experiment runs (local process pool or Dask)",
        description="Run the grid scenario x controller x horizon x particles x seeds of a "
        "campaign file (a path or a bundled name in configs/campaigns/, e.g. horizon). Each "
        "finished run is one line of OUT/results.jsonl; a rerun with the same --out skips "
        "finished runs. At the end: aggregate.csv, aggregate.md, cost_vs_horizon.png, "
        "summary.json.",
    )
    p.add_argument("campaign", metavar="CAMPAIGN.toml", help="campaign file or bundled name")
    p.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="local: a process pool here; dask: a dask.distributed cluster",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="with --executor dask: an existing scheduler (default: a LocalCluster on 127.0.0.1)",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="worker processes (default: the CPU count)"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default out/campaign-NAME)"
    )
    p.set_defaults(func=_cli)
