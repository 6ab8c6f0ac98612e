"""Target motion models: a sampler and the transition density ``p(x_k | x_{k-1})`` of eq. (13)-(14).

Both models here are, for each old particle, a mixture of one or two isotropic Gaussians with the
covariance ``Sigma(dt) = q dt I`` (a Brownian random walk: the variance grows linearly with the step
length, so a 0.5 s step has half the variance of a 1 s step).

Table 2's ``Sigma = diag(V_t Delta, V_t Delta)`` (V_t = 5 m/s, Delta = 1 s) has entries in metres,
which cannot be a covariance; we read the entry as the variance per step in m^2, i.e. a diffusion
rate ``q = V_t * 1 m = 5 m^2/s`` (standard deviation sqrt(5) = 2.24 m per 1 s step). The rate is
the config key ``random_var_m2_per_s``; the other reading (standard deviation V_t Delta = 5 m per
step) is ``random_var_m2_per_s = 25`` at Delta = 1 s.

The mixture sum ``sum_j w_j p(x_i | x_j)`` is provided exactly (dense, the reference) and truncated
at ``nsigma >= 4`` standard deviations with a KD-tree (the fast path at large N); exponent arguments
are clipped at -700 because numpy's exp is ~10x slower below about -745.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy.spatial import cKDTree

from infotrack.roads import RoadNetwork

EXP_CLIP = -700.0
DENSE_MAX_PAIRS = 50_000  # "auto" may use the truncated path above this many (point, comp.) pairs
TRUNCATE_MAX_FRACTION = 0.3  # ... when at most this fraction of the pairs is within reach
GRID_FACTOR_FLOOR = -230.0  # separable grid path: smaller kernel/weight factors are dropped
DENSE_CHUNK_PAIRS = 1_000_000  # the dense path works on row blocks of at most this many pairs
_JUMPING_BIT_GENERATORS = (np.random.PCG64, np.random.PCG64DXSM)  # one 64-bit step per double


@runtime_checkable
class MotionModel(Protocol):
    """What the filter, the entropy estimators and the planner need of a motion model."""

    dim: int

    def sample(self, positions: np.ndarray, dt: float, rng: np.random.Generator) -> np.ndarray: ...

    def log_density(self, x_new: np.ndarray, x_old: np.ndarray, dt: float) -> np.ndarray: ...

    def mixture_log_density(
        self,
        x_new: np.ndarray,
        x_old: np.ndarray,
        log_w_old: np.ndarray,
        dt: float,
        method: str = "auto",
    ) -> np.ndarray: ...

    def sigma(self, dt: float) -> float: ...

    def radius(self, dt: float) -> float: ...


def _log_kernel_const(dim: int, var: float) -> float:
    return -0.5 * dim * math.log(2.0 * math.pi * var)


class IsotropicMixtureMotion:
    """Base: each old particle moves to a small Gaussian mixture with covariance ``q dt I``.

    Subclasses give ``components(x_old, dt) -> (means (K, d), log_w (K,), parent (K,))`` with the
    component log-weights of each parent summing to 0 in linear space.
    """

    dim: int = 2
    nsigma_truncate: float = 4.0

    def __init__(self, var_per_s: float, dim: int) -> None:
        if not (var_per_s > 0.0 and math.isfinite(var_per_s)):
            raise ValueError(f"motion variance rate must be > 0, got {var_per_s}")
        self.var_per_s = float(var_per_s)
        self.dim = int(dim)

    # -- model-specific ------------------------------------------------------------------------
    def components(self, x_old: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def samples_through_components(self) -> bool:
        """Whether ``sample`` asks ``components`` (so that ``ComponentsMemo`` serves it)."""
        return True

    # -- shared ----------------------------------------------------------------------------------
    def variance(self, dt: float) -> float:
        """Per-axis variance of one step of length ``dt`` seconds (m^2)."""
        if not dt > 0.0:
            raise ValueError(f"time step must be > 0, got {dt}")
        return self.var_per_s * dt

    def sigma(self, dt: float) -> float:
        """Per-axis standard deviation of one step (m)."""
        return math.sqrt(self.variance(dt))

    def radius(self, dt: float) -> float:
        """3-sigma reach of the random part of one step (where the paper puts virtual particles)."""
        return 3.0 * self.sigma(dt)

    def sample(self, positions: np.ndarray, dt: float, rng: np.random.Generator) -> np.ndarray:
        """Draw ``x_k ~ p(. | x_{k-1})`` for each row of ``positions (N, d)``.

        Where every parent has exactly one component (off-road or one-way road motion) the
        component choice is skipped; the generator is advanced past the uniforms the general
        sampler (``sample_reference``) would draw, so both give the same draws."""
        x = np.asarray(positions, float).reshape(-1, self.dim)
        n = len(x)
        means, log_w, parent = self.components(x, dt)
        if len(parent) != n:
            return self._sample_components(means, log_w, parent, n, dt, rng)
        skip_uniforms(rng, n)
        if not np.array_equal(parent, np.arange(n)):
            means = means[np.argsort(parent)]
        out = rng.standard_normal((n, self.dim))
        out *= self.sigma(dt)
        out += means
        return out

    def sample_reference(
        self, positions: np.ndarray, dt: float, rng: np.random.Generator
    ) -> np.ndarray:
        """The general mixture sampler: one uniform per particle picks its component (walking
        the parent's cumulative component weights), then the Gaussian step; ``sample``'s
        reference."""
        x = np.asarray(positions, float).reshape(-1, self.dim)
        means, log_w, parent = self.components(x, dt)
        return self._sample_components(means, log_w, parent, len(x), dt, rng)

    def _sample_components(
        self,
        means: np.ndarray,
        log_w: np.ndarray,
        parent: np.ndarray,
        n: int,
        dt: float,
        rng: np.random.Generator,
    ) -> np.ndarray:
        w = np.exp(log_w)
        u = rng.random(n)
        chosen = _kth_of_parent(parent, 0, n)
        acc = w[chosen]
        k = 1
        while True:  # walk each parent's cumulative component weights (at most a few)
            kth = _kth_of_parent(parent, k, n)
            has = kth >= 0
            if not np.any(has):
                break
            move = has & (u >= acc)
            chosen[move] = kth[move]
            acc[has] += w[kth[has]]
            k += 1
        return means[chosen] + self.sigma(dt) * rng.standard_normal((n, self.dim))

    def log_density(self, x_new: np.ndarray, x_old: np.ndarray, dt: float) -> np.ndarray:
        """Exact dense ``log p(x_new[m] | x_old[n])`` as an ``(M, N)`` array (reference path)."""
        xn = np.asarray(x_new, float).reshape(-1, self.dim)
        xo = np.asarray(x_old, float).reshape(-1, self.dim)
        means, log_w, parent = self.components(xo, dt)
        var = self.variance(dt)
        d2 = np.sum((xn[:, None, :] - means[None, :, :]) ** 2, axis=2)
        comp = log_w[None, :] - 0.5 * d2 / var + _log_kernel_const(self.dim, var)
        out = np.full((len(xn), len(xo)), -np.inf)
        k = 0
        while True:  # parents have at most a few components: combine them with logaddexp
            kth = _kth_of_parent(parent, k, len(xo))
            sel = kth >= 0
            if not np.any(sel):
                return out
            out[:, sel] = np.logaddexp(out[:, sel], comp[:, kth[sel]])
            k += 1

    def mixture_log_density(
        self,
        x_new: np.ndarray,
        x_old: np.ndarray,
        log_w_old: np.ndarray,
        dt: float,
        method: str = "auto",
    ) -> np.ndarray:
        """``log sum_j w_j p(x_new | x_old[j])`` at each of ``M`` points, ``w = exp(log_w_old)``
        (not renormalised here).

        ``method``: "exact" (dense, every pair), "truncated" (only pairs within ``nsigma_truncate``
        sigma, found with a KD-tree; points with no such neighbour fall back to the exact sum), or
        "auto" (truncated when there are more than ``DENSE_MAX_PAIRS`` pairs and the bounding boxes
        say at most ``TRUNCATE_MAX_FRACTION`` of them are within reach, else exact).
        """
        xn = np.asarray(x_new, float).reshape(-1, self.dim)
        xo = np.asarray(x_old, float).reshape(-1, self.dim)
        lw = np.asarray(log_w_old, float).reshape(-1)
        means, log_w, parent = self.components(xo, dt)
        with np.errstate(invalid="ignore"):
            clw = log_w + lw[parent]
        return isotropic_mixture_log_density(
            xn, means, clw, self.variance(dt), method, self.nsigma_truncate
        )


def skip_uniforms(rng: np.random.Generator, n: int) -> None:
    """Move ``rng`` on exactly as ``rng.random(n)`` would, without making the numbers: PCG64 and
    PCG64DXSM (numpy's default) spend one 64-bit step per double and can jump ahead; other bit
    generators draw and discard."""
    bit = rng.bit_generator
    if isinstance(bit, _JUMPING_BIT_GENERATORS):
        bit.advance(n)
    else:
        rng.random(n)


def _kth_of_parent(parent: np.ndarray, k: int, n: int) -> np.ndarray:
    """Index of the k-th component of each of ``n`` parents (``-1`` where a parent has fewer)."""
    out = np.full(n, -1)
    order = np.argsort(parent, kind="stable")
    sp = parent[order]
    start = np.searchsorted(sp, np.arange(n), side="left")
    count = np.bincount(parent, minlength=n)
    has = count > k
    out[has] = order[start[has] + k]
    return out


def isotropic_mixture_log_density(
    x: np.ndarray,
    means: np.ndarray,
    log_w: np.ndarray,
    var: float,
    method: str = "auto",
    nsigma: float = 4.0,
) -> np.ndarray:
    """``log sum_j exp(log_w[j]) N(x; means[j], var I)`` at each row of ``x (M, d)``."""
    x = np.asarray(x, float)
    keep = np.isfinite(log_w)
    means, log_w = np.asarray(means, float)[keep], np.asarray(log_w, float)[keep]
    if len(means) == 0 or len(x) == 0:
        return np.full(len(x), -np.inf)
    if method == "auto":
        method = _auto_method(x, means, nsigma * math.sqrt(var))
    if method == "exact":
        rows = max(1, DENSE_CHUNK_PAIRS // len(means))
        if len(x) <= rows:
            return _dense_mixture(x, means, log_w, var)
        return np.concatenate(
            [_dense_mixture(x[i : i + rows], means, log_w, var) for i in range(0, len(x), rows)]
        )
    if method != "truncated":
        raise ValueError(f"unknown mixture method {method!r}")
    return _truncated_mixture(x, means, log_w, var, nsigma)


def _auto_method(x: np.ndarray, means: np.ndarray, reach: float) -> str:
    """ "truncated" when many pairs and (by bounding boxes) few of them are within ``reach``."""
    if len(x) * len(means) <= DENSE_MAX_PAIRS:
        return "exact"
    lo = np.minimum(x.min(axis=0), means.min(axis=0))
    hi = np.maximum(x.max(axis=0), means.max(axis=0))
    frac = float(np.prod(np.minimum(1.0, 2.0 * reach / np.maximum(hi - lo, 1e-300))))
    return "truncated" if frac <= TRUNCATE_MAX_FRACTION else "exact"


def isotropic_mixture_log_density_grid(
    axes: list[np.ndarray], means: np.ndarray, log_w: np.ndarray, var: float
) -> np.ndarray:
    """The same mixture on the tensor grid ``axes`` (1-D arrays, one per dimension), exactly, via
    the separable kernel: in 2-D ``q = G_1 diag(w) G_2^T`` with ``G_k[a, j] = g(axes_k[a] - m_jk)``,
    which costs ``(n_1 + n_2) N`` exponentials instead of ``n_1 n_2 N``. Returns shape
    ``(len(axes[0]), ...)``."""
    keep = np.isfinite(log_w)
    means, log_w = np.asarray(means, float)[keep], np.asarray(log_w, float)[keep]
    shape = tuple(len(a) for a in axes)
    if len(means) == 0:
        return np.full(shape, -np.inf)
    if len(axes) == 1:
        return isotropic_mixture_log_density(axes[0][:, None], means, log_w, var, "exact")
    if len(axes) != 2:
        raise ValueError("grid mixture supports 1-D and 2-D")
    shift = float(np.max(log_w))
    # factors below exp(-230) are set to 0 so that no product of three factors is subnormal
    # (subnormal arithmetic makes the matrix product ~50x slower); they are < 1e-100 of the peak
    rel = log_w - shift
    use = rel > GRID_FACTOR_FLOOR
    means, w = means[use], np.exp(rel[use])
    g = []
    for k, a in enumerate(axes):
        arg = (-0.5 / var) * (a[:, None] - means[None, :, k]) ** 2
        g.append(np.where(arg > GRID_FACTOR_FLOOR, np.exp(np.maximum(arg, EXP_CLIP)), 0.0))
    q = (g[0] * w[None, :]) @ g[1].T
    with np.errstate(divide="ignore"):
        return np.log(q) + shift + _log_kernel_const(2, var)


def _dense_mixture(xn: np.ndarray, means: np.ndarray, clw: np.ndarray, var: float) -> np.ndarray:
    """Exact mixture log-density over all pairs, built in place on one ``(M, K)`` array:
    ``arg = log w_j - |x - m_j|^2 / (2 var)`` (shifted by the largest ``log w``) from one matrix
    product; rows whose every term underflows are redone with their own maximum."""
    centre = means.mean(axis=0)
    a = xn - centre
    b = means - centre
    shift = float(np.max(clw))
    inv = 1.0 / var
    arg = a @ (b.T * inv)
    arg -= (0.5 * inv) * np.sum(a * a, axis=1)[:, None]
    arg -= ((0.5 * inv) * np.sum(b * b, axis=1) - (clw - shift))[None, :]
    np.minimum(arg, 0.0, out=arg)  # rounding can make |x - m|^2 slightly negative
    np.maximum(arg, EXP_CLIP, out=arg)
    s = np.exp(arg, out=arg).sum(axis=1)
    out = np.log(s, where=s > 0.0, out=np.full(len(xn), -np.inf))
    low = s < 1e-290
    if np.any(low):  # far from every component: exact with a per-row shift
        d2 = np.sum((a[low][:, None, :] - b[None, :, :]) ** 2, axis=2)
        la = (clw - shift)[None, :] - (0.5 * inv) * d2
        m = la.max(axis=1)
        out[low] = m + np.log(np.sum(np.exp(np.maximum(la - m[:, None], EXP_CLIP)), axis=1))
    return out + shift + _log_kernel_const(xn.shape[1], var)


def _truncated_mixture(
    xn: np.ndarray, means: np.ndarray, clw: np.ndarray, var: float, nsigma: float
) -> np.ndarray:
    """Mixture log-density over neighbours within ``nsigma`` sigma only (KD-tree pairs)."""
    r = nsigma * math.sqrt(var)
    pairs = cKDTree(xn).sparse_distance_matrix(cKDTree(means), r, output_type="ndarray")
    rows, cols, dist = pairs["i"], pairs["j"], pairs["v"]
    shift = float(np.max(clw))
    arg = np.maximum(clw[cols] - shift - (0.5 / var) * dist * dist, EXP_CLIP)
    s = np.bincount(rows, weights=np.exp(arg), minlength=len(xn))
    out = np.full(len(xn), -np.inf)
    ok = s > np.exp(EXP_CLIP) * 1e3
    out[ok] = np.log(s[ok]) + shift + _log_kernel_const(xn.shape[1], var)
    if np.any(~ok):  # nothing within reach (or only vanishing weights): exact for those points
        out[~ok] = _dense_mixture(xn[~ok], means, clw, var)
    return out


class RandomWalk(IsotropicMixtureMotion):
    """``x_k = x_{k-1} + w``, ``w ~ N(0, q dt I)``; give ``var_per_s`` (q, m^2/s) or
    ``var_per_step`` with its ``step_s`` (the variance of one step of that length)."""

    def __init__(
        self,
        var_per_step: float | None = None,
        *,
        var_per_s: float | None = None,
        step_s: float = 1.0,
        dim: int = 2,
    ) -> None:
        if (var_per_step is None) == (var_per_s is None):
            raise ValueError("give exactly one of var_per_step and var_per_s")
        q = var_per_s if var_per_s is not None else float(var_per_step) / float(step_s)
        super().__init__(float(q), dim)

    def components(self, x_old: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(x_old, float).reshape(-1, self.dim)
        return x, np.zeros(len(x)), np.arange(len(x))

    def samples_through_components(self) -> bool:
        """False unless a subclass gives the walk other means (a drift): then ``sample`` is the
        mixture sampler of the base class."""
        return type(self).components is not RandomWalk.components

    def sample(self, positions: np.ndarray, dt: float, rng: np.random.Generator) -> np.ndarray:
        """``x + sigma * noise``: the same draws as the general sampler (``sample_reference``),
        which spends one uniform per particle on choosing its only component."""
        if self.samples_through_components():
            return IsotropicMixtureMotion.sample(self, positions, dt, rng)
        x = np.asarray(positions, float).reshape(-1, self.dim)
        skip_uniforms(rng, len(x))
        out = rng.standard_normal(x.shape)
        out *= self.sigma(dt)
        out += x  # x + sigma * noise, in place: the same roundings, one array fewer
        return out


class RoadMotion(IsotropicMixtureMotion):
    """Terrain-dependent motion, eq. (16), on a ``RoadNetwork`` (2-D, north/east metres).

    Within ``network.capture_m`` of a road the mean of the next position is the nominal along-road
    point ``network.advance(x, v_nom dt, sign)``; a "both"-direction road gives an equal
    two-component mixture (sign +1 and -1). Off road the mean is ``x``. The random part is
    ``N(0, q dt I)`` in both cases (see the module docstring for Table 2's Sigma).
    """

    def __init__(self, network: RoadNetwork, v_nom_mps: float, var_per_s: float) -> None:
        super().__init__(var_per_s, 2)
        if not v_nom_mps >= 0.0:
            raise ValueError(f"nominal speed must be >= 0, got {v_nom_mps}")
        self.network = network
        self.v_nom_mps = float(v_nom_mps)

    def components(self, x_old: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(x_old, float).reshape(-1, 2)
        n = len(x)
        idx = np.arange(n)
        if len(self.network) == 0 or self.v_nom_mps == 0.0:
            return x, np.zeros(n), idx
        step = self.v_nom_mps * dt
        arc = self.network.arc_position(x)  # one nearest-road search serves both directions
        road, _, dist = arc
        on = dist <= self.network.capture_m
        sgn = self.network.direction_sign(road)
        fwd, _ = self.network.advance(x, step, 1.0, arc)
        bwd, _ = self.network.advance(x, step, -1.0, arc)
        first = np.where((on & (sgn < 0))[:, None], bwd, np.where(on[:, None], fwd, x))
        both = on & (sgn == 0)
        w_first = np.where(both, math.log(0.5), 0.0)
        means = np.vstack([first, bwd[both]])
        log_w = np.concatenate([w_first, np.full(int(both.sum()), math.log(0.5))])
        parent = np.concatenate([idx, idx[both]])
        return means, log_w, parent


class ComponentsMemo:
    """The motion model with ``components(x, dt)`` remembered for the last particle array.

    The planner's fast loop needs the components of each step's particles twice, to sample the
    next step (``sample`` calls ``self.components``) and for the mixture, and the filter needs them
    to predict and again for the entropy of eq. (13); for road motion they cost a road projection
    each. Arrays are recognised by their memory (data pointer, shape, strides; the
    array is kept referenced so the memory cannot be reused) and ``dt``; the loop never writes
    to them. Everything else is the wrapped model's.
    """

    def __init__(self, motion: Any) -> None:
        self._motion = motion
        self._key: tuple | None = None
        self._held: np.ndarray | None = None
        self._value: Any = None

    @staticmethod
    def wrap(motion: Any) -> Any:
        """The memo when ``motion`` samples through its own ``components``, else ``motion``
        (a plain random walk's components are its particles: nothing to remember)."""
        if isinstance(motion, IsotropicMixtureMotion) and motion.samples_through_components():
            return ComponentsMemo(motion)
        return motion

    def __getattr__(self, name: str) -> Any:
        return getattr(self._motion, name)

    def components(self, x_old: np.ndarray, dt: float) -> Any:
        x = np.asarray(x_old, float)
        key = (x.__array_interface__["data"][0], x.shape, x.strides, float(dt))
        if key != self._key:
            self._value = self._motion.components(x, dt)
            self._key, self._held = key, x
        return self._value

    def sample(self, positions: np.ndarray, dt: float, rng: np.random.Generator) -> np.ndarray:
        if not self._motion.samples_through_components():
            return self._motion.sample(positions, dt, rng)
        return type(self._motion).sample(self, positions, dt, rng)
