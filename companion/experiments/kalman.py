"""`companion experiment ...`: the paper's simulations as reproducible, seeded runs.

One ``add_parser`` registers the ``experiment`` command; each experiment is a small ``_register_*``
function appended to ``EXPERIMENTS`` (``kalman`` = Simulation 1 here; sim2-sim4 join the same list).

Simulation 1 (``kalman``): the 1-D random walk ``x_{k+1} = x_k + w_m``, ``z_k = x_k + w_s``,
``W_m = 3``, ``W_s = 1`` (variances per step), prior ``N(0, 15)``, 100 iterations of predict +
update; the particle filter's entropy (eq. 13 by the chosen estimator) against the Kalman filter's
``H = 0.5 log(2 pi e P)`` (per axis; ``--dim 2`` runs two independent axes). The error is
``H_PF - H_KF`` at every step, the transient included; ``rms`` is its RMS over steps averaged over
trials, ``bias`` its mean. Each trial has its own seed; the truth and observations of a trial are
the same for every particle count (common random numbers), the filter's randomness differs.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.tracking.entropy import DEFAULT_ESTIMATOR, ESTIMATORS, get_estimator
from companion.tracking.filter import ParticleFilter
from companion.tracking.motion import RandomWalk
from companion.tracking.resampling import EssPolicy
from companion.tracking.sensors import LinearGaussian
from infotrack.config import UserError
from infotrack.runlog import output_path, versions, write_output_json

TABLE1_RMS = {"250": 0.0557, "500": 0.0335, "1000": 0.0124}  # the paper's Table 1


# ---------------------------------------------------------------------------------------------
# Simulation 1: particle-filter entropy against the Kalman filter


@dataclass(frozen=True)
class KalmanConfig:
    """Everything that defines a Simulation 1 run (recorded in its summary)."""

    particles: tuple[int, ...] = (250, 500, 1000)
    trials: int = 20
    steps: int = 100
    seed: int = 1
    estimator: str = DEFAULT_ESTIMATOR
    dim: int = 1
    motion_var: float = 3.0
    sensor_var: float = 1.0
    prior_var: float = 15.0
    resample_ess: float = 0.5

    def check(self) -> None:
        """Raise UserError (one line naming the flag) for an invalid setting."""
        if not self.particles or min(self.particles) < 2:
            raise UserError(f"--particles: each count must be >= 2, got {list(self.particles)}")
        for flag, value in (("--trials", self.trials), ("--steps", self.steps)):
            if value < 1:
                raise UserError(f"{flag}: must be >= 1, got {value}")
        if self.dim not in (1, 2):
            raise UserError(f"--dim: must be 1 or 2, got {self.dim}")
        if self.estimator not in ESTIMATORS:
            known = ", ".join(ESTIMATORS)
            raise UserError(f"--estimator: unknown {self.estimator!r} (known: {known})")
        for flag, value in (
            ("--motion-var", self.motion_var),
            ("--sensor-var", self.sensor_var),
            ("--prior-var", self.prior_var),
        ):
            if not (value > 0.0 and math.isfinite(value)):
                raise UserError(f"{flag}: must be a finite number > 0, got {value}")


def kf_entropies(cfg: KalmanConfig) -> np.ndarray:
    """Kalman-filter posterior entropy (nats) after each of ``cfg.steps`` predict + update steps."""
    p = cfg.prior_var
    out = np.empty(cfg.steps)
    for k in range(cfg.steps):
        p_pred = p + cfg.motion_var
        p = p_pred * cfg.sensor_var / (p_pred + cfg.sensor_var)
        out[k] = cfg.dim * 0.5 * math.log(2.0 * math.pi * math.e * p)
    return out


def kf_steady_entropy(cfg: KalmanConfig) -> float:
    """Steady-state KF entropy: P solves ``P^2 + W_m P - W_m W_s = 0`` (1.30 nats per axis)."""
    wm, ws = cfg.motion_var, cfg.sensor_var
    p = 0.5 * (-wm + math.sqrt(wm * wm + 4.0 * wm * ws))
    return cfg.dim * 0.5 * math.log(2.0 * math.pi * math.e * p)


def kf_random_walk(
    z: np.ndarray, m0: np.ndarray, p0: float, q: float, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """The exact filter of ``x_k = x_{k-1} + N(0, q I)``, ``z_k = x_k + N(0, r I)`` from the prior
    ``N(m0, p0 I)``: posterior means ``(T, d)`` and per-axis variances ``(T,)`` after each of the
    ``T`` rows of ``z`` (the reference a particle filter of this model is measured against)."""
    zs = np.asarray(z, float)
    m = np.asarray(m0, float).copy()
    p = float(p0)
    means, variances = np.empty_like(zs), np.empty(len(zs))
    for k, zk in enumerate(zs):
        p_pred = p + q
        gain = p_pred / (p_pred + r)
        m = m + gain * (zk - m)
        p = (1.0 - gain) * p_pred
        means[k], variances[k] = m, p
    return means, variances


def kalman_trial(cfg: KalmanConfig, n: int, trial: int) -> tuple[np.ndarray, float]:
    """PF entropies ``(steps,)`` of one trial with ``n`` particles, and the mean ms per estimate."""
    truth_rng = np.random.default_rng([cfg.seed, trial, 0])
    rng = np.random.default_rng([cfg.seed, trial, n])
    d = cfg.dim
    motion = RandomWalk(cfg.motion_var, step_s=1.0, dim=d)
    sensor = LinearGaussian(cfg.sensor_var, dim=d)
    estimator = get_estimator(cfg.estimator)
    sd_prior = math.sqrt(cfg.prior_var)
    x = sd_prior * truth_rng.standard_normal(d)
    pf = ParticleFilter.from_prior(
        motion,
        sd_prior * rng.standard_normal((n, d)),
        rng,
        EssPolicy(cfg.resample_ess),
        reference_arithmetic=True,  # seeded runs bit for bit as published
    )
    h = np.empty(cfg.steps)
    spent = 0.0
    for k in range(cfg.steps):
        x = x + math.sqrt(cfg.motion_var) * truth_rng.standard_normal(d)
        z = x + math.sqrt(cfg.sensor_var) * truth_rng.standard_normal(d)
        pf.predict(1.0)
        pf.update(sensor, z)
        t0 = time.perf_counter()
        h[k] = pf.entropy(estimator)
        spent += time.perf_counter() - t0
    return h, 1e3 * spent / cfg.steps


def run_kalman(
    cfg: KalmanConfig, on_trial: Callable[[int, int, np.ndarray], None] | None = None
) -> dict[str, Any]:
    """The experiment's JSON result (see the module docstring); ``on_trial(n, trial, h_pf)`` is
    called after each trial (for step logs)."""
    cfg.check()
    h_kf = kf_entropies(cfg)
    rms, bias, ms, curves = {}, {}, {}, {}
    for n in cfg.particles:
        trial_rms, trial_bias, trial_ms, hs = [], [], [], []
        for t in range(cfg.trials):
            h, per = kalman_trial(cfg, n, t)
            err = h - h_kf
            trial_rms.append(math.sqrt(float(np.mean(err * err))))
            trial_bias.append(float(np.mean(err)))
            trial_ms.append(per)
            hs.append(h)
            if on_trial is not None:
                on_trial(n, t, h)
        rms[str(n)] = float(np.mean(trial_rms))
        bias[str(n)] = float(np.mean(trial_bias))
        ms[str(n)] = float(np.mean(trial_ms))
        curves[str(n)] = np.asarray(hs)
    result = {
        "estimator": cfg.estimator,
        "dim": cfg.dim,
        "trials": cfg.trials,
        "steps": cfg.steps,
        "kf_steady_entropy": kf_steady_entropy(cfg),
        "rms": rms,
        "bias": bias,
        "ms_per_estimate": ms,
    }
    return {"result": result, "h_kf": h_kf, "h_pf": curves}


def plot_kalman(run: dict[str, Any], path: Path) -> None:
    """PF entropy (every trial faint, mean bold) and KF entropy over time, one panel per N."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res, h_kf = run["result"], run["h_kf"]
    keys = list(run["h_pf"])
    fig, axes = plt.subplots(
        1, len(keys), figsize=(4.2 * len(keys), 3.6), sharey=True, squeeze=False
    )
    steps = np.arange(1, len(h_kf) + 1)
    for ax, key in zip(axes[0], keys, strict=True):
        hs = run["h_pf"][key]
        for h in hs:
            ax.plot(steps, h, color="tab:blue", alpha=0.15, lw=0.7)
        ax.plot(steps, hs.mean(axis=0), color="tab:blue", lw=1.6, label="PF (mean of trials)")
        ax.plot(steps, h_kf, color="k", ls="--", lw=1.2, label="Kalman filter")
        ax.set_title(f"N = {key}: RMS {res['rms'][key]:.4f} nat")
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("entropy (nat)")
    axes[0][0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"Simulation 1, estimator {res['estimator']}, dim {res['dim']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def kalman_outputs(
    cfg: KalmanConfig,
    out_dir: Path | None = None,
    json_path: Path | None = None,
    plot_path: Path | None = None,
) -> dict[str, Any]:
    """Run Simulation 1 and write what was asked: ``out_dir`` gets summary.json (seed, config,
    versions, result), steps.jsonl (flushed per trial), kalman.json and kalman.png."""
    log = None
    if out_dir is not None:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
            log = (out_dir / "steps.jsonl").open("w")
        except OSError as exc:
            raise UserError(f"--out {out_dir}: cannot write: {exc.strerror}") from None
    h_kf = kf_entropies(cfg) if log else None

    def on_trial(n: int, trial: int, h: np.ndarray) -> None:
        if log is None or h_kf is None:
            return
        for k, (hp, hk) in enumerate(zip(h, h_kf, strict=True)):
            rec = {"particles": n, "trial": trial, "step": k + 1, "h_pf": hp, "h_kf": hk}
            log.write(json.dumps(rec) + "\n")
        log.flush()

    try:
        run = run_kalman(cfg, on_trial)
    finally:
        if log is not None:
            log.close()
    result = run["result"]
    if json_path is not None:
        write_output_json(json_path, result, "--json")
    if plot_path is not None:
        plot_kalman(run, output_path(plot_path, "--plot"))
    if out_dir is not None:
        write_output_json(out_dir / "kalman.json", result, "--out")
        plot_kalman(run, out_dir / "kalman.png")
        summary = {
            "experiment": "kalman",
            "seed": cfg.seed,
            "config": asdict(cfg),
            "versions": versions(),
            "table1_rms": TABLE1_RMS,
            "result": result,
        }
        write_output_json(out_dir / "summary.json", summary, "--out")
    return result


def _run_kalman_cli(args: argparse.Namespace) -> int:
    cfg = KalmanConfig(
        particles=tuple(args.particles),
        trials=args.trials,
        steps=args.steps,
        seed=args.seed,
        estimator=args.estimator,
        dim=args.dim,
        motion_var=args.motion_var,
        sensor_var=args.sensor_var,
        prior_var=args.prior_var,
    )
    cfg.check()
    result = kalman_outputs(cfg, args.out, args.json, args.plot)
    print(json.dumps(result, indent=2))
    return 0


def register(sub: Any) -> None:
    d = KalmanConfig()
    p = sub.add_parser(
        "kalman",
        help="Simulation 1: PF entropy against the Kalman filter (the paper's Table 1)",
        description="Simulation 1 of the paper: 1-D (or 2-D) random walk with a linear Gaussian "
        "sensor; particle-filter entropy (eq. 13) against the Kalman filter's. Prints the JSON.",
    )
    p.add_argument(
        "--particles",
        type=int,
        nargs="+",
        default=list(d.particles),
        metavar="N",
        help="particle counts, one set of trials each (default 250 500 1000)",
    )
    p.add_argument("--trials", type=int, default=d.trials, help="independent seeds per N")
    p.add_argument("--steps", type=int, default=d.steps, help="filter iterations per trial")
    p.add_argument("--seed", type=int, default=d.seed, help="base seed")
    p.add_argument(
        "--estimator",
        default=d.estimator,
        help=f"entropy estimator: {', '.join(ESTIMATORS)} (default {DEFAULT_ESTIMATOR})",
    )
    p.add_argument("--dim", type=int, default=d.dim, help="1 or 2 (independent axes)")
    p.add_argument("--motion-var", type=float, default=d.motion_var, help="W_m per step")
    p.add_argument("--sensor-var", type=float, default=d.sensor_var, help="W_s")
    p.add_argument("--prior-var", type=float, default=d.prior_var, help="prior variance")
    p.add_argument("--json", type=Path, help="write the result JSON here")
    p.add_argument("--plot", type=Path, help="write the PF/KF entropy plot (PNG) here")
    p.add_argument("--out", type=Path, help="run directory: summary.json, steps.jsonl, plot")
    p.set_defaults(func=_run_kalman_cli)
