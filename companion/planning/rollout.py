"""A rollout cost-to-go in the objective: each candidate scored over its horizon plus the steps a
base policy flies after it.

The entropy cost of eq. (4) sees ``T`` steps; what a candidate leaves the aircraft able to see
after them is valued only by the tie-break (``planning.terminal``), and only among candidates the
horizon cannot tell apart. Bertsekas' rollout algorithm puts it in the objective instead: every
candidate's ``T`` controls are followed by ``M`` controls of a base policy flown from its end
state, and the candidate is chosen on the sampled expected entropy of all ``T + M`` steps, with the
same estimator, samples and common random numbers as the horizon (``RecedingHorizonPlanner
.evaluate``). The base policy is the proportional controller of Simulation 2 steering at the
target mean predicted without observations (``planning.terminal.predicted_track``): a
rollout of a base policy is in expectation no worse than the base policy itself, so the planner
inherits at least proportional control's reach beyond the horizon.

The plan still reports the ``T``-step costs (its calibration compares those with the realised
cost); ``Plan.evaluated["rollout_cost_mean"]`` holds the ``T + M``-step means the choice used and
``Plan.p_detect`` is over all ``T + M`` steps. Measured on sim4 with the road prior (seeds
201-205, M = 6): no gain over the plain planner (issue 17), so it is off by default.
Pure: randomness comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from companion.planning.platform import (
    CoordinatedTurn,
    PlatformState,
    Rollout,
    arc_step,
    wrap_angle,
)
from companion.planning.rhc import Plan, RecedingHorizonPlanner, RhcConfig
from companion.planning.scoring import cost_statistics
from companion.planning.terminal import predicted_track
from companion.tracking.camera_sensor import CameraSensor

BASE_GAIN_PER_S = 0.5  # the base policy's gain: Simulation 2's proportional controller


def base_policy_tails(
    rollout: Rollout,
    speed_mps: float,
    track: np.ndarray,
    dt: float,
    u_max: float,
    gain_per_s: float = BASE_GAIN_PER_S,
) -> np.ndarray:
    """(C, M) turn rates of the proportional base policy flown from each candidate's end state
    (the last column of ``rollout``), toward ``track[j]`` (M + 1, 2) at the start of tail step
    ``j``: ``clip(gain * wrap(bearing - yaw), -u_max, u_max)``, each held ``dt``, as
    ``ProportionalController.control`` commands it once a control period."""
    n = np.array(rollout.north[:, -1], float)
    e = np.array(rollout.east[:, -1], float)
    y = np.array(rollout.yaw[:, -1], float)
    steps = len(track) - 1
    tails = np.empty((len(n), steps))
    for j in range(steps):
        err = wrap_angle(np.arctan2(track[j, 1] - e, track[j, 0] - n) - y)
        u = np.clip(gain_per_s * err, -u_max, u_max)
        tails[:, j] = u
        n, e, y = arc_step(n, e, y, u, speed_mps, dt)
    return tails


class RolloutPlanner(RecedingHorizonPlanner):
    """The receding-horizon planner choosing on the horizon plus ``rollout_steps`` base-policy
    steps (the module docstring). ``rollout_steps=0`` is the plain planner."""

    def __init__(
        self,
        platform: CoordinatedTurn,
        motion: Any,
        sensor: CameraSensor,
        config: RhcConfig | None = None,
        rollout_steps: int = 6,
        gain_per_s: float = BASE_GAIN_PER_S,
    ) -> None:
        super().__init__(platform, motion, sensor, config)
        if rollout_steps < 0:
            raise ValueError(f"rollout_steps must be >= 0, got {rollout_steps!r}")
        if not gain_per_s > 0.0:
            raise ValueError(f"gain_per_s must be > 0, got {gain_per_s!r}")
        self.rollout_steps = int(rollout_steps)
        self.gain = float(gain_per_s)

    def extended_controls(
        self,
        state: PlatformState,
        positions: np.ndarray,
        log_weights: np.ndarray,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """(C, T + M): every candidate followed by its base-policy tail."""
        cfg = self.config
        controls = self.candidates
        rollout = self.platform.rollout(state, controls, cfg.dt_s)
        track = predicted_track(
            self.motion,
            positions,
            log_weights,
            cfg.dt_s,
            cfg.horizon_steps,
            self.rollout_steps,
            rng,
        )
        tails = base_policy_tails(
            rollout, state.speed_mps, track, cfg.dt_s, self.platform.u_max, self.gain
        )
        return np.concatenate([controls, tails], axis=1)

    def plan(
        self,
        state: PlatformState,
        positions: np.ndarray,
        log_weights: np.ndarray,
        rng: np.random.Generator,
        stop: Callable[[], bool] | None = None,
    ) -> Plan:
        """The candidate with the least sampled expected entropy over ``T + M`` steps (adaptive
        batches and the tie-break as the plain planner's, on those costs); the plan reports the
        ``T``-step costs. ``stop`` may cut the evaluation short (as ``evaluate``)."""
        if self.rollout_steps == 0:
            return super().plan(state, positions, log_weights, rng, stop)
        cfg = self.config
        controls = self.candidates
        t = cfg.horizon_steps
        ext = self.extended_controls(state, positions, log_weights, rng)
        ev = self.evaluate(state, positions, log_weights, ext, rng, cfg.n_samples, stop)
        ev, _, _ = self.sample_until_separated(
            ev, lambda n: self.evaluate(state, positions, log_weights, ext, rng, n, stop), stop
        )
        full_mean, _ = cost_statistics(ev.costs)
        best = int(np.nanargmin(full_mean))
        rollout = self.platform.rollout(state, controls, cfg.dt_s)
        best = self.tie_broken(state, positions, log_weights, rollout, ev.costs, best, rng)
        head = np.nansum(ev.step_entropy[:, :, :t], axis=2)
        mean, bound = cost_statistics(head)
        predictive = None
        if cfg.predictive_runs:
            predictive = self.predictive_costs(
                state, positions, log_weights, controls[best], rng, stop
            )
        return Plan(
            controls,
            best,
            mean,
            bound,
            ev.detected.mean(axis=1),
            ev.step_entropy[:, :, :t].mean(axis=1),
            head.shape[1],
            rollout,
            head,
            predictive,
            {"rollout_steps": self.rollout_steps, "rollout_cost_mean": full_mean.tolist()},
        )
