"""`companion` console script; each subcommand lives in its own module (``add_parser``)."""

from camera.config import subcommand_cli

SUBCOMMAND_MODULES: tuple[str, ...] = (
    "companion.app.experiments",
)  # subcommand modules are added here as they land

main = subcommand_cli(
    "companion",
    "infotrack companion: particle-filter tracking and entropy-minimising planning.",
    SUBCOMMAND_MODULES,
)
