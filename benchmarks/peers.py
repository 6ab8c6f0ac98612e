"""infotrack's particle filter against Stone Soup's on the same model, in one process.

    .venv/bin/python -m pip install -e '.[peers]'     # Stone Soup 1.9.1, the optional extra
    .venv/bin/python benchmarks/peers.py --json out/bench/peers.json [--sizes 500 5000 50000]

The model: a 2-D random walk ``x_k = x_{k-1} + N(0, q dt I)`` measured directly,
``z_k = x_k + N(0, r I)``, a bootstrap (SIR) filter with systematic resampling when
ESS < N / 2. Both filters start from the same prior particles (drawn from ``N(m0, p0 I)``) and
read the same measurements; their steps are interleaved (which one goes first alternates every
step), so both see the same machine load. infotrack runs through its public API
(``ParticleFilter`` with ``RandomWalk``, ``LinearGaussian`` and ``EssPolicy``), Stone Soup through
its (``ParticlePredictor`` with a ``CombinedLinearGaussianTransitionModel`` of two
``RandomWalk``, ``ParticleUpdater`` with ``LinearGaussian``, ``ESSResampler`` around
``SystematicResampler``). A timed step is: resample if needed, predict, update, weighted mean.
The exact Kalman filter of the same model on the same measurements is the reference: each
filter's ``rms_vs_kalman_m`` is the RMS over steps of the distance between its mean and the
Kalman mean (Monte Carlo error only, since model and algorithm are the same).

Each size runs ``--rounds`` times (3), each round with its own measurements, prior and filter seeds;
timings and errors are pooled over the rounds.

JSON: ``settings`` (the model), ``matches`` / ``differs`` (what is the same in the two filters and
what is not), ``per_n`` {N: ``infotrack_ms_p50``, ``stonesoup_ms_p50``, ``speed_ratio`` (Stone
Soup's p50 over infotrack's), ``infotrack_rms_vs_kalman_m``, ``stonesoup_rms_vs_kalman_m``,
``rms_ratio`` (infotrack's over Stone Soup's), ``resamples`` of each}, ``targets`` (10x at 500,
5x at 50000, RMS within 20 %: each met or not), ``load_average`` before and after, ``versions``.
Timings are wall-clock on a shared machine: read them with the load beside them.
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
import datetime  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass, replace  # noqa: E402
from importlib import metadata  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from companion.experiments.kalman import kf_random_walk  # noqa: E402
from companion.tracking import EssPolicy, LinearGaussian, ParticleFilter, RandomWalk  # noqa: E402
from infotrack.runlog import report_json, versions  # noqa: E402

MATCHES = [
    "model: 2-D random walk, variance q dt per axis per step (dt = 1 s), direct position "
    "measurement with variance r per axis",
    "the same prior particles (equal weights) and the same measurements",
    "bootstrap proposal (the transition model), weights times the measurement likelihood, "
    "normalised in the log domain",
    "systematic resampling when ESS = 1 / sum(w^2) < N / 2, checked once per step before the "
    "predict; a resampled set has equal weights",
    "the estimate: the weighted mean after the update (before any resampling)",
]
DIFFERS = [
    "random numbers: each filter draws its own (infotrack: a numpy Generator, PCG64; Stone Soup: "
    "the transition model's RandomState and numpy's global RandomState for the resampling "
    "offset), so their estimates differ by Monte Carlo error, which the RMS against the Kalman "
    "filter measures",
    "systematic resampling order: infotrack walks the cumulative weights in particle order, "
    "Stone Soup in order of increasing weight (a stable sort each resampling) and in the log "
    "domain; both give each particle floor or ceil of N w offspring",
    "Stone Soup draws the process noise from scipy's multivariate normal with the full 2 x 2 "
    "covariance; infotrack from sigma times standard normals (the covariance is isotropic)",
    "Stone Soup's resampling is called by this script before each predict (ESSResampler.resample), "
    "not inside ParticleUpdater, so that both estimates are taken before resampling",
]


@dataclass(frozen=True)
class Scenario:
    """The model, the prior and the run length shared by both filters."""

    q_m2_per_s: float = 1.0
    r_m2: float = 4.0
    prior_var_m2: float = 100.0
    dt_s: float = 1.0
    steps: int = 200
    warmup_steps: int = 5
    seed: int = 11


def measurements(sc: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Truth ``(T, 2)``, measurements ``(T, 2)`` and the prior mean ``(2,)``."""
    rng = np.random.default_rng([sc.seed, 0])
    m0 = np.array([30.0, -20.0])
    x = m0 + math.sqrt(sc.prior_var_m2) * rng.standard_normal(2)
    steps = math.sqrt(sc.q_m2_per_s * sc.dt_s) * rng.standard_normal((sc.steps, 2))
    truth = x + np.cumsum(steps, axis=0)
    z = truth + math.sqrt(sc.r_m2) * rng.standard_normal((sc.steps, 2))
    return truth, z, m0


class InfotrackFilter:
    """infotrack's public filter API on the scenario."""

    name = "infotrack"

    def __init__(self, sc: Scenario, prior: np.ndarray, seed: int) -> None:
        self.dt = sc.dt_s
        self.sensor = LinearGaussian(sc.r_m2, dim=2)
        self.pf = ParticleFilter.from_prior(
            RandomWalk(var_per_s=sc.q_m2_per_s, dim=2),
            prior,
            np.random.default_rng(seed),
            EssPolicy(0.5, "systematic"),
        )

    def step(self, z: np.ndarray) -> np.ndarray:
        self.pf.predict(self.dt)
        self.pf.update(self.sensor, z)
        return self.pf.mean()

    @property
    def resamples(self) -> int:
        return self.pf.resample_count


class StoneSoupFilter:
    """Stone Soup's particle filter on the scenario (imported here: an optional extra)."""

    name = "stonesoup"

    def __init__(self, sc: Scenario, prior: np.ndarray, seed: int) -> None:
        from stonesoup.models.measurement.linear import LinearGaussian as SsLinearGaussian
        from stonesoup.models.transition.linear import CombinedLinearGaussianTransitionModel
        from stonesoup.models.transition.linear import RandomWalk as SsRandomWalk
        from stonesoup.predictor.particle import ParticlePredictor
        from stonesoup.resampler.particle import ESSResampler, SystematicResampler
        from stonesoup.types.array import StateVectors
        from stonesoup.types.detection import Detection
        from stonesoup.types.hypothesis import SingleHypothesis
        from stonesoup.types.state import ParticleState
        from stonesoup.updater.particle import ParticleUpdater

        # Stone Soup's systematic resampler draws its offset from numpy's global state
        np.random.seed(seed)  # noqa: NPY002
        transition = CombinedLinearGaussianTransitionModel(
            [SsRandomWalk(sc.q_m2_per_s), SsRandomWalk(sc.q_m2_per_s)], seed=seed
        )
        self.measurement_model = SsLinearGaussian(
            ndim_state=2, mapping=(0, 1), noise_covar=sc.r_m2 * np.eye(2)
        )
        self.predictor = ParticlePredictor(transition)
        self.updater = ParticleUpdater(self.measurement_model, resampler=None)
        self.resampler = ESSResampler(resampler=SystematicResampler())
        n = len(prior)
        self.time = datetime.datetime(2026, 1, 1)
        self.dt = datetime.timedelta(seconds=sc.dt_s)
        self.state = ParticleState(
            StateVectors(np.asarray(prior, float).T.copy()),
            log_weight=np.full(n, -math.log(n)),
            timestamp=self.time,
        )
        self._detection, self._hypothesis = Detection, SingleHypothesis
        self.resample_count = 0

    def step(self, z: np.ndarray) -> np.ndarray:
        before = self.state
        state = self.resampler.resample(before)
        self.resample_count += int(state is not before)
        self.time = self.time + self.dt
        prediction = self.predictor.predict(state, timestamp=self.time)
        detection = self._detection(
            np.asarray(z, float).reshape(2, 1),
            timestamp=self.time,
            measurement_model=self.measurement_model,
        )
        self.state = self.updater.update(self._hypothesis(prediction, detection))
        return np.asarray(self.state.mean, float).reshape(2)

    @property
    def resamples(self) -> int:
        return self.resample_count


def run_size(sc: Scenario, n: int, rounds: int) -> dict[str, float | int]:
    """Both filters on the scenario with ``n`` particles, steps interleaved; ``rounds`` runs,
    each with its own data, prior and filter seeds (timings and errors pooled)."""
    times: dict[str, list[float]] = {"infotrack": [], "stonesoup": []}
    sq_err: dict[str, list[np.ndarray]] = {"infotrack": [], "stonesoup": []}
    resamples = {"infotrack": 0, "stonesoup": 0}
    for r in range(rounds):
        scr = replace(sc, seed=sc.seed + 1000 * r)
        _, z, m0 = measurements(scr)
        prior_rng = np.random.default_rng([scr.seed, 1, n])
        prior = m0 + math.sqrt(sc.prior_var_m2) * prior_rng.standard_normal((n, 2))
        kf_means, _ = kf_random_walk(z, m0, sc.prior_var_m2, sc.q_m2_per_s * sc.dt_s, sc.r_m2)
        filters = [
            InfotrackFilter(sc, prior, scr.seed + 2),
            StoneSoupFilter(sc, prior, scr.seed + 3),
        ]
        means = {f.name: np.empty((sc.steps, 2)) for f in filters}
        for k in range(sc.steps):
            order = filters if (k + r) % 2 == 0 else filters[::-1]
            for f in order:
                t0 = time.perf_counter()
                means[f.name][k] = f.step(z[k])
                dt = time.perf_counter() - t0
                if k >= sc.warmup_steps:
                    times[f.name].append(dt)
        for f in filters:
            err = means[f.name] - kf_means
            sq_err[f.name].append(np.sum(err * err, axis=1))
            resamples[f.name] += f.resamples
    out: dict[str, float | int] = {}
    for name in ("infotrack", "stonesoup"):
        out[f"{name}_ms_p50"] = round(1e3 * float(np.median(times[name])), 4)
        out[f"{name}_ms_p90"] = round(1e3 * float(np.percentile(times[name], 90)), 4)
        out[f"{name}_rms_vs_kalman_m"] = float(np.sqrt(np.mean(np.concatenate(sq_err[name]))))
        out[f"{name}_resamples"] = resamples[name]
    out["speed_ratio"] = round(out["stonesoup_ms_p50"] / out["infotrack_ms_p50"], 2)
    out["rms_ratio"] = round(out["infotrack_rms_vs_kalman_m"] / out["stonesoup_rms_vs_kalman_m"], 3)
    return out


def targets(per_n: dict[str, dict[str, float | int]]) -> dict[str, dict[str, object]]:
    """The issue's targets, each with its measured value and whether it is met."""
    out: dict[str, dict[str, object]] = {}
    for n, need in (("500", 10.0), ("50000", 5.0)):
        if n in per_n:
            got = per_n[n]["speed_ratio"]
            out[f"speed_ratio_{n}"] = {"target": f">= {need}", "value": got, "met": got >= need}
    worst = max((abs(float(r["rms_ratio"]) - 1.0) for r in per_n.values()), default=float("nan"))
    out["rms_within_20_percent"] = {
        "target": "|infotrack / stonesoup - 1| <= 0.2 at every N",
        "value": round(worst, 3),
        "met": worst <= 0.2,
    }
    return out


def stonesoup_version() -> str | None:
    """Stone Soup's installed version, or None when the ``peers`` extra is absent."""
    try:
        return metadata.version("stonesoup")
    except metadata.PackageNotFoundError:
        return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the JSON here")
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 5000, 50000])
    ap.add_argument("--steps", type=int, default=Scenario.steps, help="filter steps per size")
    ap.add_argument("--seed", type=int, default=Scenario.seed)
    ap.add_argument("--rounds", type=int, default=3, help="runs per size, each its own seeds")
    args = ap.parse_args(argv)
    version = stonesoup_version()
    if version is None:
        print(
            "benchmarks/peers.py: Stone Soup is not installed: "
            "install the optional extra with `.venv/bin/python -m pip install -e '.[peers]'`",
            file=sys.stderr,
        )
        return 2
    if args.steps <= Scenario.warmup_steps or min(args.sizes) < 2 or args.rounds < 1:
        print(
            f"benchmarks/peers.py: --steps must be > {Scenario.warmup_steps}, every --sizes "
            f"value >= 2 and --rounds >= 1, got {args.steps}, {args.sizes} and {args.rounds}",
            file=sys.stderr,
        )
        return 2
    sc = Scenario(steps=args.steps, seed=args.seed)
    load_before = os.getloadavg()
    per_n: dict[str, dict[str, float | int]] = {}
    for n in args.sizes:
        per_n[str(n)] = r = run_size(sc, n, args.rounds)
        print(
            f"N={n:<6} infotrack {r['infotrack_ms_p50']:8.3f} ms  stonesoup "
            f"{r['stonesoup_ms_p50']:8.3f} ms  x{r['speed_ratio']:<6}  rms vs KF "
            f"{r['infotrack_rms_vs_kalman_m']:.4f} / {r['stonesoup_rms_vs_kalman_m']:.4f} m",
            file=sys.stderr,
        )
    load_after = os.getloadavg()
    out = {
        "settings": {
            **asdict(sc),
            "sizes": args.sizes,
            "rounds": args.rounds,
            "resample_ess_fraction": 0.5,
        },
        "matches": MATCHES,
        "differs": DIFFERS,
        "per_n": per_n,
        "targets": targets(per_n),
        "load_average": {"before": list(load_before), "after": list(load_after)},
        "versions": {**versions(), "stonesoup": version},
    }
    report_json(out, args.json, show=("per_n", "targets", "load_average"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
