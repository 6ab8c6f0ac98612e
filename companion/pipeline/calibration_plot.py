"""The planner's calibration: the live run's plan records as a ``CalibrationSeries``
(``live_series``; ``live_calibration``, the block of summary.json, and
``plot_live_calibration``, its calibration.png) and the calibration figure (``plot_calibration``)
that ``companion run`` and ``companion experiment sim2|sim3|sim4`` draw.

One row of three panels per controller: predicted against realised cost over every plan (the
identity line is perfect prediction); the histogram of each realised cost's rank among its plan's
sampled costs (flat when the samples are draws of the realised cost's distribution, the dashed
level); the realised cost over time with the chosen candidate's 5-95 % band of sampled costs and
the paper's 3-sigma bound of the mean (``cost_mean +/- cost_bound``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from companion.pipeline.plots import realised_cost
from companion.planning.calibration import CalibrationSeries, realised_ranks, sample_band
from infotrack.plotting import pyplot


def live_series(
    track: list[dict], plans: list[dict], dt_s: float, horizon_steps: int
) -> CalibrationSeries | None:
    """The plans of a live run that carry the chosen candidate's sampled costs (``best_costs``
    of ``Plan.summary``) with their realised costs: ``pipeline.plots.realised_cost``, the
    definition of costs.png (the frame entropies at t0 + dt, ..., t0 + T dt, the last frame
    before each; NaN where the run ended first). None when no plan predicted a cost (the
    proportional controller). Plans whose sample count differs from the first's are left out,
    and so are plans a deadline cut short of the horizon (their costs cover fewer steps)."""
    rows = [
        p
        for p in plans
        if p.get("cost_mean") is not None
        and p.get("best_costs")
        and not p.get("evaluated", {}).get("horizon_steps_skipped")
    ]
    if not rows:
        return None
    s = len(rows[0]["best_costs"])
    rows = [p for p in rows if len(p["best_costs"]) == s]
    t = np.array([r["t"] for r in track], float)
    h = np.array([np.nan if r["h"] is None else r["h"] for r in track], float)
    plan_t = np.array([p["time_s"] for p in rows], float)
    real = np.array(
        [realised_cost(t, h, t0, dt_s, horizon_steps) if len(t) else np.nan for t0 in plan_t]
    )
    return CalibrationSeries(
        plan_t,
        np.array([p["cost_mean"][p["best"]] for p in rows], float),
        np.array([p["cost_bound"][p["best"]] for p in rows], float),
        np.array([p["best_costs"] for p in rows], float),
        real,
    )


def live_calibration(track: list[dict], plans: list[dict], planner: dict) -> dict | None:
    """summary.json's ``calibration`` block of a live run (``[planner]`` gives dt and T); None
    when no plan predicted a cost."""
    series = live_series(track, plans, planner["dt_s"], planner["horizon_steps"])
    return series.calibration() if series is not None else None


def plot_live_calibration(out: Path, track: list[dict], plans: list[dict], planner: dict) -> None:
    """``out/calibration.png`` of a live run (nothing when no plan predicted a cost)."""
    series = live_series(track, plans, planner["dt_s"], planner["horizon_steps"])
    if series is not None:
        name = str(planner.get("controller", "rhc"))
        plot_calibration(
            out / "calibration.png", [(name, series, series, f"{name}: realised and predicted")]
        )


def _scatter(ax: Any, name: str, pooled: CalibrationSeries, cal: dict[str, Any]) -> None:
    ok = np.isfinite(pooled.realised)
    x, y = pooled.predicted[ok], pooled.realised[ok]
    ax.scatter(x, y, s=6, alpha=0.5, lw=0)
    if len(x):
        lo, hi = float(min(x.min(), y.min())), float(max(x.max(), y.max()))
        ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="identity")
        ax.legend(fontsize=7, loc="upper left")
    ax.set_xlabel("predicted cost (nat)")
    ax.set_ylabel("realised cost (nat)")
    if cal["n_plans"]:
        ax.set_title(
            f"{name}: bias {cal['bias_nat']:+.2f} nat, 90 % coverage {cal['coverage_90']:.2f}"
            f" ({cal['n_plans']} plans)",
            fontsize=9,
        )
    else:
        ax.set_title(f"{name}: no plan realised", fontsize=9)
    ax.grid(alpha=0.3)


def _ranks(ax: Any, pooled: CalibrationSeries) -> None:
    ok = np.isfinite(pooled.realised)
    s = pooled.sampled.shape[1]
    ranks = realised_ranks(pooled.sampled[ok], pooled.realised[ok])
    counts = np.bincount(ranks, minlength=s + 1)
    ax.bar(np.arange(s + 1), counts, width=0.9, color="tab:blue", alpha=0.7)
    if ok.any():
        ax.axhline(ok.sum() / (s + 1), color="k", ls="--", lw=1, label="calibrated (flat)")
        ax.legend(fontsize=7)
    ax.set_xlabel(f"rank of the realised cost among the {s} sampled costs")
    ax.set_ylabel("plans")
    ax.set_title("rank histogram", fontsize=9)


def _series(ax: Any, series: CalibrationSeries, label: str) -> None:
    t = series.time_s - (series.time_s[0] if len(series.time_s) else 0.0)
    band = sample_band(series.sampled)
    pred, bound = series.predicted, series.bound
    ax.fill_between(t, band[:, 0], band[:, 1], color="tab:orange", alpha=0.3, label="5-95 % band")
    ax.fill_between(
        t, pred - bound, pred + bound, color="tab:blue", alpha=0.3, label="mean +/- 3-sigma bound"
    )
    ax.plot(t, pred, "b-", lw=1, label="predicted (mean)")
    ax.plot(t, series.realised, "k-", lw=1.2, label="realised")
    ax.set_xlabel("time of the plan (s)")
    ax.set_ylabel("horizon cost (nat)")
    ax.set_title(label, fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)


def plot_calibration(
    path: Path, rows: list[tuple[str, CalibrationSeries, CalibrationSeries, str]]
) -> None:
    """The figure at ``path``: one row per (name, pooled plans, one run's plans for the time
    series, its caption)."""
    if not rows:
        return
    plt = pyplot()
    fig, axes = plt.subplots(len(rows), 3, figsize=(17, 4.6 * len(rows)), squeeze=False)
    for (name, pooled, series, label), ax in zip(rows, axes, strict=True):
        _scatter(ax[0], name, pooled, pooled.calibration())
        _ranks(ax[1], pooled)
        _series(ax[2], series, label)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
