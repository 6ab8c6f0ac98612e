"""The fast search against Algorithm 1 to the letter, for the planner tests that compare them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig
from companion.planning.scoring import cost_statistics


@dataclass(frozen=True)
class Agreement:
    """Faithful mode's mean costs and 3-sigma bounds (``faithful``: its evaluation) and the mean
    and 3-sigma bound of independent fast-mode plans' mean costs (``replicas``: one row each)."""

    faithful: Any
    m_ref: np.ndarray
    b_ref: np.ndarray
    replicas: np.ndarray

    @property
    def m_fast(self) -> np.ndarray:
        return self.replicas.mean(axis=0)

    @property
    def b_fast(self) -> np.ndarray:
        return 3.0 * self.replicas.std(axis=0) / math.sqrt(len(self.replicas) - 1)


def fast_against_faithful(
    platform, motion, sensor, cfg: dict, state, pts: np.ndarray, controls: np.ndarray,
    faithful_samples: int, replicas: int,
) -> Agreement:  # fmt: skip
    """Evaluate ``controls`` from the equally weighted cloud ``pts`` by a faithful planner
    (``faithful_samples`` samples, seed 3) and ``replicas`` fast ones (20 samples, seeds 20..)."""
    log_w = np.zeros(len(pts))
    faithful = RecedingHorizonPlanner(platform, motion, sensor, RhcConfig(mode="faithful", **cfg))
    ev = faithful.evaluate(state, pts, log_w, controls, np.random.default_rng(3), faithful_samples)
    m_ref, b_ref = cost_statistics(ev.costs)
    fast = RecedingHorizonPlanner(platform, motion, sensor, RhcConfig(**cfg))
    reps = np.array(
        [
            fast.evaluate(
                state, pts, log_w, controls, np.random.default_rng(20 + r), 20
            ).costs.mean(axis=1)
            for r in range(replicas)
        ]
    )
    return Agreement(ev, m_ref, b_ref, reps)
