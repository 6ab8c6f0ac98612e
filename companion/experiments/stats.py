"""The step log of one experiment run and what is measured from it: per-run metrics, Simulation
3's approach metrics, and the paired (seed by seed) difference with its 95 % interval.

Metrics per run: the realised cost at step k is the sum of the realised filtering entropies over
the next T steps (Figure 9); ``time_avg_cost`` is its mean over the steps where the window fits;
``mean_entropy`` the mean filtering entropy; ``rms_position_error_m`` the RMS distance of the
filter mean from the truth; ``time_to_first_detection_s``; ``fraction_time_target_in_footprint``.
Simulation 3 also measures the approach (``approach_metrics``): whether the path curves away from
the target before it closes in (Figure 7).

Calibration of the planner's predictions (``calibration_series``, ``pooled_calibration``, with
``planning.calibration``): each plan's predicted cost (the chosen candidate's mean) and sampled
costs against the cost realised over that plan's own horizon (``plan_realised_costs``: the
entropies logged at steps k..k+T-1, the filter after each of the T steps the plan predicted).

Pure functions of the log (no simulator, no I/O): the runner, the figures, the pass study and
``companion campaign``'s aggregate table all use them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.planning.calibration import CalibrationSeries

METRICS = (
    "time_avg_cost",
    "mean_entropy",
    "rms_position_error_m",
    "time_to_first_detection_s",
    "fraction_time_target_in_footprint",
)


@dataclass
class RunLog:
    """Per-step records of one run (lists of equal length, one entry per control step)."""

    time_s: list[float] = field(default_factory=list)
    uav_ne: list[list[float]] = field(default_factory=list)
    target_ne: list[list[float]] = field(default_factory=list)
    estimate_ne: list[list[float]] = field(default_factory=list)
    entropy: list[float] = field(default_factory=list)
    detected: list[bool] = field(default_factory=list)
    in_footprint: list[bool] = field(default_factory=list)
    u: list[float] = field(default_factory=list)
    predicted_cost: list[float] = field(default_factory=list)
    predicted_bound: list[float] = field(default_factory=list)
    # the chosen candidate's N_s sampled costs J^s behind predicted_cost (None: no prediction)
    predicted_samples: list[list[float] | None] = field(default_factory=list)
    snapshots: list[dict[str, Any]] = field(default_factory=list)
    # (north, east, yaw) of the aircraft when step k's control was chosen (not in step_dict)
    state_before: list[list[float]] = field(default_factory=list)
    # the horizon (in control steps) that predicted_cost sums over (None: no predictions)
    predicted_horizon_steps: int | None = None
    # (pitch from the horizon, yaw from the heading) radians of the gimbal at each step's frame
    # (empty: a camera without a gimbal; then not in step_dict)
    gimbal: list[list[float]] = field(default_factory=list)

    def step_dict(self, k: int) -> dict[str, Any]:
        extra = {"gimbal": self.gimbal[k]} if k < len(self.gimbal) else {}
        return {
            "time_s": self.time_s[k],
            "uav_ne": self.uav_ne[k],
            "target_ne": self.target_ne[k],
            "estimate_ne": self.estimate_ne[k],
            "entropy": self.entropy[k],
            "detected": self.detected[k],
            "in_footprint": self.in_footprint[k],
            "u": self.u[k],
            "predicted_cost": self.predicted_cost[k],
            "predicted_bound": self.predicted_bound[k],
            "predicted_samples": (
                self.predicted_samples[k] if k < len(self.predicted_samples) else None
            ),
            **extra,
        }


def realised_costs(entropy: np.ndarray, horizon: int) -> np.ndarray:
    """Realised cost at each step k: sum of the filtering entropies of steps k+1..k+T (Figure 9);
    only the steps whose window lies inside the run."""
    h = np.asarray(entropy, float)
    n = len(h) - horizon
    if n <= 0:
        return np.zeros(0)
    c = np.concatenate([[0.0], np.cumsum(h)])
    k = np.arange(n)
    return c[k + 1 + horizon] - c[k + 1]


def plan_realised_costs(entropy: np.ndarray, horizon: int) -> np.ndarray:
    """The realised cost of the plan made before step k (P,), one per logged step: the sum of the
    entropies logged at steps k..k+T-1 (entry k is the filter after step k's move and frame, the
    first step the plan predicts); NaN where the run ended inside the horizon.
    ``realised_costs`` (the Figure 9 metric) sums the window one step later, k+1..k+T."""
    h = np.asarray(entropy, float)
    out = np.full(len(h), np.nan)
    n = len(h) - horizon + 1
    if horizon >= 1 and n > 0:
        c = np.concatenate([[0.0], np.cumsum(h)])
        k = np.arange(n)
        out[:n] = c[k + horizon] - c[k]
    return out


def calibration_series(log: RunLog) -> CalibrationSeries | None:
    """The run's plans with a prediction (and its samples) and their realised costs; None when
    the run made no predictions."""
    t = log.predicted_horizon_steps
    if t is None or not log.predicted_samples:
        return None
    keep = [k for k, s in enumerate(log.predicted_samples) if s is not None]
    if not keep:
        return None
    realised = plan_realised_costs(np.asarray(log.entropy, float), t)
    idx = np.asarray(keep)
    # the plan before step k is made at the time the previous step ended (the run starts at 0)
    made_s = np.concatenate([[0.0], np.asarray(log.time_s, float)[:-1]])
    return CalibrationSeries(
        made_s[idx],
        np.asarray(log.predicted_cost, float)[idx],
        np.asarray(log.predicted_bound, float)[idx],
        np.asarray([log.predicted_samples[k] for k in keep], float),
        realised[idx],
    )


def pooled_calibration(logs: list[RunLog]) -> dict[str, Any] | None:
    """``planning.calibration`` over every plan of every run (seeds pooled); None when no run
    made predictions."""
    parts = [s for s in map(calibration_series, logs) if s is not None]
    if not parts:
        return None
    return CalibrationSeries.pooled(parts).calibration()


def run_metrics(log: RunLog, horizon: int, dt: float) -> dict[str, float | None]:
    """The issue's per-run metrics."""
    h = np.asarray(log.entropy, float)
    err = np.linalg.norm(np.asarray(log.estimate_ne) - np.asarray(log.target_ne), axis=1)
    det = np.flatnonzero(log.detected)
    costs = realised_costs(h, horizon)
    return {
        "time_avg_cost": float(np.mean(costs)) if len(costs) else None,
        "mean_entropy": float(np.mean(h)),
        "rms_position_error_m": float(np.sqrt(np.mean(err**2))),
        "time_to_first_detection_s": float(log.time_s[det[0]]) if len(det) else None,
        "fraction_time_target_in_footprint": float(np.mean(log.in_footprint)),
    }


APPROACH_METRICS = (
    "approach_turn_away_s",
    "approach_swerve_deg",
    "approach_lateral_max_m",
    "first_pass_miss_m",
    "first_pass_time_s",
)
PASS_END_M = 50.0  # the first pass ends once the aircraft is this much beyond its closest


def first_pass_index(log: RunLog) -> int:
    """The step of the first closest approach: the nearest (horizontal distance to the true
    target) before the distance first grows ``PASS_END_M`` beyond its running minimum (the whole
    run's nearest if it never does)."""
    d = np.linalg.norm(np.asarray(log.uav_ne, float) - np.asarray(log.target_ne, float), axis=1)
    k_min = 0
    for k in range(len(d)):
        if d[k] < d[k_min]:
            k_min = k
        elif d[k] > d[k_min] + PASS_END_M:
            break
    return k_min


def approach_metrics(log: RunLog, dt: float) -> dict[str, float | None]:
    """How the aircraft approached the target, up to the first closest approach (Figure 7's
    "curves away from the target ... and then approaches it"):

    - ``approach_turn_away_s``: time spent turning away from the side the true target is on
      (``u`` of the opposite sign to ``sin(azimuth to target - heading)``; pursuit gives 0);
    - ``approach_swerve_deg``: the largest complete away-and-back manoeuvre: with ``C_k`` the
      heading turned away from the target up to step k (``sum_j dt u_j`` with the sign that
      makes turning away positive), the largest ``min(rise into k, fall after k)`` over steps
      k: a turn away of A deg followed by a turn back toward the target of B deg gives
      ``min(A, B)``; pursuit, flying straight, or turning away without turning back give 0;
    - ``approach_lateral_max_m``: the largest distance of the aircraft from its initial line of
      sight to the target (the line from its first logged position through the target's first
      position; a straight approach gives ~0);
    - ``first_pass_miss_m`` and ``first_pass_time_s``: the distance and time of that approach.
    """
    if not log.state_before:
        return dict.fromkeys(APPROACH_METRICS)
    k1 = first_pass_index(log)
    sb = np.asarray(log.state_before[: k1 + 1], float)
    tgt = np.asarray(log.target_ne[: k1 + 1], float)
    u = np.asarray(log.u[: k1 + 1], float)
    az = np.arctan2(tgt[:, 1] - sb[:, 1], tgt[:, 0] - sb[:, 0])
    side = np.sign(np.sin(az - sb[:, 2]))  # +1: the target is to the right
    away = (np.abs(u) > 1e-9) & (np.sign(u) == -side) & (side != 0)
    c = np.concatenate([[0.0], np.cumsum(-side * u * dt)])  # heading turned away (rad)
    rise = c - np.minimum.accumulate(c)
    fall = c - np.minimum.accumulate(c[::-1])[::-1]
    p = np.asarray(log.uav_ne[: k1 + 1], float)
    o = np.asarray(log.uav_ne[0], float)
    los = np.asarray(log.target_ne[0], float) - o
    los /= max(float(np.linalg.norm(los)), 1e-12)
    rel = p - o
    lateral = np.abs(rel[:, 0] * los[1] - rel[:, 1] * los[0])
    miss = float(np.linalg.norm(p[-1] - tgt[-1]))
    return {
        "approach_turn_away_s": float(np.count_nonzero(away) * dt),
        "approach_swerve_deg": math.degrees(float(np.max(np.minimum(rise, fall)))),
        "approach_lateral_max_m": float(lateral.max()),
        "first_pass_miss_m": miss,
        "first_pass_time_s": float(log.time_s[k1]),
    }


def paired_difference(a: list[float], b: list[float]) -> dict[str, float]:
    """Mean of a - b over seeds with the t-based 95 % interval."""
    from scipy import stats

    d = np.asarray(a, float) - np.asarray(b, float)
    n = len(d)
    mean = float(d.mean())
    if n < 2:
        return {"mean_diff": mean, "ci95": [math.nan, math.nan]}
    half = float(stats.t.ppf(0.975, n - 1) * d.std(ddof=1) / math.sqrt(n))
    return {"mean_diff": mean, "ci95": [mean - half, mean + half]}
