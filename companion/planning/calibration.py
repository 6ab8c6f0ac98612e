"""Is the planner's predicted cost calibrated? Its predictions set against what was realised.

Each plan predicts the cost of the candidate it chose: the mean of ``N_s`` sampled horizon costs
``J^s`` (eq. 10), and the samples themselves are the planner's predictive distribution of that
cost. After the plan the filter realises one cost: the sum of its entropies over the same ``T``
steps. Over many plans:

- ``bias_nat``: mean of predicted - realised (positive: the planner expects more entropy than it
  gets); ``mean_abs_error_nat``: mean of ``|predicted - realised|``;
- ``coverage_90``: the share of plans whose realised cost lies between the 5 % and 95 % quantiles
  (``numpy.quantile``, linear) of that plan's own sampled costs, bounds included; when the
  samples are draws of the realised cost's distribution it tends to 0.9 as S grows (about 0.81
  with S = 20: the linear quantiles of few draws lie inside the distribution's own);
- ``rank_histogram``: how many of the plans' realised costs have each rank 0..S among their S
  sampled costs (the rank is the number of samples strictly below the realised cost): flat when
  calibrated, U-shaped when the sampled spread is too narrow, piled at S when the predictions are
  too low, at 0 when too high;
- ``zero_spread_share``: the share of plans whose S sampled costs are all equal (a band of zero
  width, which covers only an exact hit): the fast planner's samples that see nothing are one
  column, so while nothing can be seen its predictive spread is nil.

``CalibrationSeries`` holds one run's (or many runs' pooled) plan records. Pure numpy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

BAND = (0.05, 0.95)  # the central 90 % of the sampled costs


def _arrays(
    predicted: Any, sampled: Any, realised: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.asarray(predicted, float).reshape(-1)
    r = np.asarray(realised, float).reshape(-1)
    s = np.asarray(sampled, float)
    if len(p) == 0 and s.size == 0:
        s = s.reshape(0, max(s.shape[-1] if s.ndim == 2 else 0, 0))
    if s.ndim != 2 or s.shape[0] != len(p) or len(r) != len(p):
        raise ValueError(
            f"predicted (P,), sampled (P, S) and realised (P,) disagree: {p.shape}, {s.shape}, "
            f"{r.shape}"
        )
    if len(p) and s.shape[1] < 1:
        raise ValueError("sampled needs at least one sampled cost per plan")
    return p, s, r


def realised_ranks(sampled: np.ndarray, realised: np.ndarray) -> np.ndarray:
    """Each realised cost's rank among its plan's sampled costs (P,): the number of samples
    strictly below it, 0..S."""
    s = np.asarray(sampled, float)
    r = np.asarray(realised, float).reshape(-1, 1)
    return np.count_nonzero(s < r, axis=1)


def sample_band(sampled: np.ndarray, band: tuple[float, float] = BAND) -> np.ndarray:
    """The ``band`` quantiles (linear) of each plan's sampled costs: (P, 2) lower, upper."""
    s = np.asarray(sampled, float)
    if s.shape[0] == 0:
        return np.zeros((0, 2))
    return np.quantile(s, band, axis=1).T


def calibration(predicted: Any, sampled: Any, realised: Any) -> dict[str, Any]:
    """Calibration of ``predicted`` (P,) costs (each plan's chosen candidate's mean), with the
    ``sampled`` (P, S) costs behind them, against the ``realised`` (P,) costs. Plans whose
    realised cost (or prediction, or any sample) is not finite are skipped (not realised: the
    run ended inside the horizon). With no plan left every statistic is None."""
    p, s, r = _arrays(predicted, sampled, realised)
    ok = np.isfinite(p) & np.isfinite(r) & np.all(np.isfinite(s), axis=1)
    p, s, r = p[ok], s[ok], r[ok]
    n = len(p)
    if n == 0:
        return {
            "n_plans": 0,
            "n_samples": None,
            "bias_nat": None,
            "mean_abs_error_nat": None,
            "coverage_90": None,
            "rank_histogram": None,
            "zero_spread_share": None,
        }
    band = sample_band(s)
    inside = (band[:, 0] <= r) & (r <= band[:, 1])
    ranks = realised_ranks(s, r)
    return {
        "n_plans": n,
        "n_samples": int(s.shape[1]),
        "bias_nat": float(np.mean(p - r)),
        "mean_abs_error_nat": float(np.mean(np.abs(p - r))),
        "coverage_90": float(np.mean(inside)),
        "rank_histogram": np.bincount(ranks, minlength=s.shape[1] + 1).tolist(),
        "zero_spread_share": float(np.mean(np.ptp(s, axis=1) == 0.0)),
    }


@dataclass(frozen=True)
class CalibrationSeries:
    """Plan records: time of each plan, its predicted cost and 3-sigma bound of the mean
    (``cost_mean`` and ``cost_bound`` of the chosen candidate), the chosen candidate's sampled
    costs (P, S) and the realised cost (NaN where not realised)."""

    time_s: np.ndarray
    predicted: np.ndarray
    bound: np.ndarray
    sampled: np.ndarray
    realised: np.ndarray

    def __post_init__(self) -> None:
        _arrays(self.predicted, self.sampled, self.realised)
        if not len(self.time_s) == len(self.bound) == len(self.predicted):
            raise ValueError("time_s, bound and predicted must have one entry per plan")

    @classmethod
    def pooled(cls, parts: list[CalibrationSeries]) -> CalibrationSeries:
        """Several runs' records as one (their sampled costs must have the same S)."""
        if not parts:
            raise ValueError("nothing to pool")
        return cls(
            *(
                np.concatenate([getattr(x, f) for x in parts])
                for f in ("time_s", "predicted", "bound", "sampled", "realised")
            )
        )

    def calibration(self) -> dict[str, Any]:
        return calibration(self.predicted, self.sampled, self.realised)
