"""Entropy-estimator timing: median ms per estimate in 2-D, spread and tight clouds.

    .venv/bin/python benchmarks/entropy.py --json out/bench/entropy.json [--particles 250 500 ...]

Spread: a uniform prior over a 400 m x 400 m search area after 20 no-detection steps of a 32 m
footprint (P_miss 0.1) sweeping across it. Tight: a tracked target, 20 steps of detections with
2.5 m noise. Motion: random walk at 5 m^2/s (Table 2), dt = 1 s. Each estimate is the filter's
``entropy(name)`` for the last step (so ``quadrature`` gets the likelihood function, as in use).
JSON: ``{"<estimator>": {"spread": {"<N>": ms}, "tight": {"<N>": ms}}}``. Timings are wall-clock on
a shared machine: read them with the load printed beside them.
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
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from companion.tracking import (  # noqa: E402
    ESTIMATORS,
    FootprintSensor,
    LinearGaussian,
    ParticleFilter,
    RandomWalk,
)
from infotrack.runlog import report_json  # noqa: E402

AREA_M = 400.0
FOOTPRINT_RADIUS_M = 32.0  # 150 m altitude, 24 deg field of view
VAR_M2_PER_S = 5.0


def spread_filter(n: int, seed: int) -> ParticleFilter:
    """Uniform prior, then 20 steps of 'looked, saw nothing' under a sweeping footprint."""
    rng = np.random.default_rng([seed, n, 1])
    pf = ParticleFilter.from_prior(
        RandomWalk(var_per_s=VAR_M2_PER_S, dim=2), rng.uniform(0.0, AREA_M, (n, 2)), rng
    )
    for k in range(20):
        centre = np.array([40.0 + 16.0 * k, 0.5 * AREA_M])

        def inside(x: np.ndarray, c: np.ndarray = centre) -> np.ndarray:
            return np.sum((x - c) ** 2, axis=1) <= FOOTPRINT_RADIUS_M**2

        sensor = FootprintSensor(LinearGaussian(2.5**2), inside, 0.1)
        pf.predict(1.0)
        pf.update(sensor, None)
    return pf


def tight_filter(n: int, seed: int) -> ParticleFilter:
    """A tracked target: 20 steps of detections with 2.5 m noise."""
    rng = np.random.default_rng([seed, n, 2])
    truth = np.array([200.0, 200.0])
    pf = ParticleFilter.from_prior(
        RandomWalk(var_per_s=VAR_M2_PER_S, dim=2), truth + 10.0 * rng.standard_normal((n, 2)), rng
    )
    sensor = LinearGaussian(2.5**2)
    for _ in range(20):
        truth = truth + np.sqrt(VAR_M2_PER_S) * rng.standard_normal(2)
        pf.predict(1.0)
        pf.update(sensor, truth + 2.5 * rng.standard_normal(2))
    return pf


def median_ms(pf: ParticleFilter, name: str, repeats: int) -> float:
    pf.entropy(name)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        pf.entropy(name)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the JSON here")
    ap.add_argument("--particles", type=int, nargs="+", default=[250, 500, 1000, 5000])
    ap.add_argument("--estimators", nargs="+", default=list(ESTIMATORS), choices=list(ESTIMATORS))
    ap.add_argument(
        "--repeats", type=int, default=21, help="timed calls per cell (fewer at N > 1000)"
    )
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)
    out: dict[str, dict[str, dict[str, float]]] = {
        e: {"spread": {}, "tight": {}} for e in args.estimators
    }
    for n in args.particles:
        clouds = {"spread": spread_filter(n, args.seed), "tight": tight_filter(n, args.seed)}
        reps = args.repeats if n <= 1000 else max(3, args.repeats // 4)
        for cloud, pf in clouds.items():
            for e in args.estimators:
                out[e][cloud][str(n)] = round(median_ms(pf, e, reps), 4)
                print(
                    f"{e:>16} {cloud:>6} N={n:<5} {out[e][cloud][str(n)]:9.3f} ms", file=sys.stderr
                )
    load = os.getloadavg()
    print(f"load average at the end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}", file=sys.stderr)
    report_json(out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
