"""The endpoint's parameter table and its side of the PARAM_* protocol.

A small table of ArduPlane parameter names a client looks for (most read-only, the SRn_ stream
rates of every link writable), answered as ArduPilot does: values travel as float, an unknown
name gets no answer, a changed value is announced on every link, and PARAM_REQUEST_LIST is
sent a batch per service rather than all at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from flightsim.mavlink.common import mavlink
from flightsim.mavlink.streams import STREAM_GROUPS, Link


@dataclass
class Param:
    """One entry of the parameter table (values travel as float, as ArduPilot sends them)."""

    name: str
    value: float
    ptype: int
    on_set: Callable[[float], bool] | None = None  # returns False to refuse the value


def arduplane_params(
    *,
    sysid: int,
    max_roll_deg: float,
    loiter_radius_m: float,
    set_loiter_radius: Callable[[float], bool],
    autopilot_params: Any,
    links: Sequence[Link],
    now_s: Callable[[], float],
) -> list[Param]:
    """The table in its announced order: fixed entries, then SRn_<group> of every link.

    ``autopilot_params`` gives the airspeed limits; ``now_s`` is sim time, from which an SRn_
    change restarts the group's messages.
    """
    i8, i16, r32 = (
        mavlink.MAV_PARAM_TYPE_INT8,
        mavlink.MAV_PARAM_TYPE_INT16,
        mavlink.MAV_PARAM_TYPE_REAL32,
    )
    fixed = lambda v: False  # noqa: E731 (read-only parameters)
    params = [
        Param("FORMAT_VERSION", 13, i16, lambda v: False),
        Param("SYSID_THISMAV", sysid, i16, lambda v: False),
        Param("SYSID_MYGCS", 255, i16),
        Param("LIM_ROLL_CD", max_roll_deg * 100, i16, lambda v: False),
        Param("WP_LOITER_RAD", loiter_radius_m, i16, set_loiter_radius),
        # ArduPlane 4.5+ names (earlier: ARSPD_FBW_MIN / ARSPD_FBW_MAX / TRIM_ARSPD_CM)
        Param("AIRSPEED_MIN", autopilot_params.airspeed_min_mps, r32, fixed),
        Param("AIRSPEED_MAX", autopilot_params.airspeed_max_mps, r32, fixed),
        Param("AIRSPEED_CRUISE", autopilot_params.cruise_airspeed_mps, r32, fixed),
        Param("GUID_TIMEOUT", 3.0, r32, lambda v: False),
        Param("BRD_SAFETY_DEFLT", 0, i8),
        Param("ARMING_CHECK", 1, i8),
    ]
    for link in links:
        for group in STREAM_GROUPS:
            params.append(
                Param(
                    f"SR{link.index}_{group}",
                    link.group_hz[group],
                    i16,
                    _stream_setter(link, group, now_s),
                )
            )
    return params


def _stream_setter(link: Link, group: str, now_s: Callable[[], float]) -> Callable[[float], bool]:
    def setter(value: float) -> bool:
        if not 0.0 <= value <= 50.0:
            return False
        link.set_group_rate(group, float(value), now_s())
        return True

    return setter


class ParamTable:
    """The parameters by name in their announced order, and the PARAM_* answers.

    PARAM_REQUEST_LIST queues the whole table on the link; ``next_batch`` gives the next
    PARAMS_PER_SERVICE values (a repeated request restarts it, like ArduPilot's queued
    parameter sending: a flood of requests costs no more).
    """

    PARAMS_PER_SERVICE: ClassVar[int] = 12

    def __init__(self, params: Sequence[Param]) -> None:
        self.by_name: dict[str, Param] = {p.name: p for p in params}
        self.order: list[str] = list(self.by_name)

    def __getitem__(self, name: str) -> Param:
        return self.by_name[name]

    def value_message(self, p: Param) -> Any:
        """PARAM_VALUE of one parameter (with its index and the table's size)."""
        return mavlink.MAVLink_param_value_message(
            p.name.encode(),
            float(p.value),
            p.ptype,
            len(self.order),
            self.order.index(p.name),
        )

    def request_list(self, link: Link) -> None:
        """PARAM_REQUEST_LIST: queue the whole table on this link, from the start."""
        link.param_cursor = 0

    def next_batch(self, link: Link) -> list[Any]:
        """The PARAM_VALUE messages of a queued PARAM_REQUEST_LIST due this service."""
        if link.param_cursor is None:
            return []
        stop = min(link.param_cursor + self.PARAMS_PER_SERVICE, len(self.order))
        out = [
            self.value_message(self.by_name[name]) for name in self.order[link.param_cursor : stop]
        ]
        link.param_cursor = None if stop >= len(self.order) else stop
        return out

    def read(self, msg: Any) -> Param | None:
        """The parameter a PARAM_REQUEST_READ names (by name, else by index), or None."""
        name = param_name(msg.param_id)
        if not name and 0 <= msg.param_index < len(self.order):
            name = self.order[msg.param_index]
        return self.by_name.get(name)

    def set(self, msg: Any) -> Param | None:
        """Act on a PARAM_SET: the parameter it names, to announce (None: unknown, no answer).

        A non-finite value, or one the parameter refuses, leaves the value as it was (the
        announcement then tells the client so).
        """
        p = self.by_name.get(param_name(msg.param_id))
        if p is None:
            return None  # ArduPilot stays silent on unknown names
        value = float(msg.param_value)
        if math.isfinite(value) and (p.on_set is None or p.on_set(value)):
            p.value = value
        return p


def param_name(raw: Any) -> str:
    """A parameter id as text (up to the first NUL; bytes decoded as ASCII)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
