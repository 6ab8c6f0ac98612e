"""Receding-horizon entropy planner: eqs. (4) and (10), Algorithm 1.

Candidates: ``N_u`` turn rates uniformly over ``[-u_max, u_max]``, each held for ``N_c`` steps of
``dt`` over a horizon of ``T`` steps (``N_u ** ceil(T / N_c)`` sequences, searched exhaustively as
in the paper). Each candidate's cost ``J = sum_i H(p(X_{k+i} | z_1..z_k, Z_{k+1}..Z_{k+i}))`` is
estimated by the mean over ``N_s`` sampled observation sequences (eq. 10), with the 3-sigma bound
``3 sigma_N / sqrt(N_s - 1)`` of section III-A; the planner also reports each candidate's
probability of detection (the fraction of sampled sequences with at least one detection).

Two modes compute the same estimator:

- ``faithful``: Algorithm 1 to the letter, one simulated filter per candidate and sample:
  predict, sample z (eq. 11), update, entropy (eqs. 13-14, ``tracking.entropy.piecewise_linear``),
  resample, every step.
- ``fast`` (default): the particles are propagated once per horizon step and shared by every
  candidate and sample (common random numbers: the same particle noise and the same observation
  uniforms for all candidates, which also shrinks the noise of cost differences); the filter keeps
  weights instead of resampling inside the horizon; each step has one triangulation, one mixture sum
  ``sum_j w_j p(x_i | x_j)`` as a matrix product for all weight columns, and all entropies as
  one array operation. Columns that are provably identical (candidates sharing a control prefix,
  samples that saw nothing from the same parent) are computed once. ``mixture="float32"``
  (default) takes the dense mixture's kernel and product in float32 (``_dense_mixture32``: the
  step entropies agree with ``mixture="exact"``, the float64 reference, to ~1e-7 nats); on large
  clouds its blocks of (points, components) that are all beyond the clip are skipped, and with
  ``binned=True`` (default) a large compact cloud's mixture is the grid sum of
  ``planning.grid_mixture`` when its cost model says so (absolute error <= 1.1e-5 of the column
  weight; plan entropies within 1e-6 nats of the exact path in the tests). BLAS runs on
  ``blas_threads`` threads (1) during the evaluation when threadpoolctl is installed.

``tie_break="distance"``: when candidates cannot be told apart from the best (the mean of their
paired cost difference over the same sampled sequences is within its 3-sigma bound), choose among
those the one ending nearest the predicted target mean at the end
of the horizon. Without it a target beyond the horizon's reach makes every candidate cost the
same and the choice is noise (the finite horizon's myopia); with it the plane closes in until the
entropy costs differ. ``tie_break="intercept"`` ranks the tied candidates by a cost-to-go instead:
how many steps a base policy flown from each candidate's end state needs to bring the predicted
target into the footprint (``planning.terminal``, a rollout heuristic), then by the distance. After
an overflight, when the target is behind the aircraft and out of every candidate's reach, it turns
back at once instead of flying on toward where the target will be. ``none`` (default) is the
paper's plain argmin.

``adaptive``: draw further batches of samples until the best candidate's 3-sigma interval
separates from the runner-up's or ``max_samples`` is reached (end of section III-A).

Pure: no I/O; randomness comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree

from camera.geometry import Pose
from companion.planning.grid_mixture import grid_cost, grid_mixture
from companion.planning.pl_entropy import entropy_columns, triangulate
from companion.planning.platform import CoordinatedTurn, PlatformState, Rollout
from companion.planning.terminal import predicted_track, time_to_view
from companion.tracking.camera_sensor import N_UNIFORMS, CameraSensor
from companion.tracking.entropy import piecewise_linear
from companion.tracking.motion import ComponentsMemo
from companion.tracking.particles import ParticleSet, normalize_log_weights
from companion.tracking.resampling import systematic

try:  # optional compiled kernel exponents (the ``fast`` extra); the numpy version is the reference
    import numba
except ImportError:  # pragma: no cover
    numba = None

try:  # optional (the ``fast`` extra): BLAS threads limited inside the fast evaluation
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover
    ThreadpoolController = None
_THREADPOOLS: list = []  # the controller, made on first use (after numpy's BLAS is loaded)

MODES = ("fast", "faithful")
TIE_BREAKS = ("none", "distance", "intercept")
MIXTURES = ("float32", "exact")
TRUNCATE_SIGMAS = 6.0  # mixture terms beyond 6 sigma (< 2e-8 of the peak) are dropped
EXP_FLOOR = -80.0  # weight terms below exp(-80) relative to the largest are 0
KERNEL_EXP_CLIP = -700.0  # as tracking.motion.EXP_CLIP
DENSE_BLOCK = 1 << 20  # kernel entries per row block of the dense mixture
DENSE32_BLOCK = 1 << 23  # float32 kernel entries per row block (32 MB): few BLAS calls, as each
#   threaded call waits for its slowest thread (2-4x slower plans on a loaded 2-core machine)
SMALL_PRODUCT = 1 << 26  # float32 products with fewer multiply-adds are compiled loops, not BLAS:
#   a threaded BLAS call leaves its worker threads spinning, which halves a loaded machine's speed
F32_EXP_CLIP = -43.0  # float32 kernel terms below exp(-43) of their row's largest are 0 ...
F32_WEIGHT_FLOOR = -43.0  # ... and weights below exp(-43) of their column's largest: products stay
#   above exp(-86) > 1.2e-38, the smallest normal float32 (subnormals make the product ~100x slower)
NEAREST_BY_TREE = 256  # components from which each row's nearest is found by KD-tree (one pass)
PRUNE_BLOCK = 256  # points / components per block of the pruned float32 product
PRUNE_MIN_PAIRS = 1 << 20  # pruned product from this many (point, component) pairs
BINNED_PAIR_COST = 70.0  # _binned_is_cheaper's cost model (multiply-add equivalents)
BINNED_MAC_COST = 6.0
BINNED_MIN_PAIRS = 1 << 22  # (point, component) pairs from which the binned sum may be chosen
SPARSE_PAIR_SHARE = 0.1  # sparse mixture when fewer than this share of pairs are in reach


@dataclass(frozen=True)
class RhcConfig:
    """Planner settings (the paper's Simulation 4: N_u = 5, N_c = 3, T = 6, dt = 1 s)."""

    n_u: int = 5
    n_c: int = 3
    horizon_steps: int = 6
    dt_s: float = 1.0
    n_samples: int = 20
    mode: str = "fast"
    adaptive: bool = False
    max_samples: int = 100
    sample_batch: int = 10
    tie_break: str = "none"
    terminal_horizon_s: float = 40.0  # how far the "intercept" tie-break's base policy looks
    mixture: str = "float32"
    # BLAS threads during the fast evaluation (threadpoolctl, the ``fast`` extra; None: leave the
    # library's own): threaded calls leave spinning workers that halve a loaded 2-core machine
    blas_threads: int | None = 1
    # with mixture="float32": the binned (grid) mixture of ``planning.grid_mixture`` for compact
    # clouds, where its cost model says it is cheaper than the dense sum (approximate: see there)
    binned: bool = True

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.n_u < 1 or self.n_c < 1 or self.horizon_steps < 1:
            raise ValueError("n_u, n_c and horizon_steps must be >= 1")
        if self.n_samples < 2:
            raise ValueError("n_samples must be >= 2 (the bound needs sigma_N / sqrt(N_s - 1))")
        if not self.dt_s > 0.0:
            raise ValueError("dt_s must be > 0")
        if self.tie_break not in TIE_BREAKS:
            raise ValueError(f"tie_break must be one of {TIE_BREAKS}, got {self.tie_break!r}")
        if self.mixture not in MIXTURES:
            raise ValueError(f"mixture must be one of {MIXTURES}, got {self.mixture!r}")
        if self.blas_threads is not None and self.blas_threads < 1:
            raise ValueError(f"blas_threads must be >= 1 or None, got {self.blas_threads!r}")


def candidate_controls(u_max: float, n_u: int, n_c: int, horizon_steps: int) -> np.ndarray:
    """All control sequences (C, T): ``n_u`` rates over [-u_max, u_max], each held ``n_c`` steps."""
    rates = np.linspace(-u_max, u_max, n_u) if n_u > 1 else np.zeros(1)
    blocks = math.ceil(horizon_steps / n_c)
    seqs = np.array(list(itertools.product(rates, repeat=blocks)), float).reshape(-1, blocks)
    return np.repeat(seqs, n_c, axis=1)[:, :horizon_steps]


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


@dataclass(frozen=True)
class Plan:
    """The planner's answer: the chosen sequence plus every candidate's statistics."""

    controls: np.ndarray  # (C, T) candidates
    best: int
    cost_mean: np.ndarray  # (C,)
    cost_bound: np.ndarray  # (C,) 3-sigma bound of the mean (3 sigma_N / sqrt(N_s - 1))
    p_detect: np.ndarray  # (C,)
    step_entropy_mean: np.ndarray  # (C, T) predicted expected entropy per step
    n_samples: int
    rollout: Rollout

    @property
    def sequence(self) -> np.ndarray:
        """The chosen control sequence (T,)."""
        return self.controls[self.best]

    @property
    def u(self) -> float:
        """The first control of the chosen sequence (applied, then re-planned)."""
        return float(self.controls[self.best, 0])

    def summary(self) -> dict[str, Any]:
        return {
            "best": self.best,
            "sequence": self.sequence.tolist(),
            "cost_mean": self.cost_mean.tolist(),
            "cost_bound": self.cost_bound.tolist(),
            "p_detect": self.p_detect.tolist(),
            "n_samples": self.n_samples,
        }


def cost_statistics(costs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (C,) and 3-sigma bound (C,) of sampled costs (C, S): 3 sigma_N / sqrt(N_s - 1) with
    sigma_N the (population) standard deviation of the sample set (section III-A)."""
    s = costs.shape[1]
    return costs.mean(axis=1), 3.0 * costs.std(axis=1) / math.sqrt(max(s - 1, 1))


def poses_of(rollout: Rollout) -> list[list[Pose]]:
    """Camera poses (C x T) along a rollout: level pitch, the bank of the step's turn rate."""
    c, t = rollout.north.shape
    return [
        [
            Pose(
                np.array([rollout.north[i, k], rollout.east[i, k], -rollout.altitude_m]),
                rollout.roll[i, k],
                0.0,
                rollout.yaw[i, k],
            )
            for k in range(t)
        ]
        for i in range(c)
    ]


class RecedingHorizonPlanner:
    """Exhaustive receding-horizon search over held turn-rate sequences (eq. 4)."""

    def __init__(
        self,
        platform: CoordinatedTurn,
        motion: Any,
        sensor: CameraSensor,
        config: RhcConfig | None = None,
    ) -> None:
        self.platform = platform
        self.motion = motion
        self.sensor = sensor
        self.config = config or RhcConfig()
        c = self.config
        self.candidates = candidate_controls(platform.u_max, c.n_u, c.n_c, c.horizon_steps)
        self._estimator = piecewise_linear  # the paper's estimator; fast mode batches the same

    # -- public ------------------------------------------------------------------------------
    def plan(
        self,
        state: PlatformState,
        positions: np.ndarray,
        log_weights: np.ndarray,
        rng: np.random.Generator,
    ) -> Plan:
        """Evaluate every candidate from the current filter (positions (N, 2), log-weights (N,))
        and return the minimum-expected-entropy sequence with the statistics of all."""
        cfg = self.config
        controls = self.candidates
        ev = self.evaluate(state, positions, log_weights, controls, rng, cfg.n_samples)
        if cfg.adaptive:
            while ev.costs.shape[1] < cfg.max_samples and not _separated(ev.costs):
                more = min(cfg.sample_batch, cfg.max_samples - ev.costs.shape[1])
                if more < 2:
                    break
                ev = ev.concat(self.evaluate(state, positions, log_weights, controls, rng, more))
        mean, bound = cost_statistics(ev.costs)
        best = int(np.argmin(mean))
        rollout = self.platform.rollout(state, controls, cfg.dt_s)
        if cfg.tie_break != "none":
            # paired differences over the same sampled sequences (common random numbers)
            diff = ev.costs - ev.costs[best]
            d_mean, d_bound = cost_statistics(diff)
            tied = d_mean <= d_bound
            if np.count_nonzero(tied) > 1:
                best = self._break_tie(state, positions, log_weights, rollout, tied, rng)
        return Plan(
            controls,
            best,
            mean,
            bound,
            ev.detected.mean(axis=1),
            ev.step_entropy.mean(axis=1),
            ev.costs.shape[1],
            rollout,
        )

    def predicted_mean(
        self, positions: np.ndarray, log_weights: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """The filter mean predicted to the end of the horizon (no observations)."""
        x = np.asarray(positions, float).reshape(-1, 2)
        for _ in range(self.config.horizon_steps):
            x = self.motion.sample(x, self.config.dt_s, rng)
        return np.exp(normalize_log_weights(np.asarray(log_weights, float))) @ x

    def _break_tie(
        self,
        state: PlatformState,
        positions: np.ndarray,
        log_weights: np.ndarray,
        rollout: Rollout,
        tied: np.ndarray,
        rng: np.random.Generator,
    ) -> int:
        """Among ``tied`` candidates: "distance", the one ending nearest the predicted target
        mean; "intercept", the one from whose end the base policy of ``planning.terminal`` sees
        the predicted target soonest (then nearest)."""
        cfg = self.config
        ti = np.flatnonzero(tied)
        end = np.stack([rollout.north[ti, -1], rollout.east[ti, -1]], axis=1)
        if cfg.tie_break == "distance":
            aim = self.predicted_mean(positions, log_weights, rng)
            return int(ti[np.argmin(np.linalg.norm(end - aim, axis=1))])
        track = predicted_track(
            self.motion,
            positions,
            log_weights,
            cfg.dt_s,
            cfg.horizon_steps,
            math.ceil(cfg.terminal_horizon_s / cfg.dt_s),
            rng,
        )
        seconds = time_to_view(
            self.sensor.camera,
            rollout.north[ti, -1],
            rollout.east[ti, -1],
            rollout.yaw[ti, -1],
            state.speed_mps,
            state.altitude_m,
            track,
            cfg.dt_s,
            self.platform.u_max,
        )
        aim = track[0]
        order = np.lexsort((np.linalg.norm(end - aim, axis=1), seconds))
        return int(ti[order[0]])

    def evaluate(
        self,
        state: PlatformState,
        positions: np.ndarray,
        log_weights: np.ndarray,
        controls: np.ndarray,
        rng: np.random.Generator,
        n_samples: int,
    ) -> Evaluation:
        """Sampled horizon costs of the control sequences ``controls`` (C, T)."""
        controls = self.platform.clip(np.atleast_2d(controls))
        x0 = np.asarray(positions, float).reshape(-1, 2)
        lw0 = normalize_log_weights(np.asarray(log_weights, float))
        rollout = self.platform.rollout(state, controls, self.config.dt_s)
        if self.config.mode == "faithful":
            return self._faithful(x0, lw0, rollout, rng, n_samples)
        return self._fast(x0, lw0, controls, rollout, rng, n_samples)

    # -- Algorithm 1 to the letter --------------------------------------------------------------
    def _faithful(
        self,
        x0: np.ndarray,
        lw0: np.ndarray,
        rollout: Rollout,
        rng: np.random.Generator,
        n_samples: int,
    ) -> Evaluation:
        dt = self.config.dt_s
        motion = self.motion
        poses = poses_of(rollout)
        c, t = rollout.north.shape
        ent = np.zeros((c, n_samples, t))
        det = np.zeros((c, n_samples), bool)
        for ci in range(c):
            for s in range(n_samples):
                x, lw = x0, lw0  # line 1: the prior particle set
                for k in range(t):
                    sensor = self.sensor.at(poses[ci][k])
                    x_new = motion.sample(x, dt, rng)  # line 4: predict
                    w = np.exp(lw)
                    z = sensor.sample(x_new, w / w.sum(), rng)  # line 5: z ~ eq. (11)
                    det[ci, s] |= z is not None
                    ll = sensor.log_likelihood(z, x_new)  # line 6: update
                    ent[ci, s, k] = self._estimator(  # line 7: eqs. (13)-(14)
                        ParticleSet(x, lw), ParticleSet(x_new, lw), ll, motion, dt
                    )
                    lw_new = normalize_log_weights(lw + ll)
                    idx = systematic(np.exp(lw_new), rng)  # line 8: resample
                    x, lw = x_new[idx], np.full(len(idx), -math.log(len(idx)))
        return Evaluation(ent.sum(axis=2), ent, det)

    # -- the same estimator, reorganised ------------------------------------------------------
    def _fast(
        self,
        x0: np.ndarray,
        lw0: np.ndarray,
        controls: np.ndarray,
        rollout: Rollout,
        rng: np.random.Generator,
        n_samples: int,
    ) -> Evaluation:
        threads = self.config.blas_threads
        if threads is None or ThreadpoolController is None:
            return self._fast_steps(x0, lw0, controls, rollout, rng, n_samples)
        if not _THREADPOOLS:
            _THREADPOOLS.append(ThreadpoolController())
        with _THREADPOOLS[0].limit(limits=threads, user_api="blas"):
            return self._fast_steps(x0, lw0, controls, rollout, rng, n_samples)

    def _fast_steps(
        self,
        x0: np.ndarray,
        lw0: np.ndarray,
        controls: np.ndarray,
        rollout: Rollout,
        rng: np.random.Generator,
        n_samples: int,
    ) -> Evaluation:
        dt = self.config.dt_s
        motion = ComponentsMemo.wrap(self.motion)  # each step's components serve twice
        c, t = controls.shape
        s_n = n_samples
        uniforms = rng.random((t, s_n, N_UNIFORMS))
        normals = rng.standard_normal((t, s_n, self.sensor.obs_dim))  # angles per observation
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
            tri = triangulate(x, radius)
            _, rep, gid = np.unique(
                controls[:, : k + 1], axis=0, return_index=True, return_inverse=True
            )
            gid = gid.reshape(-1)
            parents = uid[parent_gid[rep]]  # (G, S) parent column of each (group, sample)
            used, inv = np.unique(parents, return_inverse=True)
            inv = inv.reshape(parents.shape)
            log_mix = self._mixture(x, x_prev, cols[:, used], dt, motion)  # (N, U)
            new_cols, new_logf = [], []
            n_new = 0
            new_uid = np.empty(parents.shape, int)
            for g, ci in enumerate(rep):
                pose = Pose(
                    np.array([rollout.north[ci, k], rollout.east[ci, k], -rollout.altitude_m]),
                    rollout.roll[ci, k],
                    0.0,
                    rollout.yaw[ci, k],
                )
                sensor = self.sensor.at(pose)
                pred = sensor.predict(x)
                plw = cols[:, parents[g]]  # (N, S) log-weights of the parents
                w = np.exp(plw.T)
                z = sensor.sample_many(
                    pred, w / w.sum(axis=1, keepdims=True), uniforms[k], normals[k]
                )
                ll = sensor.log_likelihood_many(pred, z)  # (S, N)
                empty = np.isnan(z[:, 0])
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
            h = entropy_columns(tri, np.hstack(new_logf))
            ent[:, :, k] = h[new_uid[gid]]
            cols = np.hstack(new_cols)
            cols = cols - _col_max(cols)[None, :]  # scale: every use of a column is invariant
            uid = new_uid
            parent_gid = gid
            x_prev = x
        return Evaluation(ent.sum(axis=2), ent, det)

    def _mixture(
        self,
        x: np.ndarray,
        x_old: np.ndarray,
        log_w: np.ndarray,
        dt: float,
        motion: Any = None,
    ) -> np.ndarray:
        """log sum_j w_j p(x_i | x_old_j) for every column of log-weights (N_old, U) -> (N, U),
        one matrix product over the motion model's Gaussian components: dense for compact
        clouds, truncated at ``TRUNCATE_SIGMAS`` (sparse, KD-tree pairs) for spread ones, with
        rows that have no component within reach done exactly."""
        motion = self.motion if motion is None else motion
        means, clw, parent = motion.components(x_old, dt)
        var = motion.variance(dt)
        shift = np.max(log_w, axis=0)
        arg = log_w[parent] - shift[None, :] + clw[:, None]
        wcomp = np.where(arg < EXP_FLOOR, 0.0, np.exp(np.maximum(arg, EXP_FLOOR)))  # (K, U)
        reach = TRUNCATE_SIGMAS * math.sqrt(var)
        sparse = _pairs_within_reach(x, means, reach) < SPARSE_PAIR_SHARE * len(x) * len(means)
        if sparse:
            pairs = cKDTree(x).sparse_distance_matrix(cKDTree(means), reach, output_type="ndarray")
            kern = coo_matrix(
                (np.exp((-0.5 / var) * pairs["v"] ** 2), (pairs["i"], pairs["j"])),
                shape=(len(x), len(means)),
            ).tocsr()
            mix = kern @ wcomp
            empty = np.flatnonzero(np.diff(kern.indptr) == 0)
            if len(empty):
                mix[empty] = self._dense_kernel(x[empty], means, var) @ wcomp
        elif self.config.mixture == "float32":
            if self.config.binned and _binned_is_cheaper(x, means, var, wcomp.shape[1]):
                out = _binned_log_mixture(x, means, var, wcomp)
            else:
                out = _dense_mixture32(x, means, var, wcomp)
            out += shift[None, :]
            return out
        else:
            mix = np.empty((len(x), wcomp.shape[1]))
            rows = max(1, DENSE_BLOCK // max(len(means), 1))
            for r0 in range(0, len(x), rows):  # row blocks bound the (N, K) kernel's memory
                blk = slice(r0, r0 + rows)
                mix[blk] = self._dense_kernel(x[blk], means, var) @ wcomp
        with np.errstate(divide="ignore"):
            out = np.log(mix)
        return out + shift[None, :] - math.log(2.0 * math.pi * var)

    @staticmethod
    def _dense_kernel(x: np.ndarray, means: np.ndarray, var: float) -> np.ndarray:
        """exp(-d^2 / 2 var) with the exponent clipped at -700 as the tracking reference does
        (no subnormal numbers, which make exp and the matrix product many times slower)."""
        centre = means.mean(axis=0)
        a, b = x - centre, means - centre
        arg = a @ (2.0 * b.T)
        arg -= np.sum(a * a, axis=1)[:, None]
        arg -= np.sum(b * b, axis=1)[None, :]
        np.minimum(arg, 0.0, out=arg)
        arg *= 0.5 / var
        np.maximum(arg, KERNEL_EXP_CLIP, out=arg)
        return np.exp(arg, out=arg)


def _dense_mixture32(
    x: np.ndarray, means: np.ndarray, var: float, wcomp: np.ndarray, prune: bool = True
) -> np.ndarray:
    """``log(K @ wcomp) - log(2 pi var)`` for the Gaussian kernel ``K_ij = exp(-|x_i - m_j|^2 / 2
    var)`` in float32: exp and the matrix product (about 10x and 2x faster than in float64).

    Each kernel row is scaled by its largest entry ``exp(a_i)`` (the nearest component) and each
    weight column (already scaled to a largest entry of 1) keeps its entries down to
    ``exp(F32_WEIGHT_FLOOR)``; kernel terms below ``exp(F32_EXP_CLIP)`` of their row's largest and
    weights below the floor are exactly 0. The two exponents sum to more than -87.3 (the smallest
    normal float32), so no product is subnormal (subnormal arithmetic makes the product ~100x
    slower on x86). Error against the exact float64 kernel: kept terms are within ~1e-6 relative
    (float32 rounding of exponent, exp and sum); the dropped ones sum to at most
    ``K (exp(F32_EXP_CLIP) + exp(F32_WEIGHT_FLOOR))`` in units of (row scale) x (column's largest
    weight), ~1e-14 for K = 5000: values that far below a column's peak weigh nothing in the
    entropy (``tests/planning/test_rhc.py`` checks the entropies against the exact path). A column
    with no kept term at all is recomputed with the exact kernel.
    """
    n, k = len(x), len(means)
    scale = 0.5 / var
    w32 = np.where(wcomp >= math.exp(F32_WEIGHT_FLOOR), wcomp, 0.0).astype(np.float32)
    out32 = np.empty((n, wcomp.shape[1]), np.float32)
    rows = max(1, DENSE32_BLOCK // max(k, 1))
    row_max = np.empty(n)
    small = numba is not None and float(n) * k * wcomp.shape[1] <= SMALL_PRODUCT
    d_min = None
    if numba is not None and k >= NEAREST_BY_TREE:  # the nearest components by KD-tree: one pass
        d_min = cKDTree(means).query(x, k=1)[0] ** 2
    if d_min is not None and prune and float(n) * k >= PRUNE_MIN_PAIRS:
        _pruned_products32(x, means, scale, d_min, w32, out32)
        row_max[:] = -scale * d_min
    else:
        arg = np.empty((min(rows, n), k), np.float32)
        for r0 in range(0, n, rows):
            r1 = min(n, r0 + rows)
            a = arg[: r1 - r0]
            if d_min is None:
                _kernel_exponents32(x[r0:r1], means, scale, F32_EXP_CLIP, a, row_max[r0:r1])
            else:
                _kernel_exponents32_given_min(x[r0:r1], means, scale, F32_EXP_CLIP, d_min[r0:r1], a)
                row_max[r0:r1] = -scale * d_min[r0:r1]
            np.exp(a, out=a)
            if small:
                _matmul_skip_zeros(a, w32, out32[r0:r1])
            else:
                np.matmul(a, w32, out=out32[r0:r1])
    dead = np.flatnonzero(~np.any(out32 > 0.0, axis=0))
    with np.errstate(divide="ignore"):
        np.log(out32, out=out32)  # in float32 (vectorised): adds ~1e-7 to the float32 value's error
    out = out32.astype(np.float64)
    out += row_max[:, None]
    if len(dead):  # pragma: no cover - needs every point beyond 9 sigma of the column's mass
        with np.errstate(divide="ignore"):
            exact = RecedingHorizonPlanner._dense_kernel(x, means, var) @ wcomp[:, dead]
            out[:, dead] = np.log(exact)
    out -= math.log(2.0 * math.pi * var)
    return out


def _spatial_blocks(p: np.ndarray, size: int) -> list[np.ndarray]:
    """Indices of ``p (M, 2)`` split at the median of the longer side until blocks have at most
    ``size`` points (compact blocks for the pruned product)."""
    out, todo = [], [np.arange(len(p))]
    while todo:
        idx = todo.pop()
        if len(idx) <= size:
            out.append(idx)
            continue
        q = p[idx]
        ax = int(np.argmax(q.max(axis=0) - q.min(axis=0)))
        half = len(idx) // 2
        part = np.argpartition(q[:, ax], half)
        todo += [idx[part[:half]], idx[part[half:]]]
    return out


def _pruned_products32(
    x: np.ndarray,
    means: np.ndarray,
    scale: float,
    d_min: np.ndarray,
    w32: np.ndarray,
    out32: np.ndarray,
) -> None:
    """``out32 = exp(A) @ w32`` for the clipped float32 exponents ``A`` of
    ``_kernel_exponents32_given_min``, skipping the pairs of (point block, component block) whose
    every entry is clipped (exactly 0): with spatially compact blocks, the smallest box-to-box
    squared distance ``D2`` and the block's largest row minimum ``M``, every exponent is at most
    ``(M - D2) scale``; below ``F32_EXP_CLIP`` the block is skipped. Same values as the unpruned
    loop up to the float32 summation order."""
    comp_blocks = _spatial_blocks(means, PRUNE_BLOCK)
    c_lo = np.array([means[b].min(axis=0) for b in comp_blocks])
    c_hi = np.array([means[b].max(axis=0) for b in comp_blocks])
    order = np.concatenate(comp_blocks)
    m_sorted = np.ascontiguousarray(means[order])
    w_sorted = np.ascontiguousarray(w32[order])
    starts = np.cumsum([0] + [len(b) for b in comp_blocks])
    small = float(len(x)) * len(means) * w32.shape[1] <= SMALL_PRODUCT  # as the unpruned loop
    if not small:  # per component block: only the weight columns with a nonzero entry there
        active = [np.flatnonzero(np.any(w_sorted[a:b] != 0.0, axis=0)) for a, b in pairwise(starts)]
        w_active = [
            np.ascontiguousarray(w_sorted[a:b][:, act])
            for (a, b), act in zip(pairwise(starts), active, strict=True)
        ]
    for rows in _spatial_blocks(x, PRUNE_BLOCK):
        xr = x[rows]
        lo, hi = xr.min(axis=0), xr.max(axis=0)
        gap = np.maximum(0.0, np.maximum(c_lo - hi[None, :], lo[None, :] - c_hi))
        keep = (float(d_min[rows].max()) - np.sum(gap * gap, axis=1)) * scale >= F32_EXP_CLIP
        if small:
            idx = np.concatenate(
                [np.arange(starts[b], starts[b + 1]) for b in np.flatnonzero(keep)]
            )
            a = np.empty((len(rows), len(idx)), np.float32)
            _kernel_exponents32_given_min(xr, m_sorted[idx], scale, F32_EXP_CLIP, d_min[rows], a)
            np.exp(a, out=a)
            res = np.empty((len(rows), w32.shape[1]), np.float32)
            _matmul_skip_zeros(a, w_sorted[idx], res)
            out32[rows] = res
            continue
        res = np.zeros((len(rows), w32.shape[1]), np.float32)
        for b in np.flatnonzero(keep):
            act = active[b]
            if len(act) == 0:
                continue
            m_b = m_sorted[starts[b] : starts[b + 1]]
            a = np.empty((len(rows), len(m_b)), np.float32)
            _kernel_exponents32_given_min(xr, m_b, scale, F32_EXP_CLIP, d_min[rows], a)
            np.exp(a, out=a)
            if len(act) == w32.shape[1]:
                res += a @ w_active[b]
            else:
                res[:, act] += a @ w_active[b]
        out32[rows] = res


def _binned_is_cheaper(x: np.ndarray, means: np.ndarray, var: float, n_cols: int) -> bool:
    """Only for large clouds (``BINNED_MIN_PAIRS``): the binned sum's error is absolute, at most
    ``grid_mixture.error_bound()`` (1.1e-5) of the column's weight, so far-tail values (which
    carry no entropy) lose the relative accuracy the dense float32 sum keeps. Cost model: a dense
    float32 pair costs about as much as ``BINNED_PAIR_COST`` multiply-adds
    (exponent and exp) plus one per column; a grid multiply-add ``BINNED_MAC_COST`` of them
    (scattered access, float64). Measured on the planner benchmark's clouds."""
    dense = float(len(x)) * len(means) * (BINNED_PAIR_COST + n_cols)
    if float(len(x)) * len(means) < BINNED_MIN_PAIRS:
        return False
    return BINNED_MAC_COST * grid_cost(x, means, var, n_cols) < dense


def _binned_log_mixture(
    x: np.ndarray, means: np.ndarray, var: float, wcomp: np.ndarray
) -> np.ndarray:
    """``log(grid_mixture) - log(2 pi var)``: the binned counterpart of ``_dense_mixture32``."""
    q = grid_mixture(x, means, var, wcomp)
    with np.errstate(divide="ignore"):
        return np.log(q) - math.log(2.0 * math.pi * var)


def _kernel_exponents32_numpy(
    x: np.ndarray,
    means: np.ndarray,
    scale: float,
    clip: float,
    out: np.ndarray,
    row_max: np.ndarray,
) -> None:
    """Reference for the compiled version: ``out_ij = a_ij - max_j a_ij`` (float32, ``-inf`` below
    ``clip``) and ``row_max_i = max_j a_ij`` with ``a_ij = -scale |x_i - m_j|^2`` (float64)."""
    d2 = (x[:, None, 0] - means[None, :, 0]) ** 2 + (x[:, None, 1] - means[None, :, 1]) ** 2
    d_min = d2.min(axis=1)
    row_max[:] = -scale * d_min
    a = (d_min[:, None] - d2) * scale
    a[a < clip] = -np.inf
    out[:] = a


if numba is not None:

    @numba.njit(cache=False, error_model="numpy")
    def _kernel_exponents32(
        x: np.ndarray,
        means: np.ndarray,
        scale: float,
        clip: float,
        out: np.ndarray,
        row_max: np.ndarray,
    ) -> None:
        k = means.shape[0]
        m0 = means[:, 0].copy()
        m1 = means[:, 1].copy()
        for i in range(x.shape[0]):
            x0, x1 = x[i, 0], x[i, 1]
            d_min = np.inf
            for j in range(k):
                d = (x0 - m0[j]) ** 2 + (x1 - m1[j]) ** 2
                d_min = min(d_min, d)
            row_max[i] = -scale * d_min
            for j in range(k):
                a = (d_min - ((x0 - m0[j]) ** 2 + (x1 - m1[j]) ** 2)) * scale
                out[i, j] = a if a >= clip else -np.inf

    @numba.njit(cache=False, error_model="numpy")
    def _kernel_exponents32_given_min(
        x: np.ndarray,
        means: np.ndarray,
        scale: float,
        clip: float,
        d_min: np.ndarray,
        out: np.ndarray,
    ) -> None:
        """``_kernel_exponents32`` with each row's smallest squared distance ``d_min`` given (from
        a KD-tree): one pass over the pairs instead of two. Rounding can put a pair a hair nearer
        than ``d_min``: its exponent is clamped at 0."""
        k = means.shape[0]
        m0 = means[:, 0].copy()
        m1 = means[:, 1].copy()
        for i in range(x.shape[0]):
            x0, x1, dm = x[i, 0], x[i, 1], d_min[i]
            for j in range(k):
                a = min((dm - ((x0 - m0[j]) ** 2 + (x1 - m1[j]) ** 2)) * scale, 0.0)
                out[i, j] = a if a >= clip else -np.inf

    @numba.njit(cache=False, error_model="numpy")
    def _matmul_skip_zeros(a: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:
        """``out = a @ w`` (float32), skipping the zero (truncated) kernel entries of ``a``."""
        out[:] = 0.0
        for i in range(a.shape[0]):
            for j in range(a.shape[1]):
                aij = a[i, j]
                if aij != 0.0:
                    for u in range(w.shape[1]):
                        out[i, u] += aij * w[j, u]

else:  # pragma: no cover
    _kernel_exponents32 = _kernel_exponents32_numpy


def _pairs_within_reach(x: np.ndarray, means: np.ndarray, reach: float) -> float:
    """Upper estimate of the (point, component) pairs closer than ``reach``: counts on a grid of
    ``reach`` cells, each point paired with the components of its 3 x 3 cell neighbourhood."""
    lo = np.minimum(x.min(axis=0), means.min(axis=0))
    ix = np.floor((x - lo) / reach).astype(np.int64)
    im = np.floor((means - lo) / reach).astype(np.int64)
    shape = np.maximum(ix.max(axis=0), im.max(axis=0)) + 3
    if float(np.prod(shape)) > 4.0 * (len(x) + len(means)):  # sparse enough to need no count
        return 0.0
    grid = np.zeros(tuple(shape))
    np.add.at(grid, (im[:, 0] + 1, im[:, 1] + 1), 1.0)
    pad = np.pad(grid, 1)  # 3 x 3 neighbourhood sums by shifted slices (the border cells are 0)
    h, w = grid.shape
    near = sum(
        pad[1 + di : 1 + di + h, 1 + dj : 1 + dj + w] for di in (-1, 0, 1) for dj in (-1, 0, 1)
    )
    return float(near[ix[:, 0] + 1, ix[:, 1] + 1].sum())


def _col_max(a: np.ndarray) -> np.ndarray:
    """Each column's largest entry (0 for a column without a finite one). The fast loop scales its
    weight columns by it instead of normalising them (log-sum-exp): the columns are used
    only through scale-invariant steps (the sensor draws from ``w / sum w``, the mixture shifts
    by the column's largest, the entropy is that of ``f / Z``), and a largest entry of 1 keeps
    exp from overflowing."""
    m = np.max(a, axis=0)
    return np.where(np.isfinite(m), m, 0.0)


def _separated(costs: np.ndarray) -> bool:
    """True when the best candidate's 3-sigma interval lies below the runner-up's."""
    mean, bound = cost_statistics(costs)
    if len(mean) < 2:
        return True
    order = np.argsort(mean)
    a, b = order[0], order[1]
    return bool(mean[a] + bound[a] < mean[b] - bound[b])
