"""Plots of a run: the track (Figure 8) and predicted vs realised cost (Figure 9)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from companion.pipeline.config import CompanionConfig
from companion.tracking.particles import ParticleSet


def realised_cost(
    times: np.ndarray, entropy: np.ndarray, t0: float, dt: float, steps: int
) -> float:
    """Sum of the filtering entropy at t0 + dt, ..., t0 + steps dt (the last frame before each)."""
    total = 0.0
    for i in range(1, steps + 1):
        j = int(np.searchsorted(times, t0 + i * dt, side="right")) - 1
        if j < 0 or j >= len(times) or times[-1] < t0 + i * dt - dt:
            return float("nan")
        total += entropy[j]
    return total


def plot_live_run(
    out: Path, cfg: CompanionConfig, track: list[dict], plans: list[dict], particles: ParticleSet
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not track:
        return
    t = np.array([s["t"] for s in track])
    uav = np.array([s["uav"] for s in track])
    est = np.array([s["est"] for s in track])
    h = np.array([np.nan if s["h"] is None else s["h"] for s in track], float)
    det = np.array([s["det"] for s in track])

    fig, ax = plt.subplots(figsize=(7, 7))
    for road in cfg.roads.roads:
        pts = np.vstack([road.points, road.points[:1]]) if road.closed else road.points
        ax.plot(pts[:, 1], pts[:, 0], color="0.6", lw=3, zorder=0)
    w = particles.weights()
    ax.scatter(
        particles.positions[:, 1],
        particles.positions[:, 0],
        s=3,
        c=w,
        cmap="viridis",
        label="particles (end)",
    )
    ax.plot(uav[:, 1], uav[:, 0], "b-", lw=1, label="UAV")
    ax.plot(est[:, 1], est[:, 0], "r-", lw=1, label="estimate")
    ax.plot(est[det, 1], est[det, 0], "r.", ms=3, label="detections")
    if plans and plans[-1].get("planned_path_ne"):
        pp = np.asarray(plans[-1]["planned_path_ne"])
        ax.plot(pp[:, 1], pp[:, 0], "b--", lw=2, label="planned path (last)")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Track (cf. Figure 8)")
    fig.tight_layout()
    fig.savefig(out / "track.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    dt = cfg.planner["dt_s"]
    steps = cfg.planner["horizon_steps"]
    rows = [p for p in plans if p.get("cost_mean") is not None]
    if rows:
        pt = np.array([p["time_s"] for p in rows])
        pred = np.array([p["cost_mean"][p["best"]] for p in rows])
        bound = np.array([p["cost_bound"][p["best"]] for p in rows])
        real = np.array([realised_cost(t, h, p["time_s"], dt, steps) for p in rows])
        ax.plot(pt - t[0], pred, "b-", label="predicted E[H] over horizon")
        ax.fill_between(
            pt - t[0], pred - bound, pred + bound, color="b", alpha=0.2, label="3-sigma bound"
        )
        ax.plot(pt - t[0], real, "k-", label="realised")
    ax.plot(t - t[0], h, color="0.5", lw=0.8, label="filtering entropy (per frame)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("cost / entropy (nat)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Predicted vs realised cost (cf. Figure 9)")
    fig.tight_layout()
    fig.savefig(out / "costs.png", dpi=110)
    plt.close(fig)
