"""infotrack's base: what every package stands on.

Configuration rules (``config``: TOML validation, ``UserError``), run records (``runlog``),
geodesy, the road network, the camera frame wire format, MAVLink helpers (``mavlink``: signing,
whole-datagram parsing) and the bundled scenario, campaign and aircraft files (``bundled``).
It imports none of ``camera``, ``flightsim`` or ``companion``.
"""
