"""The planner's step entropies, batched, against the default estimator (issue 17).

Cloud kinds: the three planner clouds (``spread``: a search cloud, a uniform 300 m x 200 m prior
thinned by "looked, saw nothing"; ``tight``: a tracked target after a few detections; ``road``: a
road vehicle's prior along three segments of the paper-sim4 road, one crossing searched), made by
the real filter, and ``benchmarks/planner.py``'s two clouds (``planner-spread``,
``planner-tight``: uniform weights, its aircraft and road motion). Every horizon step of one
standard plan (25 candidates, T = 6, N_s = 20, the fast mode's columns: ``planner_steps``) is
scored three ways, each sampled column against ``GridQuadrature()`` (the default ``quadrature``
estimator, called per column with the likelihood function, as the filter calls it):

- ``column``: ``planning.column_entropy.column_entropies`` (this issue's estimator);
- ``boers``: ``planning.column_entropy.boers_columns`` (batched Boers at the particles);
- ``pl``: ``planning.pl_entropy.entropy_columns`` (the paper's piecewise-linear, today's).

JSON: ``{"<kind>": {"<estimator>": {"n", "mean_diff", "rms_diff", "max_abs_diff", "ms_per_plan",
"ms_per_step"}, "columns_per_step", "reference_columns": {"grid", "cubature"},
"reference_ms_per_column", "vs_converged": {"column", "reference"}}}``: differences in nats
(estimator minus reference) on ``--reference-columns`` random columns per step, times for all of
a plan's columns (the fastest of ``--repeats``; ``ms_per_step`` its sixth); ``vs_converged``
compares the estimator and the reference on ``--converged-columns`` grid columns with the
reference's own integral converged (``converged_column``).

    .venv/bin/python benchmarks/planner_entropy.py --json out/bench/planner_entropy.json

The cloud builders are shared with ``tests/planning/test_column_entropy.py``.
"""

from __future__ import annotations

import os
import sys

# benchmarks/ holds scripts named like packages (camera.py): keep it off the import path
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # as the companion CLI does

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from camera.geometry import CameraModel, Pose  # noqa: E402
from companion.planning import column_kernels  # noqa: E402
from companion.planning.candidates import candidate_controls, poses_of  # noqa: E402
from companion.planning.column_entropy import (  # noqa: E402
    boers_columns,
    column_entropies,
    reference_rule,
)
from companion.planning.column_likelihood import CameraColumns  # noqa: E402
from companion.planning.mixture import log_mixture  # noqa: E402
from companion.planning.pl_entropy import entropy_columns, triangulate  # noqa: E402
from companion.planning.platform import CoordinatedTurn, PlatformState  # noqa: E402
from companion.tracking.camera_sensor import N_UNIFORMS, CameraSensor  # noqa: E402
from companion.tracking.entropy import GridQuadrature  # noqa: E402
from companion.tracking.filter import ParticleFilter  # noqa: E402
from companion.tracking.motion import (  # noqa: E402
    ComponentsMemo,
    RandomWalk,
    RoadMotion,
    isotropic_mixture_log_density_grid,
)
from companion.tracking.particles import ParticleSet, normalize_log_weights  # noqa: E402
from companion.tracking.prior import uniform_prior  # noqa: E402
from infotrack.roads import Road, RoadNetwork  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402

KINDS = ("spread", "tight", "road")
DT = 1.0
ALT = 150.0
SPEED = 20.0
# paper-sim4 (configs/scenarios/paper-sim4.toml): camera, eq. (18) sensor, eq. (16) road motion
SENSOR = CameraSensor(CameraModel(640, 480, hfov_rad=math.radians(24.0)), 0.1, math.radians(2.5))
ROAD_POINTS = [[-1500.0, -1600.0], [-600.0, -500.0], [-150.0, -120.0], [100.0, 150.0],
               [350.0, 600.0], [900.0, 800.0], [1600.0, 1100.0]]  # fmt: skip
ROADS = RoadNetwork([Road(np.array(ROAD_POINTS), direction="forward", width_m=7.0)], 10.0)
Q_M2_PER_S = 5.0
# benchmarks/planner.py's two clouds (its aircraft, its one-road motion), for its plan's budget
PLANNER_KINDS = ("planner-spread", "planner-tight")
PLANNER_STATE = PlatformState(-250.0, -200.0, math.radians(45.0), SPEED, ALT)
PLANNER_ROAD = RoadNetwork(
    [Road(np.array([[-600.0, -500.0], [-150.0, -120.0], [100.0, 150.0]]), direction="forward")]
)


@dataclass
class Cloud:
    """A planner input: particles, log-weights, the aircraft, the motion model."""

    kind: str
    positions: np.ndarray
    log_weights: np.ndarray
    state: PlatformState
    motion: Any


def _pose(north: float, east: float, yaw: float) -> Pose:
    return Pose(np.array([north, east, -ALT]), 0.0, 0.0, yaw)


def _fly(pf: ParticleFilter, start: np.ndarray, yaw: float, steps: int, truth=None, rng=None):
    """``steps`` filter steps with the aircraft flying straight from ``start``; "saw nothing"
    unless ``truth`` (a fixed ground point) is in the footprint (then a detection of it)."""
    pos = np.asarray(start, float)
    for _ in range(steps):
        pos = pos + SPEED * DT * np.array([math.cos(yaw), math.sin(yaw)])
        sensor = SENSOR.at(_pose(pos[0], pos[1], yaw))
        pf.predict(DT)
        z = None
        if truth is not None:
            pred = sensor.predict(truth[None, :])
            if pred.inside[0]:
                z = pred.bearing[0] + SENSOR.sigma * rng.standard_normal(2)
        pf.update(sensor, z)
    return pos


def build_cloud(kind: str, n: int = 500, seed: int = 0) -> Cloud:
    """The planner cloud ``kind`` (``KINDS``) of ``n`` particles, made by the real filter."""
    if kind in PLANNER_KINDS:  # as benchmarks/planner.py's clouds(): uniform weights
        rng = np.random.default_rng(42)
        spread = rng.uniform([-300.0, -220.0], [0.0, -20.0], (n, 2))
        ahead = np.array([PLANNER_STATE.north_m, PLANNER_STATE.east_m]) + 60.0 / math.sqrt(2.0)
        tight = ahead + rng.normal(0.0, [6.0, 3.0], (n, 2))
        pts = spread if kind == "planner-spread" else tight
        motion = RoadMotion(PLANNER_ROAD, 15.0, Q_M2_PER_S)
        return Cloud(kind, pts, np.zeros(n), PLANNER_STATE, motion)
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    if kind == "spread":  # Simulation 2's search: a 300 m x 200 m box, one pass over it
        motion = RandomWalk(var_per_s=Q_M2_PER_S)
        pf = ParticleFilter.from_prior(
            motion, uniform_prior(np.zeros(2), np.array([150.0, 100.0]), n, rng), rng
        )
        pos = _fly(pf, np.array([-200.0, -30.0]), 0.0, 12)
        state = PlatformState(pos[0], pos[1], math.radians(60.0), SPEED, ALT)
    elif kind == "tight":  # a tracked target, a few detections
        motion = RandomWalk(var_per_s=Q_M2_PER_S)
        truth = np.array([60.0, 20.0])
        pf = ParticleFilter.from_prior(motion, truth + rng.normal(0.0, 15.0, (n, 2)), rng)
        pos = _fly(pf, np.array([-20.0, 20.0]), 0.0, 5, truth, rng)
        state = PlatformState(pos[0] - 40.0, pos[1] - 30.0, math.radians(30.0), SPEED, ALT)
    elif kind == "road":  # a road vehicle's prior on three segments, one crossing searched
        motion = RoadMotion(ROADS, 15.0, Q_M2_PER_S)
        prior = uniform_prior(np.array([-100.0, -60.0]), np.array([250.0, 250.0]), n, rng, ROADS)
        pf = ParticleFilter.from_prior(motion, prior, rng)
        _fly(pf, np.array([-250.0, -330.0]), math.radians(90.0), 8)
        state = PlatformState(-120.0, -200.0, math.radians(60.0), SPEED, ALT)
    else:
        raise ValueError(f"unknown cloud kind {kind!r} (known: {', '.join(KINDS + PLANNER_KINDS)})")
    ps = pf.particles
    return Cloud(kind, ps.positions.copy(), ps.log_weights.copy(), state, motion)


@dataclass
class StepColumns:
    """One horizon step of the fast planner: what ``column_entropies`` is given (see there)."""

    x_prev: np.ndarray  # (N, 2)
    x: np.ndarray  # (N, 2)
    prior_lw: np.ndarray  # (N, P) parent weight columns (each column's largest 0)
    log_mix: np.ndarray  # (N, P) log_mixture of each parent column at x
    parent: np.ndarray  # (U,) parent column of each new column
    ll: np.ndarray  # (N, U) log-likelihood at x
    group: np.ndarray  # (U,) pose of each column
    sensors: list  # posed sensors, one per pose
    z: np.ndarray  # (U, obs_dim) observation (NaN row: nothing seen)


def planner_steps(cloud: Cloud, seed: int = 0, n_samples: int = 20, horizon: int = 6):
    """The fast planner's loop (``planning.scoring._fast_steps``: shared propagation, common
    random numbers, unique columns) for the standard plan, recording each step's columns."""
    rng = np.random.default_rng(seed)
    motion = ComponentsMemo.wrap(cloud.motion)
    controls = candidate_controls(0.2, 5, 3, horizon)
    poses = poses_of(CoordinatedTurn(0.2).rollout(cloud.state, controls, DT))
    c, t = controls.shape
    uniforms = rng.random((t, n_samples, N_UNIFORMS))
    normals = rng.standard_normal((t, n_samples, SENSOR.obs_dim))
    lw0 = cloud.log_weights - np.max(cloud.log_weights)
    cols, uid, parent_gid = lw0[:, None], np.zeros((1, n_samples), int), np.zeros(c, int)
    x_prev, out = cloud.positions, []
    for k in range(t):
        x = motion.sample(x_prev, DT, rng)
        _, rep, gid = np.unique(
            controls[:, : k + 1], axis=0, return_index=True, return_inverse=True
        )
        gid = gid.reshape(-1)
        parents = uid[parent_gid[rep]]
        used, inv = np.unique(parents, return_inverse=True)
        inv = inv.reshape(parents.shape)
        log_mix = log_mixture(x, x_prev, cols[:, used], DT, motion)
        new_cols, lls, par, grp, zs, sensors = [], [], [], [], [], []
        new_uid = np.empty(parents.shape, int)
        n_new = 0
        for g, ci in enumerate(rep):
            sensor = SENSOR.at(poses[ci][k])
            sensors.append(sensor)
            pred = sensor.predict(x)
            plw = cols[:, parents[g]]
            w = np.exp(plw.T)
            z = sensor.sample_many(pred, w / w.sum(axis=1, keepdims=True), uniforms[k], normals[k])
            ll = sensor.log_likelihood_many(pred, z)
            empty = np.isnan(z[:, 0])
            fresh, keys = [], {}
            for s in range(n_samples):
                key = (int(parents[g, s]), -1 if empty[s] else s)
                if key not in keys:
                    keys[key] = n_new
                    n_new += 1
                    fresh.append(s)
                new_uid[g, s] = keys[key]
            new_cols.append(plw[:, fresh] + ll[fresh].T)
            lls.append(ll[fresh].T)
            par.append(inv[g, fresh])
            grp.append(np.full(len(fresh), g))
            zs.append(z[fresh])
        out.append(
            StepColumns(
                x_prev, x, cols[:, used], log_mix, np.concatenate(par), np.hstack(lls),
                np.concatenate(grp), sensors, np.vstack(zs),
            )
        )  # fmt: skip
        cols = np.hstack(new_cols)
        m = np.max(cols, axis=0)
        cols = cols - np.where(np.isfinite(m), m, 0.0)[None, :]
        uid, parent_gid, x_prev = new_uid, gid, x
    return out


def loglik_fn(step: StepColumns, u: int):
    """Column ``u``'s log-likelihood anywhere (what the filter would give ``GridQuadrature``)."""
    sensor, z = step.sensors[step.group[u]], step.z[u]
    seen = None if np.isnan(z[0]) else z
    return lambda p: sensor.log_likelihood(seen, p)


def reference_column(step: StepColumns, u: int, motion: Any, estimator: Any = None) -> float:
    """``GridQuadrature()`` (or ``estimator``) for column ``u`` alone, called as the filter does."""
    est = GridQuadrature() if estimator is None else estimator
    lw = step.prior_lw[:, step.parent[u]]
    prev, pred = ParticleSet(step.x_prev, lw), ParticleSet(step.x, lw)
    return float(est(prev, pred, step.ll[:, u], motion, DT, loglik_fn(step, u)))


def converged_column(step: StepColumns, u: int, motion: Any, spacing: float = 0.1) -> float:
    """``GridQuadrature``'s own integral for column ``u`` (its box, its rule of where to
    integrate), converged: the midpoint rule on a grid of ``spacing`` local scales tiling
    exactly the region its grid covers, the likelihood sampled at every node. NaN where the
    reference uses no grid."""
    lw = step.prior_lw[:, step.parent[u]]
    lpost = np.where(np.isnan(lw + step.ll[:, u]), -np.inf, lw + step.ll[:, u])[:, None]
    grid, s, r_lo, r_hi = reference_rule(step.x, lpost, motion.sigma(DT))
    if not grid[0]:
        return float("nan")
    ext = r_hi[0] - r_lo[0]
    n = np.ceil(ext / (spacing * s[0])).astype(int)
    hx = ext / n
    axes = [r_lo[0, k] + hx[k] * (np.arange(n[k]) + 0.5) for k in (0, 1)]
    means, clw, parent = motion.components(step.x_prev, DT)
    clw = clw + normalize_log_weights(lw)[parent]
    prior = isotropic_mixture_log_density_grid(axes, means, clw, motion.variance(DT)).ravel()
    nodes = np.stack([m.ravel() for m in np.meshgrid(*axes, indexing="ij")], axis=1)
    lf = np.asarray(loglik_fn(step, u)(nodes), float) + prior
    lf = np.where(np.isnan(lf), -np.inf, lf)
    rel = np.maximum(lf - lf.max(), -700.0)
    f = np.exp(rel)
    return float(-np.sum(f * rel) / f.sum() + math.log(f.sum() * hx[0] * hx[1]))


def estimators(step: StepColumns, motion: Any) -> dict[str, Any]:
    """The three batched estimators of one step, as callables returning (U,) entropies."""
    radius = motion.radius(DT)
    return {
        "column": lambda: column_entropies(
            step.x_prev,
            step.x,
            step.prior_lw,
            step.parent,
            step.ll,
            motion,
            DT,
            CameraColumns(step.sensors, step.group, step.z),
            step.log_mix,
        ),
        "boers": lambda: boers_columns(step.prior_lw, step.parent, step.ll, step.log_mix),
        "pl": lambda: entropy_columns(
            triangulate(step.x, radius), step.ll + step.log_mix[:, step.parent]
        ),
    }


def _stats(d: list[float]) -> dict[str, float]:
    a = np.asarray(d, float)
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return {"n": 0}
    return {
        "n": len(a),
        "mean_diff": float(a.mean()),
        "rms_diff": float(np.sqrt(np.mean(a * a))),
        "max_abs_diff": float(np.abs(a).max()),
    }


def measure(kind: str, args: argparse.Namespace) -> dict[str, Any]:
    """Differences against the reference and timings of the three estimators on one cloud."""
    cloud = build_cloud(kind, args.particles, args.seed)
    steps = planner_steps(cloud, args.seed)
    out: dict[str, Any] = {"columns_per_step": [int(s.ll.shape[1]) for s in steps]}
    rng = np.random.default_rng(args.seed)
    diffs: dict[str, list[float]] = {"column": [], "boers": [], "pl": []}
    conv: dict[str, list[float]] = {"column": [], "reference": []}
    kinds = {"grid": 0, "cubature": 0}
    ref_ms = []
    for st in steps:
        values = {name: fn() for name, fn in estimators(st, cloud.motion).items()}
        lpost = st.prior_lw[:, st.parent] + st.ll
        grid = reference_rule(
            st.x, np.where(np.isnan(lpost), -np.inf, lpost), cloud.motion.sigma(DT)
        )[0]
        pick = rng.permutation(st.ll.shape[1])[: args.reference_columns]
        for u in pick:
            t0 = time.perf_counter()
            ref = reference_column(st, int(u), cloud.motion)
            ref_ms.append(1e3 * (time.perf_counter() - t0))
            kinds["grid" if grid[u] else "cubature"] += 1
            for name in diffs:
                diffs[name].append(values[name][u] - ref)
            if grid[u] and len(conv["column"]) < args.converged_columns:
                truth = converged_column(st, int(u), cloud.motion)
                conv["column"].append(values["column"][u] - truth)
                conv["reference"].append(ref - truth)
    out["reference_columns"] = kinds
    out["reference_ms_per_column"] = float(np.median(ref_ms))
    for name in diffs:
        best = math.inf
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            for st in steps:
                estimators(st, cloud.motion)[name]()
            best = min(best, time.perf_counter() - t0)
        out[name] = {
            **_stats(diffs[name]),
            "ms_per_plan": 1e3 * best,
            "ms_per_step": 1e3 * best / len(steps),
        }
    if conv["column"]:
        out["vs_converged"] = {k: _stats(v) for k, v in conv.items()}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the JSON here")
    ap.add_argument(
        "--kinds", nargs="+", default=[*KINDS, *PLANNER_KINDS], choices=[*KINDS, *PLANNER_KINDS]
    )
    ap.add_argument("--particles", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reference-columns", type=int, default=25, help="per step, at random")
    ap.add_argument("--converged-columns", type=int, default=20, help="per kind (grid columns)")
    ap.add_argument("--repeats", type=int, default=5, help="timed plans (the fastest counts)")
    args = ap.parse_args(argv)
    out: dict[str, Any] = {"load_average_start": list(os.getloadavg())}
    for kind in args.kinds:
        out[kind] = measure(kind, args)
        print(kind, {k: out[kind][k] for k in ("column", "boers", "pl")}, file=sys.stderr)
    out["load_average_end"] = list(os.getloadavg())
    out["cpu_count"] = os.cpu_count()
    out["compiled"] = column_kernels.COMPILED
    report_json(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
