"""`companion` console script; each subcommand lives in its own module (``add_parser``)."""

import os

# One BLAS thread (unless the user sets it): on a 2-core companion computer under load, OpenBLAS's
# worker threads made the tracker's small matrix products 10-50x slower (benchmarks/entropy.py).
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

from infotrack.config import subcommand_cli  # noqa: E402

SUBCOMMAND_MODULES: tuple[str, ...] = (
    "companion.experiments.cli",
    "companion.live.run_cli",
    "companion.replay.run",
    "companion.experiments.campaign.cli",
)  # subcommand modules are added here as they land

main = subcommand_cli(
    "companion",
    "infotrack companion: particle-filter tracking and entropy-minimising planning.",
    SUBCOMMAND_MODULES,
)
