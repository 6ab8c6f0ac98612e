"""The campaign's figure: a metric against the planning horizon, per cell, with its 95 %
interval (and the paired difference from the reference controller, when there is one)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from infotrack.plotting import pyplot


def plot_cost_vs_horizon(
    rows: Sequence[dict[str, Any]],
    metric: str,
    path: Path,
    title: str = "",
    reference: str | None = None,
) -> None:
    """``metric`` (mean, 95 % interval) against the planning horizon T, one line per scenario /
    controller / particles; a controller without a horizon is a dashed level with its band. With
    paired differences in ``rows``, a second panel: cell - ``reference``, seed by seed."""

    plt = pyplot()
    paired = bool(rows) and "diff_n" in rows[0]
    fig, axes = plt.subplots(1, 2 if paired else 1, figsize=(13 if paired else 7, 4.5))
    axes = np.atleast_1d(axes)
    _draw_vs_horizon(axes[0], rows, f"{metric}_mean", f"{metric}_ci95_lo", f"{metric}_ci95_hi")
    axes[0].set_ylabel(f"{metric} (mean, 95 % interval)")
    axes[0].set_title(title, fontsize=10)
    if paired:
        others = [r for r in rows if r["diff_n"]]
        _draw_vs_horizon(axes[1], others, "diff_mean", "diff_ci95_lo", "diff_ci95_hi")
        axes[1].axhline(0.0, color="k", lw=0.8)
        axes[1].set_ylabel(f"{metric} - {reference} (paired by seed, 95 % interval)")
        axes[1].set_title(f"difference from {reference}, seed by seed", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _draw_vs_horizon(
    ax: Any, rows: Sequence[dict[str, Any]], mean_key: str, lo_key: str, hi_key: str
) -> None:
    horizons = sorted({r["horizon_steps"] for r in rows if r["horizon_steps"] is not None})
    series: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        series.setdefault((r["scenario"], r["controller"], r["particles"]), []).append(r)
    many_particles = len({r["particles"] for r in rows}) > 1
    many_scenarios = len({r["scenario"] for r in rows}) > 1
    for (scen, ctrl, n), rs in series.items():
        label = (
            ctrl + (f", N={n}" if many_particles else "") + (f", {scen}" if many_scenarios else "")
        )
        y = np.array([r[mean_key] for r in rs], float)
        lo = np.array([r[lo_key] for r in rs], float)
        hi = np.array([r[hi_key] for r in rs], float)
        if rs[0]["horizon_steps"] is None:
            xs = [min(horizons, default=0) - 0.3, max(horizons, default=1) + 0.3]
            line = ax.plot(xs, [y[0], y[0]], "--", lw=1.2, label=f"{label} (no horizon)")[0]
            if math.isfinite(lo[0]):
                ax.fill_between(xs, lo[0], hi[0], color=line.get_color(), alpha=0.15)
            continue
        order = np.argsort([r["horizon_steps"] for r in rs])
        x = np.array([rs[i]["horizon_steps"] for i in order], float)
        y, lo, hi = y[order], lo[order], hi[order]
        err = np.vstack([y - lo, hi - y])
        ax.errorbar(
            x, y, yerr=np.where(np.isfinite(err), err, 0.0), fmt="o-", capsize=3, label=label
        )
    ax.set_xlabel("planning horizon T (control steps)")
    if horizons:
        ax.set_xticks(horizons)
    ax.grid(alpha=0.3)
    if series:
        ax.legend(fontsize=8)
