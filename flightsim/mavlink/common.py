"""What every module of the simulator's MAVLink endpoint shares.

pymavlink is imported here, set for MAVLink 2 on the wire (signing, MAVLink-2-only messages)
even when something imported it earlier as MAVLink 1: the other modules take ``mavlink`` and
``mavutil`` from here so that the setting always comes first. Also here: what the endpoint
needs of the simulation, the endpoint's counters, and the message id -> name lookup.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 on the wire (signing, MAVLink-2-only messages)

from pymavlink import mavutil

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pymavlink imported earlier as MAVLink 1
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect("ardupilotmega")

mavlink = mavutil.mavlink

__all__ = ["EndpointStats", "SimLike", "mavlink", "mavutil", "message_name"]


class SimLike(Protocol):
    """What the endpoint needs of flightsim.sim.Simulation (``autopilot`` is its Autopilot)."""

    time_s: float
    autopilot: Any

    def vehicle_state(self) -> Any: ...
    def wind_ned(self) -> np.ndarray: ...


@dataclass
class EndpointStats:
    """Counters of what the endpoint received, rejected and sent (reported in summary.json)."""

    received: int = 0
    sent: int = 0
    bad_packets: int = 0
    rejected_signature: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    attitude_targets: int = 0
    attitude_targets_ignored: int = 0
    attitude_targets_invalid: int = 0  # non-finite or non-unit quaternion
    input_deferred: int = 0  # services that left input waiting (time budget spent)
    by_type: dict[str, int] = field(default_factory=dict)


def message_name(msg_id: int) -> str | None:
    """The MAVLink message name of a message id (None if the dialect has no such message)."""
    cls = mavlink.mavlink_map.get(msg_id)
    return None if cls is None else cls.msgname
