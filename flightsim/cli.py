"""`flightsim` console script; each subcommand lives in its own module (``add_parser``)."""

from infotrack.config import subcommand_cli

SUBCOMMAND_MODULES: tuple[str, ...] = ("flightsim.commands", "flightsim.run")  # add modules here

main = subcommand_cli(
    "flightsim",
    "infotrack flightsim: JSBSim fixed-wing SITL with a MAVLink endpoint and a camera.",
    SUBCOMMAND_MODULES,
)
