"""The planner steps that the batched-entropy tests score: ``benchmarks/planner_entropy.py``'s
three cloud kinds (spread search cloud, tight tracked one, road cloud), each with the six horizon
steps of one standard plan, and the batched entropy of one step's columns."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from companion.planning.column_entropy import column_entropies
from companion.planning.column_likelihood import CameraColumns

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "planner_entropy.py"
_SPEC = importlib.util.spec_from_file_location("planner_entropy_bench", _PATH)
bench = importlib.util.module_from_spec(_SPEC)
sys.modules[_SPEC.name] = bench  # (dataclasses look their module up)
_SPEC.loader.exec_module(bench)


def planner_steps_by_kind(particles: int = 500) -> dict:
    """Per cloud kind: the cloud and the six horizon steps of one standard plan."""
    out = {}
    for kind in bench.KINDS:
        cloud = bench.build_cloud(kind, particles, 0)
        out[kind] = (cloud, bench.planner_steps(cloud, 0))
    return out


def batched_entropies(step, motion) -> np.ndarray:
    """``column_entropies`` of one planner step's columns (the fast planner's call)."""
    lik = CameraColumns(step.sensors, step.group, step.z)
    return column_entropies(
        step.x_prev, step.x, step.prior_lw, step.parent, step.ll, motion, 1.0, lik, step.log_mix
    )
