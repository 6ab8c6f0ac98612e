"""`companion experiment NAME`: one subcommand per experiment module's ``register``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.experiments import compare, kalman, passes
from companion.experiments.sim_cli import SIM_EXPERIMENTS

EXPERIMENTS: list[Callable[[Any], None]] = [
    kalman.register,
    *SIM_EXPERIMENTS,
    passes.register,
    compare.register,
]


def add_parser(subparsers: Any) -> None:
    """Register ``experiment`` with one subcommand per entry of ``EXPERIMENTS``."""
    p = subparsers.add_parser("experiment", help="run one of the paper's simulations")
    sub = p.add_subparsers(dest="experiment", required=True, metavar="EXPERIMENT")
    for register in EXPERIMENTS:
        register(sub)
