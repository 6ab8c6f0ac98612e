"""The browser test starts `flightsim run` with the SITL tests' fixture."""

from tests.sitl.conftest import sitl  # noqa: F401  (a fixture, for the tests of this folder)
