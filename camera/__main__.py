"""``python -m camera``: camera tools (``example``: a frame and its footprint on the map)."""

import sys

from infotrack.config import subcommand_cli

main = subcommand_cli(
    "python -m camera",
    "infotrack camera: pinhole geometry, ground-scene renderer, colour classifier.",
    ("camera.example",),
)

if __name__ == "__main__":
    sys.exit(main())
