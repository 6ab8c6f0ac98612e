"""Fixtures shared with the SITL tests (real `flightsim run` processes, stopped by PID)."""

from tests.sitl.conftest import sitl  # noqa: F401
