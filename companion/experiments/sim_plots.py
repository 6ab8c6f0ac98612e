"""The figures of Simulations 2-4: Figure 6 (sim2), 7 (sim3), 8-9 (sim4), drawn from the step
logs of a run of ``sim_runner.run_experiment`` (matplotlib only here, imported when drawing), and
the planner's calibration figure (``plot_calibration_figure``, ``calibration_path``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from companion.experiments.sim import ExperimentSpec
from companion.experiments.stats import (
    RunLog,
    calibration_series,
    first_pass_index,
    realised_costs,
)
from companion.pipeline.calibration_plot import plot_calibration
from companion.planning.calibration import CalibrationSeries
from infotrack.plotting import pyplot


def calibration_path(path: Path) -> Path:
    """Where the calibration figure goes beside an experiment's figure: ``sim4.png`` ->
    ``sim4_calibration.png``."""
    return path.with_name(f"{path.stem}_calibration{path.suffix or '.png'}")


def plot_calibration_figure(logs: dict[str, list[RunLog]], path: Path) -> bool:
    """The calibration figure of every controller that predicts its cost (all seeds' plans
    pooled; the time series of the first seed). False (nothing drawn) when none does."""
    rows = []
    for name, runs in logs.items():
        parts = [s for s in map(calibration_series, runs) if s is not None]
        if parts:
            first = calibration_series(runs[0]) or parts[0]
            label = f"{name}: first seed, realised against the prediction"
            rows.append((name, CalibrationSeries.pooled(parts), first, label))
    plot_calibration(path, rows)
    return bool(rows)


def _draw_snapshot(ax: Any, log: RunLog, snap: dict[str, Any]) -> None:
    k = snap["step"]
    p = np.asarray(snap["particles"])
    w = np.asarray(snap["weights"])
    ax.scatter(p[:, 1], p[:, 0], s=2 + 60 * w / max(w.max(), 1e-300), c="tab:blue", alpha=0.5, lw=0)
    path = np.asarray(log.uav_ne[: k + 1])
    if len(path):
        ax.plot(path[:, 1], path[:, 0], "k-", lw=1)
    fp = np.asarray(snap["footprint"])
    if len(fp):
        fpc = np.vstack([fp, fp[:1]])
        ax.plot(fpc[:, 1], fpc[:, 0], "g-", lw=1.2, label="footprint")
    if "planned_path" in snap:
        pp = np.vstack([snap["uav_ne"], snap["planned_path"]])
        ax.plot(pp[:, 1], pp[:, 0], "m--", lw=1.2, label="plan")
    ax.plot(snap["uav_ne"][1], snap["uav_ne"][0], "k^", ms=7)
    ax.plot(snap["target_ne"][1], snap["target_ne"][0], "r*", ms=10, label="target")
    ax.set_title(f"iteration {k}")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")


def _draw_costs(ax: Any, log: RunLog, horizon: int, title: str) -> None:
    realised = realised_costs(np.asarray(log.entropy), horizon)
    t = np.asarray(log.time_s)
    pc = np.asarray(log.predicted_cost)
    pb = np.asarray(log.predicted_bound)
    n = len(realised)
    ax.plot(t[:n], realised, "k-", label="realised")
    ax.plot(t, pc, "b-", label="predicted E[H]")
    ax.fill_between(t, pc - pb, pc + pb, color="b", alpha=0.2, label="3-sigma")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"sum of {horizon} entropies (nat)")
    ax.set_title(title)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)


def plot_experiment(
    spec: ExperimentSpec, result: dict[str, Any], logs: dict[str, list[RunLog]], path: Path
) -> None:
    """Figures 6 (sim2), 7 (sim3), 8-9 (sim4) from the first seed (and all seeds' entropy)."""
    plt = pyplot()
    if spec.name == "sim3":
        fig, (a1, a3, a2) = plt.subplots(1, 3, figsize=(18, 5.5))
        colours = {"long": "tab:blue", "short": "tab:orange"}
        for name, runs in logs.items():
            log = runs[0]
            p = np.asarray(log.uav_ne)
            a1.plot(p[:, 1], p[:, 0], color=colours.get(name), label=f"UAV, {name} horizon")
            for i, r in enumerate(runs):  # every seed's approach, relative to the target
                k1 = first_pass_index(r)
                q = np.asarray(r.uav_ne[: k1 + 1]) - np.asarray(r.target_ne[k1])
                a3.plot(
                    q[:, 1],
                    q[:, 0],
                    color=colours.get(name),
                    lw=0.8,
                    alpha=0.6,
                    label=f"{name} horizon" if i == 0 else None,
                )
                a3.plot(q[-1, 1], q[-1, 0], "o", color=colours.get(name), ms=3)
            h = np.asarray([r.entropy for r in runs])
            t = np.asarray(log.time_s)
            a2.plot(t, h.mean(axis=0), color=colours.get(name), lw=2, label=f"{name} (mean)")
            a2.plot(t, h[0], color=colours.get(name), lw=0.8, ls="--", label=f"{name} (seed 1)")
        tr = np.asarray(logs[spec.controllers[0].name][0].target_ne)
        a1.plot(tr[:, 1], tr[:, 0], "r-", lw=2, label="target")
        a1.plot(tr[0, 1], tr[0, 0], "r*", ms=12)
        a1.set_aspect("equal", adjustable="datalim")
        a1.set_xlabel("east (m)")
        a1.set_ylabel("north (m)")
        a1.legend(fontsize=8)
        a1.set_title(f"Simulation 3: paths (first seed), {spec.measurement} sensor")
        a3.plot(0.0, 0.0, "r*", ms=12, label="target at the closest approach")
        a3.set_aspect("equal", adjustable="datalim")
        a3.set_xlabel("east of target (m)")
        a3.set_ylabel("north of target (m)")
        a3.legend(fontsize=8)
        a3.grid(alpha=0.3)
        ctl = result["controllers"]
        turn = ", ".join(
            f"{n} {ctl[n].get('approach_turn_away_s') or 0.0:.1f} s / "
            f"{ctl[n].get('approach_swerve_deg') or 0.0:.1f} deg"
            for n in logs
            if n in ctl
        )
        a3.set_title(
            f"approaches to the first closest pass (all seeds)\nturning away / swerve: {turn}"
        )
        a2.set_xlabel("time (s)")
        a2.set_ylabel("filtering entropy (nat)")
        a2.grid(alpha=0.3)
        a2.legend(fontsize=8)
        pr = result["paired"]
        a2.set_title(
            f"mean entropy long - short {pr['mean_diff']:.2f} (95% {pr['ci95'][0]:.2f}"
            f"..{pr['ci95'][1]:.2f})"
        )
    else:
        main = spec.controllers[0].name
        log = logs[main][0]
        fig, axes = plt.subplots(2, 3, figsize=(16, 10))
        for ax, snap in zip(axes[0], log.snapshots, strict=False):
            _draw_snapshot(ax, log, snap)
        axes[0][0].legend(fontsize=7)
        _draw_costs(axes[1][0], log, spec.cost_horizon_steps, f"{main}: predicted vs realised")
        ax = axes[1][1]
        plan_snaps = [s for s in log.snapshots if "plan" in s]
        if plan_snaps:
            pl = plan_snaps[0]["plan"]
            idx = np.arange(len(pl["cost_mean"]))
            ax.errorbar(
                idx,
                pl["cost_mean"],
                yerr=pl["cost_bound"],
                fmt="o",
                ms=3,
                label="expected cost +/- 3 sigma",
            )
            ax.set_xlabel("candidate control sequence")
            ax.set_ylabel("cost (nat)")
            ax2 = ax.twinx()
            ax2.plot(idx, pl["p_detect"], "rs", ms=3, label="P(detection)")
            ax2.set_ylabel("probability of detection")
            ax2.set_ylim(-0.05, 1.05)
            ax.set_title(f"candidates at iteration {plan_snaps[0]['step']}")
        else:
            ax.axis("off")
        ax = axes[1][2]
        for name, runs in logs.items():
            h = np.asarray([r.entropy for r in runs])
            ax.plot(runs[0].time_s, h.mean(axis=0), label=f"{name} (mean of seeds)")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("filtering entropy (nat)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        pairs = list((result.get("paired_vs") or {}).values()) or [result["paired"]]
        title = [
            f"{pr['metric']} {pr['a']} - {pr['b']}: {pr['mean_diff']:.2f} "
            f"(95% {pr['ci95'][0]:.2f}..{pr['ci95'][1]:.2f})"
            for pr in pairs
            if pr
        ]
        if title:
            ax.set_title("\n".join(title), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
