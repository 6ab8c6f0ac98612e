"""`make demo` (interim): the paper's Table 1 experiment with the default estimator.

Runs Simulation 1 (PF entropy against the Kalman filter) at 250, 500 and 1000 particles, 20 trials,
and writes ``<out>/summary.json`` (seed, config, versions, result, the paper's Table 1 beside),
``kalman.json``, ``kalman.png`` and ``steps.jsonl``. A later issue replaces this with the live
simulator + companion demo.
"""

from __future__ import annotations

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # as the companion CLI does

import argparse  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

from camera.config import OneLineArgumentParser, cli_entry  # noqa: E402


@cli_entry
def main(argv: Sequence[str] | None = None) -> int:
    from companion.app.experiments import TABLE1_RMS, KalmanConfig, kalman_outputs

    ap: argparse.ArgumentParser = OneLineArgumentParser(
        prog="python -m companion.demo", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--out", type=Path, default=Path("out/demo"), help="run directory")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--trials", type=int, default=20)
    args = ap.parse_args(argv)
    cfg = KalmanConfig(particles=(250, 500, 1000), trials=args.trials, seed=args.seed)
    print(
        f"Simulation 1 (Table 1): estimator {cfg.estimator}, N = 250/500/1000, {cfg.trials} trials"
    )
    result = kalman_outputs(cfg, out_dir=args.out)
    for n, rms in result["rms"].items():
        paper = TABLE1_RMS.get(n)
        ref = f"   (paper: {paper})" if paper is not None else ""
        print(
            f"  N = {n:>4}: RMS(H_PF - H_KF) = {rms:.4f} nat, "
            f"{result['ms_per_estimate'][n]:.2f} ms/estimate{ref}"
        )
    print(
        f"wrote {args.out}/summary.json (seed, config, versions, result), kalman.json, "
        f"kalman.png (PF vs KF entropy), steps.jsonl"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
