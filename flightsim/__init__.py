"""infotrack flightsim: JSBSim fixed-wing SITL (our aircraft, inner-loop autopilot, world, camera).

``flightsim.Simulation`` (lockstep, Gymnasium-style) and ``flightsim.load_scenario`` are imported
lazily so that the console script starts without loading JSBSim.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Simulation", "load_scenario"]


def __getattr__(name: str) -> Any:
    if name == "Simulation":
        from flightsim.sim import Simulation

        return Simulation
    if name == "load_scenario":
        from flightsim.scenario import load_scenario

        return load_scenario
    raise AttributeError(f"module 'flightsim' has no attribute {name!r}")
