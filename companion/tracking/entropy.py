"""Entropy (nats) of the continuous filtering density (13) built from a particle set.

Every estimator has one signature::

    estimator(prev, predicted, loglik, motion, dt, loglik_fn=None) -> float

``prev`` is the filtering set at k-1 (positions, weights ``w_{k-1}``), ``predicted`` the set after
``motion.sample`` (positions ``x_k``, predicted weights), ``loglik`` is ``log p(z_k | x_k)`` at the
predicted positions, ``motion``/``dt`` give ``p(x_k | x_{k-1})``, and ``loglik_fn`` (optional)
evaluates ``log p(z_k | x)`` anywhere, which only ``quadrature`` uses. The density is

    p(x) = p(z_k | x) sum_j w_{k-1}^j p(x | x_{k-1}^j) / p(z_k | z_1..k-1).        (13)

Estimators (``ESTIMATORS``):
- ``piecewise-linear``: the paper's: f(x_i) of (14) at the particles, linear interpolation over the
  sorted particles (1-D) or a Delaunay triangulation (2-D), zero-valued virtual particles at the
  motion model's 3-sigma radius, exact integral of -p log p on each element, normalised.
- ``boers``: Boers, Driessen, Bagchi, Mandal (2010): the particles as importance samples of (13).
- ``kde``: weighted Gaussian kernel density (Silverman bandwidth), resubstitution entropy.
- ``quadrature`` (default): (13) evaluated exactly on a uniform grid over the posterior's support,
  trapezoid rule (spectrally accurate for smooth densities); where such a grid does not fit the node
  budget (spread or far-apart multi-modal clouds) Gauss-Hermite cubature of each mixture component;
  without ``loglik_fn`` it is ``boers``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.spatial import Delaunay, cKDTree

from companion.tracking.motion import (
    EXP_CLIP,
    MotionModel,
    isotropic_mixture_log_density,
    isotropic_mixture_log_density_grid,
)
from companion.tracking.particles import ParticleSet, log_sum_exp, normalize_log_weights

LogLikFn = Callable[[np.ndarray], np.ndarray]


class EntropyEstimator(Protocol):
    def __call__(
        self,
        prev: ParticleSet,
        predicted: ParticleSet,
        loglik: np.ndarray,
        motion: MotionModel,
        dt: float,
        loglik_fn: LogLikFn | None = None,
    ) -> float: ...


def log_f_at(
    points: np.ndarray,
    prev: ParticleSet,
    motion: MotionModel,
    dt: float,
    loglik: np.ndarray,
    method: str = "auto",
) -> np.ndarray:
    """``log f`` of eq. (14) at ``points``: ``loglik + log sum_j w_j p(x | x_j)`` (w normalised)."""
    prior = motion.mixture_log_density(
        points, prev.positions, normalize_log_weights(prev.log_weights), dt, method
    )
    with np.errstate(invalid="ignore"):
        out = np.asarray(loglik, float) + prior
    return np.where(np.isnan(out), -np.inf, out)


# ---------------------------------------------------------------------------------------------
# exact element integrals of -f log f for piecewise-linear f (values scaled to max 1)


def _xlogx(u: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(u > 0, u * np.log(np.where(u > 0, u, 1.0)), 0.0)


def _phi1(u: np.ndarray) -> np.ndarray:
    """Antiderivative of -u log u: -(u^2/2) log u + u^2/4."""
    return -0.5 * u * _xlogx(u) + 0.25 * u * u


def _phi2(u: np.ndarray) -> np.ndarray:
    """Second antiderivative of -u log u: -(u^3/6) log u + 5 u^3 / 36."""
    return -(u * u / 6.0) * _xlogx(u) + (5.0 / 36.0) * u**3


def _dd_phi1(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Divided difference ``phi1[a, b]`` = mean of -u log u over the segment, stable when a ~ b."""
    d = b - a
    close = np.abs(d) <= 1e-6 * np.maximum(np.maximum(a, b), 1e-300)
    safe = np.where(close, 1.0, d)
    m = 0.5 * (a + b)
    with np.errstate(divide="ignore", invalid="ignore"):
        series = -_xlogx(m) - np.where(m > 0, d * d / (24.0 * np.where(m > 0, m, 1.0)), 0.0)
    return np.where(close, series, (_phi1(b) - _phi1(a)) / safe)


def _dd_phi2(v: np.ndarray) -> np.ndarray:
    """``phi2[a, b, c]`` for rows of ``v (T, 3)``: half the mean of -u log u over the triangle."""
    s = np.sort(v, axis=1)
    a, b, c = s[:, 0], s[:, 1], s[:, 2]
    top = np.maximum(c, 1e-300)
    spread = c - a
    tight = spread <= 1e-4 * top
    m = (a + b + c) / 3.0
    var = ((a - m) ** 2 + (b - m) ** 2 + (c - m) ** 2) / 12.0
    with np.errstate(divide="ignore", invalid="ignore"):
        series = 0.5 * (-_xlogx(m) - np.where(m > 0, var / (2.0 * np.where(m > 0, m, 1.0)), 0.0))

    def dd1(x: np.ndarray, y: np.ndarray) -> np.ndarray:  # phi2[x, y] (phi2' = phi1)
        d = y - x
        close = d <= 1e-6 * top
        mid = 0.5 * (x + y)
        return np.where(close, _phi1(mid), (_phi2(y) - _phi2(x)) / np.where(close, 1.0, d))

    full = (dd1(b, c) - dd1(a, b)) / np.where(tight, 1.0, spread)
    return np.where(tight, series, full)


def _entropy_linear_1d(x: np.ndarray, f: np.ndarray) -> float:
    """Entropy of the normalised piecewise-linear interpolant of ``f`` at sorted nodes ``x``."""
    h = np.diff(x)
    fa, fb = f[:-1], f[1:]
    z = float(np.sum(h * 0.5 * (fa + fb)))
    j = float(np.sum(h * _dd_phi1(fa, fb)))
    return j / z + math.log(z)


def _entropy_linear_2d(tri_pts: np.ndarray, tri_f: np.ndarray) -> float:
    """Same on triangles: ``tri_pts (T, 3, 2)``, vertex values ``tri_f (T, 3)``."""
    e1 = tri_pts[:, 1] - tri_pts[:, 0]
    e2 = tri_pts[:, 2] - tri_pts[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    z = float(np.sum(area * tri_f.sum(axis=1) / 3.0))
    j = float(np.sum(2.0 * area * _dd_phi2(tri_f)))
    return j / z + math.log(z)


def virtual_particles(x: np.ndarray, r: float, directions: int = 8) -> np.ndarray:
    """Points at distance ``r`` from the particles that are at least ``r`` from every particle."""
    d = x.shape[1]
    if d == 1:
        cand = np.concatenate([x - r, x + r])
    else:
        ang = 2.0 * np.pi * np.arange(directions) / directions
        ring = r * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        cand = (x[:, None, :] + ring[None, :, :]).reshape(-1, 2)
    dist, _ = cKDTree(x).query(cand, k=1)
    return cand[dist >= r * (1.0 - 1e-9)]


def piecewise_linear(
    prev: ParticleSet,
    predicted: ParticleSet,
    loglik: np.ndarray,
    motion: MotionModel,
    dt: float,
    loglik_fn: LogLikFn | None = None,
) -> float:
    """The paper's estimator, eqs. (13)-(14) (see the module docstring)."""
    x = predicted.positions
    lf = log_f_at(x, prev, motion, dt, loglik)
    if not np.any(np.isfinite(lf)):
        return float("nan")
    f = np.exp(np.maximum(lf - np.max(lf), -700.0))
    virt = virtual_particles(x, motion.radius(dt))
    nodes = np.vstack([x, virt])
    vals = np.concatenate([f, np.zeros(len(virt))])
    if x.shape[1] == 1:
        order = np.argsort(nodes[:, 0], kind="stable")
        return _entropy_linear_1d(nodes[order, 0], vals[order])
    tri = Delaunay(nodes).simplices
    return _entropy_linear_2d(nodes[tri], vals[tri])


def boers(
    prev: ParticleSet,
    predicted: ParticleSet,
    loglik: np.ndarray,
    motion: MotionModel,
    dt: float,
    loglik_fn: LogLikFn | None = None,
) -> float:
    """Boers et al. (2010):
    ``H = log sum_i w~_i p(z|x_i) - sum_i w_i log(p(z|x_i) sum_j w_j p(x_i|x_j))``
    with predicted weights ``w~`` and posterior weights ``w``."""
    lw_pred = normalize_log_weights(predicted.log_weights)
    with np.errstate(invalid="ignore"):
        lpost = lw_pred + loglik
    log_c = log_sum_exp(lpost)
    if not np.isfinite(log_c):
        return float("nan")
    w = np.exp(lpost - log_c)
    lf = log_f_at(predicted.positions, prev, motion, dt, loglik)
    use = w > 0
    return float(log_c - np.sum(w[use] * lf[use]))


@dataclass(frozen=True)
class KernelDensity:
    """Weighted Gaussian KDE of the posterior particles with Silverman's bandwidth (full covariance,
    ESS in place of N), resubstitution entropy ``-sum_i w_i log p_hat(x_i)``."""

    bandwidth_scale: float = 1.0

    def __call__(
        self,
        prev: ParticleSet,
        predicted: ParticleSet,
        loglik: np.ndarray,
        motion: MotionModel,
        dt: float,
        loglik_fn: LogLikFn | None = None,
    ) -> float:
        with np.errstate(invalid="ignore"):
            post = ParticleSet(predicted.positions, predicted.log_weights + loglik)
        if not np.any(np.isfinite(post.log_weights)):
            return float("nan")
        post = post.normalized()
        d = post.dim
        cov = post.cov() + 1e-12 * np.eye(d)
        ess = post.ess()
        h = self.bandwidth_scale * (4.0 / ((d + 2.0) * ess)) ** (1.0 / (d + 4.0))
        chol = np.linalg.cholesky(cov)
        y = np.linalg.solve(chol, post.positions.T).T  # whitened: kernel h^2 I
        logp = isotropic_mixture_log_density(y, y, post.log_weights, h * h)
        logp -= float(np.sum(np.log(np.diag(chol))))
        w = post.weights()
        return float(-np.sum(w * logp))


@functools.lru_cache(maxsize=8)
def _hermite_nodes(order: int, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Tensor Gauss-Hermite nodes for N(0, I_d) ``(order^d, d)`` and their log-weights."""
    g, gw = np.polynomial.hermite_e.hermegauss(order)
    g = 0.5 * (g - g[::-1])  # exactly antisymmetric: node S-1-s is minus node s (_log_q_paired)
    mesh = np.meshgrid(*([g] * d), indexing="ij")
    wmesh = np.meshgrid(*([gw / gw.sum()] * d), indexing="ij")
    nodes = np.stack([m.ravel() for m in mesh], axis=1)
    log_w = np.log(np.prod(np.stack([m.ravel() for m in wmesh], axis=1), axis=1))
    nodes.setflags(write=False)
    log_w.setflags(write=False)
    return nodes, log_w


def _log_q_reference(
    means: np.ndarray, clw: np.ndarray, offs: np.ndarray, var: float, nsigma: float, pairs
) -> np.ndarray:
    """``log sum_k w_k exp(-|x_js - m_k|^2 / (2 var))`` (k, S) at every node ``x_js = m_j +
    offs_s``, over the components within ``nsigma`` sigma (pairs both ways, self included):
    the reference, one Gaussian per (source, destination, node)."""
    k, d = means.shape
    idx = np.arange(k)
    src = np.concatenate([idx, pairs[:, 0], pairs[:, 1]])
    dst = np.concatenate([idx, pairs[:, 1], pairs[:, 0]])
    delta = means[dst] - means[src]
    d2 = np.zeros((len(src), len(offs)))
    for axis in range(d):  # (a tiny trailing axis makes numpy's sum slow: loop over it)
        d2 += (delta[:, axis, None] + offs[None, :, axis]) ** 2
    shift = float(np.max(clw))
    arg = np.maximum((clw[src] - shift)[:, None] - (0.5 / var) * d2, EXP_CLIP)
    arg = np.where(d2 <= nsigma * nsigma * var, arg, -np.inf)  # the n-sigma truncation
    flat = (dst[:, None] * len(offs) + np.arange(len(offs))[None, :]).ravel()
    q = np.bincount(flat, weights=np.exp(arg).ravel(), minlength=k * len(offs))
    with np.errstate(divide="ignore"):
        return (np.log(q) + shift).reshape(k, len(offs))


def _paired_self_terms(
    clw: np.ndarray, offs: np.ndarray, var: float, nsigma: float
) -> tuple[float, np.ndarray, float, np.ndarray]:
    """What both paired kernels start from: the weight shift, the shifted weights, the squared
    truncation radius and each component's kernel at its own nodes (k, S)."""
    shift = float(np.max(clw))
    w = np.exp(clw - shift)
    r2 = nsigma * nsigma * var
    o2 = np.sum(offs * offs, axis=1)
    q = w[:, None] * np.where(o2 <= r2, np.exp((-0.5 / var) * o2), 0.0)[None, :]
    return shift, w, r2, q


def _log_q_paired_flat(
    means: np.ndarray, clw: np.ndarray, offs: np.ndarray, var: float, nsigma: float, pairs
) -> np.ndarray:
    """``_log_q_reference`` with half the work: the nodes are symmetric (node ``S-1-s`` is minus
    node ``s``), so the kernel from ``i`` to ``j``'s node ``s`` is the one from ``j`` to ``i``'s
    node ``S-1-s``; each pair's kernel is computed once and weighted by either end. Weights are
    at least ``exp(-40)`` of the largest and kernels at least ``exp(-nsigma^2 / 2)``: no
    subnormal products. Pair-major, one ``bincount`` over every (destination, node): the
    readable form of ``_log_q_paired``, which gives the same bits."""
    k, d = means.shape
    n_s = len(offs)
    shift, w, r2, q = _paired_self_terms(clw, offs, var, nsigma)
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        delta = means[j] - means[i]
        d2 = np.zeros((len(i), n_s))
        for axis in range(d):
            d2 += (delta[:, axis, None] + offs[None, :, axis]) ** 2
        ker = np.where(d2 <= r2, np.exp((-0.5 / var) * d2), 0.0)
        cols = np.arange(n_s)[None, :]
        flat = np.concatenate(
            [(j[:, None] * n_s + cols).ravel(), (i[:, None] * n_s + cols).ravel()]
        )
        weights = np.concatenate(
            [(w[i][:, None] * ker).ravel(), (w[j][:, None] * ker[:, ::-1]).ravel()]
        )
        q += np.bincount(flat, weights=weights, minlength=k * n_s).reshape(k, n_s)
    with np.errstate(divide="ignore"):
        return np.log(q) + shift


def _log_q_paired(
    means: np.ndarray, clw: np.ndarray, offs: np.ndarray, var: float, nsigma: float, pairs
) -> np.ndarray:
    """``_log_q_paired_flat`` node-major, bit for bit: the (node, pair) kernels are built in
    place, one row per node, and summed into each node's column by a ``bincount`` over the
    destinations, which adds every bin's terms in the flat form's order (the pairs' ``j`` ends,
    then their ``i`` ends) without the flat form's (pair, node) index arrays (search-phase
    clouds: 1300 components, 12 000 pairs, 9 nodes: 0.6 of the flat form's time or less)."""
    k, d = means.shape
    n_s = len(offs)
    shift, w, r2, q = _paired_self_terms(clw, offs, var, nsigma)
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        axes_k = means.T  # (d, k)
        d2 = None
        for axis in range(d):  # (S, P): 0 + the first square, as the flat form's zeros + it
            term = np.add(offs[:, axis, None], (axes_k[axis, j] - axes_k[axis, i])[None, :])
            np.square(term, out=term)
            d2 = term if d2 is None else np.add(d2, term, out=d2)
        ker = np.multiply(d2, -0.5 / var)
        np.exp(ker, out=ker)
        np.copyto(ker, 0.0, where=~(d2 <= r2))  # the n-sigma truncation (a NaN: none)
        dst = np.concatenate([j, i])
        w_i, w_j = w[i], w[j]
        for s in range(n_s):
            weights = np.concatenate([w_i * ker[s], w_j * ker[n_s - 1 - s]])
            q[:, s] += np.bincount(dst, weights=weights, minlength=k)
    with np.errstate(divide="ignore"):
        return np.log(q) + shift


def component_cubature(
    prev: ParticleSet,
    motion: MotionModel,
    dt: float,
    loglik_fn: LogLikFn,
    order: int = 3,
    nsigma: float = 4.0,
    max_terms: int = 400_000,
    kernel: str = "paired",
) -> float | None:
    """Entropy of (13) by Gauss-Hermite cubature of each mixture component: with components
    ``w_j N(m_j, s^2 I)`` of the motion model (``motion.components``),

        C = sum_j w_j sum_s o_s L(x_js),
        H = log C - sum_j sum_s (w_j o_s L(x_js) / C) log f(x_js),

    ``x_js = m_j + s u_s`` the ``order^d`` tensor Gauss-Hermite nodes ``u_s`` (degree 2 order - 1)
    and ``log f = log L + log sum_k w_k N(x; m_k, s^2 I)`` summed exactly over the components
    within ``nsigma`` sigma of each node (pairs from a KD-tree on the means). It is the
    Monte-Carlo-free counterpart of ``boers`` (the predicted particles are random draws from the
    same components) and cheap when components are spread out. None when the motion model has no
    ``components`` or the pair count would exceed ``max_terms``. ``kernel``: "paired" (each
    pair's kernel once, ``_log_q_paired``; "paired-flat", ``_log_q_paired_flat``, gives the same
    bits) or "reference" (``_log_q_reference``); they agree to rounding.
    """
    components = getattr(motion, "components", None)
    if components is None:
        return None
    means, clw, parent = components(prev.positions, dt)
    with np.errstate(invalid="ignore"):
        clw = clw + normalize_log_weights(prev.log_weights)[parent]
    keep = clw > np.max(clw) - 40.0  # weights below exp(-40) of the largest are dropped
    means, clw = means[keep], clw[keep]
    k, d = means.shape
    sigma = motion.sigma(dt)
    var = sigma * sigma
    unit, log_om = _hermite_nodes(order, d)
    offs = sigma * unit  # (S, d)
    reach = nsigma * sigma + float(np.max(np.linalg.norm(offs, axis=1)))
    pairs = cKDTree(means).query_pairs(reach, output_type="ndarray")
    if (k + 2 * len(pairs)) * len(offs) > max_terms:
        return None
    log_q_fn = {
        "paired": _log_q_paired,
        "paired-flat": _log_q_paired_flat,
        "reference": _log_q_reference,
    }[kernel]
    log_q = log_q_fn(means, clw, offs, var, nsigma, pairs).ravel()
    log_q = log_q - 0.5 * d * math.log(2.0 * math.pi * var)
    nodes = (means[:, None, :] + offs[None, :, :]).reshape(-1, d)
    ll = np.asarray(loglik_fn(nodes), float)
    with np.errstate(invalid="ignore"):
        a = (clw[:, None] + log_om[None, :]).ravel() + ll
    a = np.where(np.isnan(a), -np.inf, a)
    log_c = log_sum_exp(a)
    if not np.isfinite(log_c):
        return None
    w = np.exp(a - log_c)
    use = w > 0
    return float(log_c - np.sum(w[use] * (ll[use] + log_q[use])))


@dataclass(frozen=True)
class GridQuadrature:
    """Eq. (13) evaluated exactly (mixture sum and ``loglik_fn``) on a uniform grid covering the
    posterior's support, integrated by the trapezoid rule; where no such grid fits, Gauss-Hermite
    cubature of each mixture component (``component_cubature``).

    The support is the box around the particles whose posterior weight exceeds ``weight_floor``
    times the largest, padded by ``pad_sigmas`` motion sigmas (not by the particles' own spread,
    which means nothing when a few particles carry the weight). With the local scale
    ``s = min(motion sigma, max(smallest posterior standard deviation, min_scale * motion sigma))``
    the spacing is ``spacing[d-1] * s``, coarsened up to ``s`` when the grid would exceed
    ``max_nodes[d-1]``. For a Gaussian the trapezoid error at spacing ``h`` is about
    ``exp(-2 pi^2 s^2 / h^2)`` (< 1e-8 at h = s), so the error left is that of (13) itself. With
    an isotropic-Gaussian-mixture motion model the 2-D mixture uses the separable kernel
    (``isotropic_mixture_log_density_grid``), still exact. A spread cloud (search: a uniform
    prior thinned by no-detections) gets no grid: ``component_cubature`` (degree 5) then costs
    ~9 mixture evaluations per particle over its few neighbours. Without ``loglik_fn``, or when
    neither fits, the result is ``boers``.
    """

    spacing: tuple[float, float] = (0.25, 0.5)
    pad_sigmas: float = 3.0
    weight_floor: float = 1e-8
    min_scale: float = 0.25
    max_nodes: tuple[int, int] = (4000, 4096)

    def axes(
        self, predicted: ParticleSet, loglik: np.ndarray, motion: MotionModel, dt: float
    ) -> list[np.ndarray] | None:
        """Grid axes (one 1-D array per dimension), or None when no grid fits the budget."""
        with np.errstate(invalid="ignore"):
            lpost = normalize_log_weights(predicted.log_weights + loglik)
        post = ParticleSet(predicted.positions, lpost)
        keep = lpost >= np.max(lpost) + math.log(self.weight_floor)
        pts = predicted.positions[keep]
        d = post.dim
        eig = np.linalg.eigvalsh(np.atleast_2d(post.cov()))
        sm = motion.sigma(dt)
        # a degenerate set (a few particles carry the weight) says little about the width of (13):
        # never resolve finer than a quarter of the motion sigma on its word
        s = min(sm, max(math.sqrt(max(float(eig[0]), 0.0)), self.min_scale * sm))
        if not s > 0.0:
            return None
        pad = self.pad_sigmas * motion.sigma(dt)  # (13) spreads sigma beyond every old particle
        lo = pts.min(axis=0) - pad
        hi = pts.max(axis=0) + pad
        budget = self.max_nodes[min(d, 2) - 1]
        h = self.spacing[min(d, 2) - 1] * s
        if np.prod(np.ceil((hi - lo) / h) + 1) > budget:
            h = 1.05 * float(np.prod(hi - lo) / budget) ** (1.0 / d)
            if h > s:
                return None
        return [lo[k] + h * np.arange(int(np.ceil((hi[k] - lo[k]) / h)) + 1) for k in range(d)]

    def __call__(
        self,
        prev: ParticleSet,
        predicted: ParticleSet,
        loglik: np.ndarray,
        motion: MotionModel,
        dt: float,
        loglik_fn: LogLikFn | None = None,
    ) -> float:
        if loglik_fn is None or not np.any(np.isfinite(loglik)):
            return boers(prev, predicted, loglik, motion, dt)
        axes = self.axes(predicted, loglik, motion, dt)
        if axes is None:
            h = component_cubature(prev, motion, dt, loglik_fn)
            return boers(prev, predicted, loglik, motion, dt) if h is None else h
        mesh = np.meshgrid(*axes, indexing="ij")
        nodes = np.stack([m.ravel() for m in mesh], axis=1)
        lw_prev = normalize_log_weights(prev.log_weights)
        components = getattr(motion, "components", None)
        if components is not None and len(axes) == 2:
            means, clw, parent = components(prev.positions, dt)
            with np.errstate(invalid="ignore"):
                clw = clw + lw_prev[parent]
            prior = isotropic_mixture_log_density_grid(axes, means, clw, motion.variance(dt))
            prior = prior.ravel()
        else:
            prior = motion.mixture_log_density(nodes, prev.positions, lw_prev, dt)
        with np.errstate(invalid="ignore"):
            lf = np.asarray(loglik_fn(nodes), float) + prior
        lf = np.where(np.isnan(lf), -np.inf, lf)
        top = float(np.max(lf))
        if not np.isfinite(top):
            return boers(prev, predicted, loglik, motion, dt)
        rel = np.maximum(lf - top, -700.0)
        f = np.exp(rel)
        z = float(np.sum(f))
        cell = float(np.prod([a[1] - a[0] if len(a) > 1 else 1.0 for a in axes]))
        return float(-np.sum(f * rel) / z + math.log(z * cell))


ESTIMATORS: dict[str, EntropyEstimator] = {
    "quadrature": GridQuadrature(),
    "piecewise-linear": piecewise_linear,
    "boers": boers,
    "kde": KernelDensity(),
}
DEFAULT_ESTIMATOR = "quadrature"


def get_estimator(name: str = DEFAULT_ESTIMATOR) -> EntropyEstimator:
    """The registered estimator ``name`` (ValueError naming the known ones otherwise)."""
    try:
        return ESTIMATORS[name]
    except KeyError:
        raise ValueError(
            f"unknown entropy estimator {name!r} (known: {', '.join(ESTIMATORS)})"
        ) from None
