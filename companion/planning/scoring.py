"""Scoring the candidates: the sampled expected-entropy cost of eq. (10), two ways.

``evaluate_faithful`` is Algorithm 1 to the letter (one simulated filter per candidate and sample:
predict, sample z (eq. 11), update, entropy (eqs. 13-14), resample, every step).
``evaluate_fast`` computes the same estimator reorganised: the particles are propagated once per
horizon step and shared by every candidate and sample (common random numbers), the filter keeps
weights instead of resampling, and each step has one triangulation, one mixture sum for all weight
columns (``planning.mixture``) and all entropies as one array operation (``planning.pl_entropy``);
provably identical columns are computed once. Both return an ``Evaluation``;
``cost_statistics`` and ``separated`` summarise its costs (section III-A). Kept apart from the
planner (``planning.rhc``), which chooses the candidates and composes these. Pure: randomness
comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.planning.candidates import pose_at, poses_of
from companion.planning.column_entropy import column_entropies
from companion.planning.column_likelihood import CameraColumns
from companion.planning.looks import LookBatch, looks_log_likelihood
from companion.planning.mixture import log_mixture
from companion.planning.pl_entropy import entropy_columns, triangulate
from companion.planning.platform import Rollout
from companion.tracking.camera_sensor import N_UNIFORMS, CameraSensor
from companion.tracking.motion import ComponentsMemo
from companion.tracking.particles import ParticleSet, normalize_log_weights
from companion.tracking.resampling import systematic

try:  # optional (the ``fast`` extra): BLAS threads limited inside the fast evaluation
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover
    ThreadpoolController = None
_THREADPOOLS: list = []  # the controller, made on first use (after numpy's BLAS is loaded)


@dataclass(frozen=True)
class Evaluation:
    """Sampled costs: ``costs`` (C, S) = J^s per candidate and sample, ``step_entropy`` (C, S, T),
    ``detected`` (C, S) at least one non-empty observation in the sampled sequence.

    An evaluation told to stop (a deadline) is cut short and says so: only the first
    ``horizon_steps`` steps were evaluated (the costs sum those; later steps' entropies are NaN),
    and in the faithful path only the candidates ``evaluated`` (the others' costs are NaN)."""

    costs: np.ndarray
    step_entropy: np.ndarray
    detected: np.ndarray
    horizon_steps: int | None = None  # steps evaluated (None: the whole horizon)
    evaluated: np.ndarray | None = None  # (C,) bool candidates evaluated (None: all)

    @property
    def complete(self) -> bool:
        """Every candidate over the whole horizon."""
        return self.horizon_steps is None and self.evaluated is None

    def concat(self, other: Evaluation) -> Evaluation:
        if not (self.complete and other.complete):
            raise ValueError("only complete evaluations are concatenated")
        return Evaluation(
            np.concatenate([self.costs, other.costs], axis=1),
            np.concatenate([self.step_entropy, other.step_entropy], axis=1),
            np.concatenate([self.detected, other.detected], axis=1),
        )


def cost_statistics(costs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (C,) and 3-sigma bound (C,) of sampled costs (C, S): 3 sigma_N / sqrt(N_s - 1) with
    sigma_N the (population) standard deviation of the sample set (section III-A)."""
    s = costs.shape[1]
    return costs.mean(axis=1), 3.0 * costs.std(axis=1) / math.sqrt(max(s - 1, 1))


def separated(costs: np.ndarray) -> bool:
    """True when the best candidate's 3-sigma interval lies below the runner-up's."""
    mean, bound = cost_statistics(costs)
    if len(mean) < 2:
        return True
    order = np.argsort(mean)
    a, b = order[0], order[1]
    return bool(mean[a] + bound[a] < mean[b] - bound[b])


# -- Algorithm 1 to the letter ----------------------------------------------------------------
def evaluate_faithful(
    x0: np.ndarray,
    lw0: np.ndarray,
    looks: Rollout,
    motion: Any,
    sensor: CameraSensor,
    estimator: Callable[..., float],
    dt: float,
    rng: np.random.Generator,
    n_samples: int,
    frames_per_step: int = 1,
    stop: Callable[[], bool] | None = None,
) -> Evaluation:
    """Sampled costs of the candidates flown as ``looks`` (C, T K: the camera's poses, K =
    ``frames_per_step`` per step, the last at the step's end) from the particles ``x0`` (N, 2)
    with normalised log-weights ``lw0``; ``estimator`` the step entropy (a ``tracking.entropy``
    estimator, handed the last look's log-likelihood function). Each step: predict over each
    look's ``dt / K`` (the filter's frame interval), one target drawn from the predicted set and
    seen by the K looks where it is at each (eq. 11), the K updates, the entropy of eq. (13) at
    the last look (the filter's own, from its previous frame), resample. ``stop()`` (a deadline)
    is asked before each candidate after the first: once it says so the remaining candidates are
    left out (``Evaluation.evaluated``, their costs NaN)."""
    poses = poses_of(looks)
    kl = frames_per_step
    dt_look = dt / kl
    c = looks.north.shape[0]
    t = looks.north.shape[1] // kl
    ent = np.zeros((c, n_samples, t))
    det = np.zeros((c, n_samples), bool)
    for ci in range(c):
        if ci and stop is not None and stop():
            ent[ci:] = np.nan
            done = np.arange(c) < ci
            return Evaluation(ent.sum(axis=2), ent, det, evaluated=done)
        for s in range(n_samples):
            x, lw = x0, lw0  # line 1: the prior particle set
            for k in range(t):
                w = np.exp(lw)
                target = None if kl == 1 else _pick(w, rng)
                for j in range(kl):
                    x_new = motion.sample(x, dt_look, rng)  # line 4: predict
                    at = sensor.at(poses[ci][k * kl + j])
                    if target is None:  # line 5: z ~ eq. (11)
                        z = at.sample(x_new, w / w.sum(), rng)
                    else:
                        z = at.sample(x_new[target : target + 1], np.ones(1), rng)
                    det[ci, s] |= z is not None
                    ll = at.log_likelihood(z, x_new)  # line 6: update
                    if j < kl - 1:
                        x, lw = x_new, normalize_log_weights(lw + ll)
                ent[ci, s, k] = estimator(  # line 7: eqs. (13)-(14)
                    ParticleSet(x, lw),
                    ParticleSet(x_new, lw),
                    ll,
                    motion,
                    dt_look,
                    lambda p, at=at, z=z: at.log_likelihood(z, p),
                )
                lw_new = normalize_log_weights(lw + ll)
                idx = systematic(np.exp(lw_new), rng)  # line 8: resample
                x, lw = x_new[idx], np.full(len(idx), -math.log(len(idx)))
    return Evaluation(ent.sum(axis=2), ent, det)


def _pick(weights: np.ndarray, rng: np.random.Generator) -> int:
    """One particle index drawn with ``weights`` (the target the step's looks observe)."""
    cdf = np.cumsum(weights)
    return int(min(np.searchsorted(cdf, rng.random() * cdf[-1]), len(cdf) - 1))


# -- the same estimator, reorganised ----------------------------------------------------------
def evaluate_fast(
    x0: np.ndarray,
    lw0: np.ndarray,
    controls: np.ndarray,
    looks: Rollout,
    motion: Any,
    sensor: CameraSensor,
    dt: float,
    rng: np.random.Generator,
    n_samples: int,
    mixture: str = "float32",
    binned: bool = True,
    blas_threads: int | None = 1,
    frames_per_step: int = 1,
    column_entropy: Callable[..., np.ndarray] | None = None,
    stop: Callable[[], bool] | None = None,
) -> Evaluation:
    """The estimator of ``evaluate_faithful`` for the candidates ``controls`` (C, T) flown as
    ``looks`` (C, T K poses, K = ``frames_per_step``), batched over candidates and samples;
    ``mixture`` and ``binned`` choose the mixture sum (``planning.mixture.log_mixture``);
    ``column_entropy(step, logf)`` the step entropies of the columns (default: the paper's
    piecewise-linear, ``pl_entropy.entropy_columns``); BLAS runs on ``blas_threads`` threads (None:
    the library's own) when threadpoolctl is installed. ``stop()`` (a deadline) is asked before
    each horizon step after the first: once it says so the horizon ends there
    (``Evaluation.horizon_steps``), every candidate and sample scored over the same steps."""
    args = (x0, lw0, controls, looks, motion, sensor, dt, rng, n_samples, mixture, binned)
    args += (frames_per_step, column_entropy, stop)
    if blas_threads is None or ThreadpoolController is None:
        return _fast_steps(*args)
    if not _THREADPOOLS:
        _THREADPOOLS.append(ThreadpoolController())
    with _THREADPOOLS[0].limit(limits=blas_threads, user_api="blas"):
        return _fast_steps(*args)


@dataclass(frozen=True)
class StepColumns:
    """What a batched step entropy may use: the step's particles ``x`` (N, 2) drawn from
    ``x_prev``, the triangulation of the paper's estimator, and per column the posterior
    log-weights ``log_post`` (N, U) (unnormalised) besides the ``logf`` the caller passes."""

    x: np.ndarray
    x_prev: np.ndarray
    triangulation: Any
    log_post: np.ndarray
    # for the batched quadrature: the stage columns the mixture is over (N, P), each column's
    # stage (U,), its last look's log-likelihood (N, U), pose group (U,) and observation (U, d),
    # the posed sensors of the groups' last looks, the motion model and the look interval
    stage: np.ndarray | None = None
    stage_id: np.ndarray | None = None
    ll: np.ndarray | None = None
    group: np.ndarray | None = None
    z: np.ndarray | None = None
    sensors: list | None = None
    motion: Any = None
    dt: float = 0.0
    log_mix: Any = None  # (N, P) or a function of the columns asked for (``_LazyMixture``)


def _pl_columns(step: StepColumns, logf: np.ndarray) -> np.ndarray:
    return entropy_columns(step.triangulation, logf)


def quadrature_columns(step: StepColumns, logf: np.ndarray) -> np.ndarray:
    """The default estimator (``tracking.entropy.GridQuadrature``) for every column, batched
    (``planning.column_entropy``): eq. (13) with the likelihood evaluated where the quadrature
    needs it, not only at the particles."""
    likelihood = CameraColumns(step.sensors, step.group, step.z)
    return column_entropies(
        step.x_prev,
        step.x,
        step.stage,
        step.stage_id,
        step.ll,
        step.motion,
        step.dt,
        likelihood,
        step.log_mix,
    )


def boers_columns(step: StepColumns, logf: np.ndarray) -> np.ndarray:
    """``tracking.entropy.boers`` for every column: ``log C - sum_i w_i log f(x_i)`` with the
    posterior weights ``w`` of ``step.log_post`` (the parents' scale cancels: ``C`` and ``f``
    carry the same parent normaliser). NaN for a column without mass."""
    lp = np.where(np.isnan(step.log_post), -np.inf, step.log_post)
    m = np.max(lp, axis=0)
    ok = np.isfinite(m)
    e = np.exp(lp - np.where(ok, m, 0.0)[None, :])
    # a particle whose parent weight fell below the float32 mixture's floor has no mixture value
    # (log f = -inf) and a posterior weight below exp(-43) of the largest: it is left out
    use = (e > 0.0) & np.isfinite(logf)
    z = np.sum(e, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.sum(np.where(use, e * np.where(use, logf, 0.0), 0.0), axis=0)
        cross /= np.sum(np.where(use, e, 0.0), axis=0)
        return np.where(ok, m + np.log(z) - cross, np.nan)


COLUMN_ESTIMATORS = {
    "piecewise-linear": _pl_columns,
    "boers": boers_columns,
    "quadrature": quadrature_columns,
}


def _fast_steps(
    x0: np.ndarray,
    lw0: np.ndarray,
    controls: np.ndarray,
    looks: Rollout,
    motion_model: Any,
    sensor_model: CameraSensor,
    dt: float,
    rng: np.random.Generator,
    n_samples: int,
    mixture: str,
    binned: bool,
    frames_per_step: int,
    column_entropy: Callable[..., np.ndarray] | None,
    stop: Callable[[], bool] | None = None,
) -> Evaluation:
    motion = ComponentsMemo.wrap(motion_model)  # each step's components serve twice
    column_entropy = column_entropy or _pl_columns
    c, t = controls.shape
    kl = frames_per_step
    s_n = n_samples
    # per step, sample and look; one target per (step, sample): the particle pick is shared by
    # the K looks (the joint predictive of K observations of one target)
    uniforms = rng.random((t, s_n, kl, N_UNIFORMS))
    uniforms[:, :, 1:, 0] = uniforms[:, :, :1, 0]
    normals = rng.standard_normal((t, s_n, kl, sensor_model.obs_dim))  # angles per observation
    batched_looks = kl > 1 and LookBatch.supported(sensor_model)
    dt_look = dt / kl
    radius = motion.radius(dt_look)
    ent = np.zeros((c, s_n, t))
    det = np.zeros((c, s_n), bool)
    # unique weight columns of the previous step; uid[g, s] maps (group, sample) -> column
    cols = lw0[:, None]
    uid = np.zeros((1, s_n), int)
    parent_gid = np.zeros(c, int)
    x_prev = x0
    for k in range(t):
        if k and stop is not None and stop():  # the deadline: a shorter horizon for everyone
            ent[:, :, k:] = np.nan
            return Evaluation(ent[:, :, :k].sum(axis=2), ent, det, horizon_steps=k)
        xs = [x_prev]  # shared prediction (common random numbers), one sub-step per look
        for _ in range(kl):
            xs.append(motion.sample(xs[-1], dt_look, rng))
        x, x_stage, x_looks = xs[-1], xs[-2], np.stack(xs[1:])
        tri = triangulate(x, radius) if column_entropy is _pl_columns else None
        _, rep, gid = np.unique(
            controls[:, : k + 1], axis=0, return_index=True, return_inverse=True
        )
        gid = gid.reshape(-1)
        parents = uid[parent_gid[rep]]  # (G, S) parent column of each (group, sample)
        batch = LookBatch(sensor_model, looks, rep, k, kl, x_looks) if batched_looks else None

        def seen_by(g, ci, w, batch=batch, x_looks=x_looks, k=k):
            """(first K - 1 looks: ll, empty), (the last look: ll, empty) of group ``g``."""
            if batch is not None:
                z, seen = batch.draw(g, w, uniforms[k], normals[k])
                first = (batch.summed(g, z, seen, 0, kl - 1), ~seen[:, : kl - 1].any(axis=1))
                return first, (batch.summed(g, z, seen, kl - 1, kl), ~seen[:, kl - 1], z[:, -1])
            args = (sensor_model, looks, ci, k, kl, x_looks, w, uniforms[k], normals[k])
            first = looks_log_likelihood(*args, 0, kl - 1)[:2] if kl > 1 else None
            ll_b, empty_b, z_b = looks_log_likelihood(*args, kl - 1, kl)
            return first, (ll_b, empty_b, z_b[0])

        # the first K - 1 looks: the "stage" columns, the filter before the step's last look
        last, stage_parts = [], []
        stage_uid = np.empty(parents.shape, int)
        if kl == 1:  # the stage is the parent itself (pose-free: shared by every group)
            used, inv = np.unique(parents, return_inverse=True)
            stage = cols[:, used]
            stage_uid[:] = inv.reshape(parents.shape)
        n_stage = 0
        for g, ci in enumerate(rep):
            plw = cols[:, parents[g]]  # (N, S) log-weights of the parents
            w = np.exp(plw.T)
            w /= w.sum(axis=1, keepdims=True)
            empty_a = np.ones(s_n, bool)
            first, last_look = seen_by(g, ci, w)
            if kl > 1:
                ll_a, empty_a = first
                stage_uid[g], fresh = _unique_columns(parents[g], empty_a, n_stage)
                n_stage += len(fresh)
                stage_parts.append(plw[:, fresh] + ll_a[fresh].T)
            last.append((*last_look, empty_a))
        if kl > 1:
            stage = np.hstack(stage_parts)
        if column_entropy is quadrature_columns:  # it reads the mixture only in its fallback
            log_mix = _LazyMixture(x, x_stage, stage, dt_look, motion, mixture, binned)
        else:
            log_mix = log_mixture(x, x_stage, stage, dt_look, motion, mixture, binned)  # (N, U)
        # the last look: the step's filtering columns and the entropy of eq. (13) at its end
        new_cols, new_logf, col_sid, col_ll, col_group, col_z = [], [], [], [], [], []
        n_new = 0
        new_uid = np.empty(parents.shape, int)
        for g in range(len(rep)):
            ll, empty, z_last, empty_a = last[g]
            new_uid[g], fresh = _unique_columns(stage_uid[g], empty, n_new)
            n_new += len(fresh)
            if fresh:
                sid = stage_uid[g, fresh]
                ll_fresh = ll[fresh].T
                new_cols.append(stage[:, sid] + ll_fresh)
                if column_entropy is not quadrature_columns:
                    new_logf.append(ll_fresh + log_mix[:, sid])
                else:  # what only the quadrature reads
                    col_sid.append(sid)
                    col_ll.append(ll_fresh)
                    col_group.append(np.full(len(fresh), g))
                    col_z.append(z_last[fresh])
            det[gid == g] |= ~(empty & empty_a)[None, :]
        cols = np.hstack(new_cols)
        step = StepColumns(x, x_stage, tri, cols)
        if column_entropy is quadrature_columns:
            sensors = [sensor_model.at(pose_at(looks, ci, k * kl + kl - 1)) for ci in rep]
            step = StepColumns(
                x,
                x_stage,
                tri,
                cols,
                stage,
                np.concatenate(col_sid),
                np.hstack(col_ll),
                np.concatenate(col_group),
                np.vstack(col_z),
                sensors,
                motion,
                dt_look,
                log_mix,
            )
        h = column_entropy(step, np.hstack(new_logf) if new_logf else None)
        ent[:, :, k] = h[new_uid[gid]]
        cols = cols - _col_max(cols)[None, :]  # scale: every use of a column is invariant
        uid = new_uid
        parent_gid = gid
        x_prev = x
    return Evaluation(ent.sum(axis=2), ent, det)


class _LazyMixture:
    """``log_mixture(x, x_old, stage[:, used], ...)``, computed only when asked, for the stage
    columns ``used`` (P,): ``planning.column_entropy`` reads the mixture at the particles only
    for its ``boers`` fallback (the columns neither of its rules fits)."""

    def __init__(self, x, x_old, stage, dt, motion, mixture, binned) -> None:
        self.args = (x, x_old, stage, dt, motion, mixture, binned)

    def __call__(self, used: np.ndarray) -> np.ndarray:
        x, x_old, stage, dt, motion, mixture, binned = self.args
        return log_mixture(x, x_old, stage[:, used], dt, motion, mixture, binned)


def _unique_columns(
    parent: np.ndarray, empty: np.ndarray, first: int
) -> tuple[np.ndarray, list[int]]:
    """One pose group's samples as weight columns: the column id of each sample (S,), numbered
    from ``first``, and the samples that start a new column. Samples with the same parent column
    that saw nothing share one (same pose, same likelihood); every other sample has its own."""
    ids = np.empty(len(parent), int)
    fresh: list[int] = []
    keys: dict[tuple[int, int], int] = {}
    for s_i in range(len(parent)):
        key = (int(parent[s_i]), -1 if empty[s_i] else s_i)
        j = keys.get(key)
        if j is None:
            j = keys[key] = first + len(fresh)
            fresh.append(s_i)
        ids[s_i] = j
    return ids, fresh


def _col_max(a: np.ndarray) -> np.ndarray:
    """Each column's largest entry (0 for a column without a finite one). The fast loop scales its
    weight columns by it instead of normalising them (log-sum-exp): the columns are used
    only through scale-invariant steps (the sensor draws from ``w / sum w``, the mixture shifts
    by the column's largest, the entropy is that of ``f / Z``), and a largest entry of 1 keeps
    exp from overflowing."""
    m = np.max(a, axis=0)
    return np.where(np.isfinite(m), m, 0.0)
