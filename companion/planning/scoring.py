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

from companion.planning.candidates import poses_of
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
    ``detected`` (C, S) at least one non-empty observation in the sampled sequence."""

    costs: np.ndarray
    step_entropy: np.ndarray
    detected: np.ndarray

    def concat(self, other: Evaluation) -> Evaluation:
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
) -> Evaluation:
    """Sampled costs of the candidates flown as ``looks`` (C, T K: the camera's poses, K =
    ``frames_per_step`` per step, the last at the step's end) from the particles ``x0`` (N, 2)
    with normalised log-weights ``lw0``; ``estimator`` the step entropy (a
    ``tracking.entropy`` estimator, handed the step's log-likelihood function). Each step: predict,
    one target drawn from the predicted set, K observations of it (eq. 11, one per look),
    the K updates, the entropy, resample."""
    poses = poses_of(looks)
    k_looks = frames_per_step
    c = looks.north.shape[0]
    t = looks.north.shape[1] // k_looks
    ent = np.zeros((c, n_samples, t))
    det = np.zeros((c, n_samples), bool)
    for ci in range(c):
        for s in range(n_samples):
            x, lw = x0, lw0  # line 1: the prior particle set
            for k in range(t):
                x_new = motion.sample(x, dt, rng)  # line 4: predict
                w = np.exp(lw)
                steps = [sensor.at(poses[ci][k * k_looks + j]) for j in range(k_looks)]
                zs = sample_looks(steps, x_new, w / w.sum(), rng)  # line 5: z ~ eq. (11)
                det[ci, s] |= any(z is not None for z in zs)
                ll = sum(at.log_likelihood(z, x_new) for at, z in zip(steps, zs, strict=True))

                def loglik_fn(p, steps=steps, zs=zs):
                    return sum(at.log_likelihood(z, p) for at, z in zip(steps, zs, strict=True))

                ent[ci, s, k] = estimator(  # line 7: eqs. (13)-(14)
                    ParticleSet(x, lw), ParticleSet(x_new, lw), ll, motion, dt, loglik_fn
                )
                lw_new = normalize_log_weights(lw + ll)  # line 6: update
                idx = systematic(np.exp(lw_new), rng)  # line 8: resample
                x, lw = x_new[idx], np.full(len(idx), -math.log(len(idx)))
    return Evaluation(ent.sum(axis=2), ent, det)


def sample_looks(
    looks: list, positions: np.ndarray, weights: np.ndarray, rng: np.random.Generator
) -> list[np.ndarray | None]:
    """Observations of one target drawn from the set (``positions``, ``weights``) by each posed
    sensor of ``looks``: the joint predictive ``sum_i w_i prod_k p(z_k | x_i)``. One look is
    eq. (11) itself (``sample``, the same random draws)."""
    if len(looks) == 1:
        return [looks[0].sample(positions, weights, rng)]
    i = int(
        np.minimum(
            np.searchsorted(np.cumsum(weights), rng.random() * np.sum(weights)), len(weights) - 1
        )
    )
    one = positions[i : i + 1]
    return [at.sample(one, np.ones(1), rng) for at in looks]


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
) -> Evaluation:
    """The estimator of ``evaluate_faithful`` for the candidates ``controls`` (C, T) flown as
    ``looks`` (C, T K poses, K = ``frames_per_step``), batched over candidates and samples;
    ``mixture`` and ``binned`` choose the mixture sum (``planning.mixture.log_mixture``);
    ``column_entropy(step, logf)`` the step entropies of the columns (default: the paper's
    piecewise-linear, ``pl_entropy.entropy_columns``); BLAS runs on ``blas_threads`` threads (None:
    the library's own) when threadpoolctl is installed."""
    args = (x0, lw0, controls, looks, motion, sensor, dt, rng, n_samples, mixture, binned)
    args += (frames_per_step, column_entropy)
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


def _pl_columns(step: StepColumns, logf: np.ndarray) -> np.ndarray:
    return entropy_columns(step.triangulation, logf)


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
    radius = motion.radius(dt)
    ent = np.zeros((c, s_n, t))
    det = np.zeros((c, s_n), bool)
    # unique weight columns of the previous step; uid[g, s] maps (group, sample) -> column
    cols = lw0[:, None]
    uid = np.zeros((1, s_n), int)
    parent_gid = np.zeros(c, int)
    x_prev = x0
    for k in range(t):
        x = motion.sample(x_prev, dt, rng)  # shared prediction (common random numbers)
        tri = triangulate(x, radius) if column_entropy is _pl_columns else None
        _, rep, gid = np.unique(
            controls[:, : k + 1], axis=0, return_index=True, return_inverse=True
        )
        gid = gid.reshape(-1)
        parents = uid[parent_gid[rep]]  # (G, S) parent column of each (group, sample)
        used, inv = np.unique(parents, return_inverse=True)
        inv = inv.reshape(parents.shape)
        log_mix = log_mixture(x, x_prev, cols[:, used], dt, motion, mixture, binned)  # (N, U)
        batch = LookBatch(sensor_model, looks, rep, k, kl, x) if batched_looks else None
        new_cols, new_logf = [], []
        n_new = 0
        new_uid = np.empty(parents.shape, int)
        for g, ci in enumerate(rep):
            plw = cols[:, parents[g]]  # (N, S) log-weights of the parents
            w = np.exp(plw.T)
            w /= w.sum(axis=1, keepdims=True)
            if batch is not None:
                ll, empty, _ = batch.log_likelihood(g, w, uniforms[k], normals[k])
            else:
                ll, empty, _ = looks_log_likelihood(
                    sensor_model, looks, ci, k, kl, x, w, uniforms[k], normals[k]
                )
            det_g = ~empty
            fresh, keys = [], {}  # same pose: same parent + nothing seen = same column
            for s_i in range(s_n):
                key = (int(parents[g, s_i]), -1 if empty[s_i] else s_i)
                j = keys.get(key)
                if j is None:
                    j = keys[key] = n_new
                    n_new += 1
                    fresh.append(s_i)
                new_uid[g, s_i] = j
            if fresh:
                new_cols.append(plw[:, fresh] + ll[fresh].T)
                new_logf.append(ll[fresh].T + log_mix[:, inv[g, fresh]])
            members = gid == g
            det[members] |= det_g[None, :]
        cols = np.hstack(new_cols)
        h = column_entropy(StepColumns(x, x_prev, tri, cols), np.hstack(new_logf))
        ent[:, :, k] = h[new_uid[gid]]
        cols = cols - _col_max(cols)[None, :]  # scale: every use of a column is invariant
        uid = new_uid
        parent_gid = gid
        x_prev = x
    return Evaluation(ent.sum(axis=2), ent, det)


def _col_max(a: np.ndarray) -> np.ndarray:
    """Each column's largest entry (0 for a column without a finite one). The fast loop scales its
    weight columns by it instead of normalising them (log-sum-exp): the columns are used
    only through scale-invariant steps (the sensor draws from ``w / sum w``, the mixture shifts
    by the column's largest, the entropy is that of ``f / Z``), and a largest entry of 1 keeps
    exp from overflowing."""
    m = np.max(a, axis=0)
    return np.where(np.isfinite(m), m, 0.0)
