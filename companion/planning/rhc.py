"""Receding-horizon entropy planner: eqs. (4) and (10), Algorithm 1.

Candidates: ``N_u`` turn rates uniformly over ``[-u_max, u_max]``, each held for ``N_c`` steps of
``dt`` over a horizon of ``T`` steps (``N_u ** ceil(T / N_c)`` sequences, searched exhaustively as
in the paper). Each candidate's cost ``J = sum_i H(p(X_{k+i} | z_1..z_k, Z_{k+1}..Z_{k+i}))`` is
estimated by the mean over ``N_s`` sampled observation sequences (eq. 10), with the 3-sigma bound
``3 sigma_N / sqrt(N_s - 1)`` of section III-A; the planner also reports each candidate's
probability of detection (the fraction of sampled sequences with at least one detection).

Two modes compute the same estimator:

- ``faithful``: Algorithm 1 to the letter, one simulated filter per candidate and sample:
  predict, sample z (eq. 11), update, entropy (eqs. 13-14, ``tracking.entropy.piecewise_linear``),
  resample, every step.
- ``fast`` (default): the particles are propagated once per horizon step and shared by every
  candidate and sample (common random numbers: the same particle noise and the same observation
  uniforms for all candidates, which also shrinks the noise of cost differences); the filter keeps
  weights instead of resampling inside the horizon; each step has one triangulation, one mixture sum
  ``sum_j w_j p(x_i | x_j)`` as a matrix product for all weight columns, and all entropies as
  one array operation. Columns that are provably identical (candidates sharing a control prefix,
  samples that saw nothing from the same parent) are computed once. ``mixture="float32"``
  (default) takes the dense mixture's kernel and product in float32
  (``mixture.dense_mixture32``: the step entropies agree with ``mixture="exact"``, the float64
  reference, to ~1e-7 nats); on large
  clouds its blocks of (points, components) that are all beyond the clip are skipped, and with
  ``binned=True`` (default) a large compact cloud's mixture is the grid sum of
  ``planning.grid_mixture`` when its cost model says so (absolute error <= 1.1e-5 of the column
  weight; plan entropies within 1e-6 nats of the exact path in the tests). BLAS runs on
  ``blas_threads`` threads (1) during the evaluation when threadpoolctl is installed.

``tie_break="distance"``: when candidates cannot be told apart from the best (the mean of their
paired cost difference over the same sampled sequences is within its 3-sigma bound), choose among
those the one ending nearest the predicted target mean at the end
of the horizon. Without it a target beyond the horizon's reach makes every candidate cost the
same and the choice is noise (the finite horizon's myopia); with it the plane closes in until the
entropy costs differ. ``tie_break="intercept"`` ranks the tied candidates by a cost-to-go instead:
how many steps a base policy flown from each candidate's end state needs to bring the predicted
target into the footprint (``planning.terminal``, a rollout heuristic), then by the distance. After
an overflight, when the target is behind the aircraft and out of every candidate's reach, it turns
back at once instead of flying on toward where the target will be. ``none`` (default) is the
paper's plain argmin.

``adaptive``: draw further batches of samples until the best candidate's 3-sigma interval
separates from the runner-up's or ``max_samples`` is reached (end of section III-A).

``pointing``: the camera of the looks. "fixed" (default) is the mount as configured; with a
``[camera.gimbal]``, "look-at" puts each look's camera on the attitude the live look-at policy
would command there and "planned" adds the aim offsets of a greedy per-step choice
(``planning.gimbal_model``; ``Plan.gimbal`` and ``Plan.pointing`` record them). The attitudes are
a function of the plan's inputs, so the search, the adaptive batches, the predictive runs and the
"intercept" tie-break's base policy (``planning.terminal``) share them.

The parts live beside this module, composed here: ``planning.candidates`` (the turn-rate
sequences and the camera poses along their rollouts), ``planning.scoring`` (the sampled costs,
faithful and fast), ``planning.mixture`` and ``planning.kernels32`` (the fast path's mixture sums)
and ``planning.tie_break`` (the tie-break rules).

Pure: no I/O; randomness comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.planning.candidates import candidate_controls
from companion.planning.gimbal_model import GimbalPlanModel
from companion.planning.options import (
    GIMBAL_RATE_DPS,
    MIXTURES,
    MODES,
    PLANNER_ESTIMATORS,
    POINTINGS,
    TIE_BREAKS,
)
from companion.planning.platform import CoordinatedTurn, PlatformState, Rollout
from companion.planning.scoring import (
    COLUMN_ESTIMATORS,
    Evaluation,
    cost_statistics,
    evaluate_faithful,
    evaluate_fast,
    separated,
)
from companion.planning.terminal import predicted_track
from companion.planning.tie_break import (
    most_mass_in_reach,
    nearest_end,
    predicted_mean,
    predicted_particles,
    soonest_in_view,
    tied_with_best,
)
from companion.tracking.camera_sensor import CameraSensor
from companion.tracking.entropy import get_estimator
from companion.tracking.particles import normalize_log_weights


@dataclass(frozen=True)
class RhcConfig:
    """Planner settings (the paper's Simulation 4: N_u = 5, N_c = 3, T = 6, dt = 1 s)."""

    n_u: int = 5
    n_c: int = 3
    horizon_steps: int = 6
    dt_s: float = 1.0
    n_samples: int = 20
    mode: str = "fast"
    adaptive: bool = False
    max_samples: int = 100
    sample_batch: int = 10
    tie_break: str = "none"
    terminal_horizon_s: float = 40.0  # how far the "intercept" tie-break's base policy looks
    mixture: str = "float32"
    # BLAS threads during the fast evaluation (threadpoolctl, the ``fast`` extra; None: leave the
    # library's own): threaded calls leave spinning workers that halve a loaded 2-core machine
    blas_threads: int | None = 1
    # with mixture="float32": the binned (grid) mixture of ``planning.grid_mixture`` for compact
    # clouds, where its cost model says it is cheaper than the dense sum (approximate: see there)
    binned: bool = True
    # looks (camera frames) per horizon step, at their own poses along the step, the last at the
    # step's end: the camera rate times dt in `companion run`, 1 in the paper's experiments
    frames_per_step: int = 1
    # the step entropy the candidates are scored with (``PLANNER_ESTIMATORS``)
    estimator: str = "piecewise-linear"
    # independent re-evaluations of the chosen sequence, each with its own particle propagation
    # (``Plan.predictive``): the fast search shares one propagation across samples (common random
    # numbers), so its samples understate the spread of the cost the filter will have
    predictive_runs: int = 0
    # the camera's pointing in the rollouts (``POINTINGS``): "fixed", the mount as configured
    # (the paper's); "look-at", each look's camera on the gimbal attitude the live look-at policy
    # would command there (``planning.gimbal_model``); "planned", pointing offsets searched with
    # the turns. The last two need a camera with a gimbal (checked by the planner)
    pointing: str = "fixed"
    # the modelled pointing's slew limit (deg/s), as ``[companion] gimbal_rate_dps``
    gimbal_rate_dps: float = GIMBAL_RATE_DPS

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.n_u < 1 or self.n_c < 1 or self.horizon_steps < 1:
            raise ValueError("n_u, n_c and horizon_steps must be >= 1")
        if self.n_samples < 2:
            raise ValueError("n_samples must be >= 2 (the bound needs sigma_N / sqrt(N_s - 1))")
        if not self.dt_s > 0.0:
            raise ValueError("dt_s must be > 0")
        if self.tie_break not in TIE_BREAKS:
            raise ValueError(f"tie_break must be one of {TIE_BREAKS}, got {self.tie_break!r}")
        if self.mixture not in MIXTURES:
            raise ValueError(f"mixture must be one of {MIXTURES}, got {self.mixture!r}")
        if self.predictive_runs < 0:
            raise ValueError(f"predictive_runs must be >= 0, got {self.predictive_runs!r}")
        if self.frames_per_step < 1:
            raise ValueError(f"frames_per_step must be >= 1, got {self.frames_per_step!r}")
        if self.estimator not in PLANNER_ESTIMATORS:
            raise ValueError(
                f"estimator must be one of {PLANNER_ESTIMATORS}, got {self.estimator!r}"
            )
        if self.pointing not in POINTINGS:
            raise ValueError(f"pointing must be one of {POINTINGS}, got {self.pointing!r}")
        if not (math.isfinite(self.gimbal_rate_dps) and self.gimbal_rate_dps > 0.0):
            raise ValueError(f"gimbal_rate_dps must be > 0, got {self.gimbal_rate_dps!r}")
        if self.blas_threads is not None and self.blas_threads < 1:
            raise ValueError(f"blas_threads must be >= 1 or None, got {self.blas_threads!r}")


@dataclass(frozen=True)
class Plan:
    """The planner's answer: the chosen sequence plus every candidate's statistics."""

    controls: np.ndarray  # (C, T) candidates
    best: int
    cost_mean: np.ndarray  # (C,)
    cost_bound: np.ndarray  # (C,) 3-sigma bound of the mean (3 sigma_N / sqrt(N_s - 1))
    p_detect: np.ndarray  # (C,)
    step_entropy_mean: np.ndarray  # (C, T) predicted expected entropy per step
    n_samples: int
    rollout: Rollout
    costs: np.ndarray  # (C, S) each candidate's sampled costs J^s
    # the chosen sequence's costs from ``predictive_runs`` independent evaluations (R S,), or None
    predictive: np.ndarray | None = None
    # a plan made against a deadline: what it evaluated and what it had no time for
    # (``RecedingHorizonPlanner.plan``); None for a plan without one
    evaluated: dict[str, Any] | None = None
    # pointing "planned": each candidate's aim offsets (C, T, 2) north/east from the look-at aim
    # point, per step (None otherwise); "look-at" and "planned": the gimbal's (pitch, yaw from the
    # heading) at each step's last look (C, T, 2), radians (None for the fixed camera)
    pointing: np.ndarray | None = None
    gimbal: np.ndarray | None = None

    @property
    def sequence(self) -> np.ndarray:
        """The chosen control sequence (T,)."""
        return self.controls[self.best]

    @property
    def best_costs(self) -> np.ndarray:
        """The chosen sequence's sampled costs: the predictive runs' when there are any (the
        honest spread), else the search's own samples."""
        return self.costs[self.best] if self.predictive is None else self.predictive

    @property
    def u(self) -> float:
        """The first control of the chosen sequence (applied, then re-planned)."""
        return float(self.controls[self.best, 0])

    def summary(self) -> dict[str, Any]:
        out = {
            "best": self.best,
            "sequence": self.sequence.tolist(),
            "cost_mean": self.cost_mean.tolist(),
            "cost_bound": self.cost_bound.tolist(),
            "p_detect": self.p_detect.tolist(),
            "n_samples": self.n_samples,
            "best_costs": self.best_costs.tolist(),
        }
        if self.evaluated is not None:
            out["evaluated"] = dict(self.evaluated)
        if self.pointing is not None:
            out["pointing_offset_ne"] = self.pointing[self.best].tolist()
        if self.gimbal is not None:
            out["gimbal_deg"] = np.degrees(self.gimbal[self.best]).tolist()
        return out


class RecedingHorizonPlanner:
    """Exhaustive receding-horizon search over held turn-rate sequences (eq. 4)."""

    def __init__(
        self,
        platform: CoordinatedTurn,
        motion: Any,
        sensor: CameraSensor,
        config: RhcConfig | None = None,
    ) -> None:
        self.platform = platform
        self.motion = motion
        self.sensor = sensor
        self.config = config or RhcConfig()
        c = self.config
        if c.pointing != "fixed" and sensor.camera.gimbal is None:
            raise ValueError(
                f"RhcConfig.pointing {c.pointing!r} needs a camera with a gimbal "
                "([camera.gimbal]); this sensor's camera has none"
            )
        self.gimbal = None  # the pointed gimbal's model (pointing "look-at", "planned")
        if c.pointing != "fixed":
            self.gimbal = GimbalPlanModel.of(sensor, c.gimbal_rate_dps, c.pointing == "planned")
        self.candidates = candidate_controls(platform.u_max, c.n_u, c.n_c, c.horizon_steps)
        self._estimator = get_estimator(c.estimator)  # faithful mode; fast mode batches it

    # -- public ------------------------------------------------------------------------------
    def plan(
        self,
        state: PlatformState,
        positions: np.ndarray,
        log_weights: np.ndarray,
        rng: np.random.Generator,
        stop: Callable[[], bool] | None = None,
    ) -> Plan:
        """Evaluate every candidate from the current filter (positions (N, 2), log-weights (N,))
        and return the minimum-expected-entropy sequence with the statistics of all.

        ``stop()`` makes it an anytime plan (a deadline; the caller owns the clock): asked
        between units of work, and once it says so the plan is made from what was evaluated by
        then. The search's horizon ends at the step reached (the first step is always
        evaluated), in faithful mode the candidates not reached are left out, further adaptive
        batches and predictive runs are not started (one cut short is dropped); the tie-break
        still runs. ``Plan.evaluated`` records all of it."""
        cfg = self.config
        controls = self.candidates
        x0, lw0 = _inputs(positions, log_weights)
        looks, offsets = self.looks(state, x0, lw0, controls)
        ev = self._score(x0, lw0, controls, looks, rng, cfg.n_samples, stop)
        ev, batches_dropped, samples_skipped = self.sample_until_separated(
            ev, lambda n: self._score(x0, lw0, controls, looks, rng, n, stop), stop
        )
        mean, bound = cost_statistics(ev.costs)
        done = np.ones(len(controls), bool) if ev.evaluated is None else ev.evaluated
        best = int(np.flatnonzero(done)[np.argmin(mean[done])])
        rollout = self.platform.rollout(state, controls, cfg.dt_s)
        best = self.tie_broken(state, positions, log_weights, rollout, ev.costs, best, rng)
        predictive = None
        if cfg.predictive_runs:
            predictive = self.predictive_costs(
                state, positions, log_weights, controls[best], rng, stop
            )
        record = None
        if stop is not None:
            record = self._evaluated(ev, done, samples_skipped, batches_dropped, predictive)
        p_detect = ev.detected.mean(axis=1)
        if ev.evaluated is not None:
            p_detect = np.where(done, p_detect, np.nan)  # candidates not reached: unknown
        gimbal = None
        if looks.gimbal_pitch is not None and looks.gimbal_yaw is not None:
            last = slice(cfg.frames_per_step - 1, None, cfg.frames_per_step)
            gimbal = np.stack([looks.gimbal_pitch[:, last], looks.gimbal_yaw[:, last]], axis=-1)
        return Plan(
            controls,
            best,
            mean,
            bound,
            p_detect,
            ev.step_entropy.mean(axis=1),
            ev.costs.shape[1],
            rollout,
            ev.costs,
            predictive,
            record,
            offsets if cfg.pointing == "planned" else None,
            gimbal,
        )

    def sample_until_separated(
        self,
        ev: Evaluation,
        score_more: Callable[[int], Evaluation],
        stop: Callable[[], bool] | None = None,
    ) -> tuple[Evaluation, int, int]:
        """With ``adaptive``, further batches of samples (``score_more(n)``) until the best
        candidate separates from the runner-up or ``max_samples`` (section III-A): (the
        evaluation, batches dropped cut short, samples skipped)."""
        cfg = self.config
        if not cfg.adaptive:
            return ev, 0, 0
        while ev.costs.shape[1] < cfg.max_samples and not separated(ev.costs):
            more = min(cfg.sample_batch, cfg.max_samples - ev.costs.shape[1])
            if more < 2:
                break
            if not ev.complete or (stop is not None and stop()):
                return ev, 0, cfg.max_samples - ev.costs.shape[1]
            extra = score_more(more)
            if not extra.complete:
                return ev, 1, cfg.max_samples - ev.costs.shape[1]
            ev = ev.concat(extra)
        return ev, 0, 0

    def tie_broken(
        self,
        state: PlatformState,
        positions: np.ndarray,
        log_weights: np.ndarray,
        rollout: Rollout,
        costs: np.ndarray,
        best: int,
        rng: np.random.Generator,
    ) -> int:
        """``best``, or the tie-break's choice among the candidates whose sampled costs the
        horizon cannot tell apart from it (``tie_break`` "none": ``best``)."""
        if self.config.tie_break == "none":
            return best
        tied = tied_with_best(costs, best)
        if np.count_nonzero(tied) > 1:
            return self._break_tie(state, positions, log_weights, rollout, tied, rng)
        return best

    def _evaluated(
        self,
        ev: Evaluation,
        done: np.ndarray,
        samples_skipped: int,
        batches_dropped: int,
        predictive: np.ndarray | None,
    ) -> dict[str, Any]:
        """The plan record of an anytime plan: what was evaluated, what was skipped."""
        cfg = self.config
        steps = cfg.horizon_steps if ev.horizon_steps is None else ev.horizon_steps
        runs = 0 if predictive is None else len(predictive) // cfg.n_samples
        n_done = int(np.count_nonzero(done))
        out = {
            "candidates": n_done,
            "candidates_skipped": len(done) - n_done,
            "horizon_steps": steps,
            "horizon_steps_skipped": cfg.horizon_steps - steps,
            "samples": int(ev.costs.shape[1]),
            # adaptive: the samples up to max_samples that the deadline left undrawn (a batch
            # cut short is dropped whole and counted in these)
            "samples_skipped": samples_skipped,
            "sample_batches_dropped": batches_dropped,
            "predictive_runs": runs,
            "predictive_runs_skipped": cfg.predictive_runs - runs,
        }
        out["deadline_hit"] = bool(
            out["candidates_skipped"]
            or out["horizon_steps_skipped"]
            or samples_skipped
            or out["predictive_runs_skipped"]
        )
        return out

    def predictive_costs(
        self,
        state: PlatformState,
        positions: np.ndarray,
        log_weights: np.ndarray,
        sequence: np.ndarray,
        rng: np.random.Generator,
        stop: Callable[[], bool] | None = None,
    ) -> np.ndarray | None:
        """The costs (R N_s,) of ``sequence`` (T,) from ``predictive_runs`` = R evaluations, each
        with its own particle propagation (``RhcConfig.predictive_runs``). With ``stop`` (a
        deadline) a run is started only while it says go on and kept only when it was finished:
        fewer runs, or None when there was no time for any."""
        cfg = self.config
        chosen = np.asarray(sequence, float)[None, :]
        runs = []
        for _ in range(cfg.predictive_runs):
            if stop is not None and stop():
                break
            ev = self.evaluate(state, positions, log_weights, chosen, rng, cfg.n_samples, stop)
            if not ev.complete:
                break
            runs.append(ev.costs[0])
        return np.concatenate(runs) if runs else None

    def predicted_mean(
        self, positions: np.ndarray, log_weights: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """The filter mean predicted to the end of the horizon (no observations)."""
        cfg = self.config
        return predicted_mean(self.motion, positions, log_weights, cfg.dt_s, cfg.horizon_steps, rng)

    def _break_tie(
        self,
        state: PlatformState,
        positions: np.ndarray,
        log_weights: np.ndarray,
        rollout: Rollout,
        tied: np.ndarray,
        rng: np.random.Generator,
    ) -> int:
        """Among ``tied`` candidates: "distance", the one ending nearest the predicted target
        mean; "intercept", the one from whose end the base policy of ``planning.terminal`` sees
        the predicted target soonest (then nearest)."""
        cfg = self.config
        if cfg.tie_break == "distance":
            return nearest_end(rollout, tied, self.predicted_mean(positions, log_weights, rng))
        if cfg.tie_break == "mass":
            x = predicted_particles(self.motion, positions, cfg.dt_s, cfg.horizon_steps, rng)
            return most_mass_in_reach(
                rollout,
                tied,
                x,
                log_weights,
                state.speed_mps,
                state.speed_mps / self.platform.u_max,
                cfg.horizon_steps * cfg.dt_s,
            )
        track = predicted_track(
            self.motion,
            positions,
            log_weights,
            cfg.dt_s,
            cfg.horizon_steps,
            math.ceil(cfg.terminal_horizon_s / cfg.dt_s),
            rng,
        )
        return soonest_in_view(
            rollout,
            tied,
            track,
            self.sensor.camera,
            state.speed_mps,
            state.altitude_m,
            cfg.dt_s,
            self.platform.u_max,
            None if self.gimbal is None else self.gimbal.view(state.altitude_m),
        )

    def evaluate(
        self,
        state: PlatformState,
        positions: np.ndarray,
        log_weights: np.ndarray,
        controls: np.ndarray,
        rng: np.random.Generator,
        n_samples: int,
        stop: Callable[[], bool] | None = None,
    ) -> Evaluation:
        """Sampled horizon costs of the control sequences ``controls`` (C, T); ``stop`` (a
        deadline) may cut it short (``Evaluation.horizon_steps`` / ``evaluated``)."""
        controls = self.platform.clip(np.atleast_2d(controls))
        x0, lw0 = _inputs(positions, log_weights)
        looks, _ = self.looks(state, x0, lw0, controls)
        return self._score(x0, lw0, controls, looks, rng, n_samples, stop)

    def looks(
        self, state: PlatformState, x0: np.ndarray, lw0: np.ndarray, controls: np.ndarray
    ) -> tuple[Rollout, np.ndarray | None]:
        """The camera's looks along ``controls`` (C, T): ``frames_per_step`` poses per step (the
        last at the step's end), with the pointed gimbal's attitudes unless the camera is fixed,
        and the planned aim offsets (C, T, 2) (None for the fixed camera)."""
        cfg = self.config
        kl = cfg.frames_per_step
        looks = self.platform.rollout(state, np.repeat(controls, kl, axis=1), cfg.dt_s / kl)
        if self.gimbal is None:
            return looks, None
        w = np.exp(lw0)
        return self.gimbal.point(state, x0, w, looks, kl, cfg.dt_s, self.motion, self.sensor)

    def _score(
        self,
        x0: np.ndarray,
        lw0: np.ndarray,
        controls: np.ndarray,
        looks: Rollout,
        rng: np.random.Generator,
        n_samples: int,
        stop: Callable[[], bool] | None = None,
    ) -> Evaluation:
        """The sampled costs of ``controls`` flown as ``looks`` (``looks``), faithful or fast."""
        cfg = self.config
        kl = cfg.frames_per_step
        if cfg.mode == "faithful":
            return evaluate_faithful(
                x0,
                lw0,
                looks,
                self.motion,
                self.sensor,
                self._estimator,
                cfg.dt_s,
                rng,
                n_samples,
                kl,
                stop,
            )
        return evaluate_fast(
            x0,
            lw0,
            controls,
            looks,
            self.motion,
            self.sensor,
            cfg.dt_s,
            rng,
            n_samples,
            cfg.mixture,
            cfg.binned,
            cfg.blas_threads,
            kl,
            COLUMN_ESTIMATORS[cfg.estimator],
            stop,
        )


def _inputs(positions: np.ndarray, log_weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The particles (N, 2) and their normalised log-weights (N,) as the scoring takes them."""
    x0 = np.asarray(positions, float).reshape(-1, 2)
    return x0, normalize_log_weights(np.asarray(log_weights, float))
