"""When each message is sent on each link: ArduPilot's SRn_ stream groups and message intervals.

A Link keeps its own schedule, as an ArduPilot channel does: the group rates (SRn_ parameters,
REQUEST_DATA_STREAM) set the intervals of their messages, MAV_CMD_SET_MESSAGE_INTERVAL overrides
one message, and ``due`` says what to send at a sim time. What a message holds is
flightsim.mavlink.telemetry's business.
"""

from __future__ import annotations

import math
from typing import Any

from flightsim.mavlink.common import mavlink

# ArduPilot stream groups (SRn_ parameter suffix, MAV_DATA_STREAM id, messages, default Hz).
STREAM_GROUPS: dict[str, tuple[int, tuple[str, ...], float]] = {
    "EXT_STAT": (mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, ("SYS_STATUS", "GPS_RAW_INT"), 2.0),
    "POSITION": (
        mavlink.MAV_DATA_STREAM_POSITION,
        ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
        4.0,
    ),
    "EXTRA1": (mavlink.MAV_DATA_STREAM_EXTRA1, ("ATTITUDE",), 4.0),
    "EXTRA2": (mavlink.MAV_DATA_STREAM_EXTRA2, ("VFR_HUD",), 4.0),
    "EXTRA3": (
        mavlink.MAV_DATA_STREAM_EXTRA3,
        ("SYSTEM_TIME", "WIND", "GIMBAL_DEVICE_ATTITUDE_STATUS"),
        1.0,
    ),
}
# Messages outside the stream groups: default interval in seconds (None = only on request).
FIXED_DEFAULTS: dict[str, float | None] = {
    "HEARTBEAT": 1.0,
    "HOME_POSITION": 5.0,
    "ATTITUDE_QUATERNION": None,
    "AUTOPILOT_VERSION": None,
    "PROTOCOL_VERSION": None,
    "GIMBAL_MANAGER_STATUS": 1.0,
    "GIMBAL_MANAGER_INFORMATION": None,
    "GIMBAL_DEVICE_INFORMATION": None,
}
# (a message the endpoint cannot build, a gimbal's without a gimbal, is never sent)


class Link:
    """One pymavlink connection with its own stream intervals (like an ArduPilot channel)."""

    def __init__(self, index: int, url: str, conn: Any, max_hz: float | None = None) -> None:
        self.index = index
        self.url = url
        self.conn = conn
        self.max_hz = max_hz  # no message faster than this, whatever is asked (a capped link)
        self.intervals: dict[str, float | None] = {}
        self.next_due: dict[str, float] = {}
        self.group_hz: dict[str, float] = {}
        self.param_cursor: int | None = None  # next parameter of a PARAM_REQUEST_LIST to send
        for name, (_, _msgs, hz) in STREAM_GROUPS.items():
            self.set_group_rate(name, hz, now_s=0.0)
        for msg, interval in FIXED_DEFAULTS.items():
            self.set_interval(msg, interval, now_s=0.0)

    def set_group_rate(self, group: str, hz: float, now_s: float) -> None:
        """Set an SRn_ stream rate; resets the intervals of its messages, as ArduPilot does."""
        self.group_hz[group] = hz
        for msg in STREAM_GROUPS[group][1]:
            self.set_interval(msg, 1.0 / hz if hz > 0 else None, now_s)

    def set_interval(self, msg: str, interval_s: float | None, now_s: float) -> None:
        """Set one message's interval in sim seconds (None = do not stream), at most ``max_hz``."""
        if interval_s is not None and self.max_hz is not None:
            interval_s = max(interval_s, 1.0 / self.max_hz)
        self.intervals[msg] = interval_s
        if interval_s is not None:
            self.next_due[msg] = now_s
        else:
            self.next_due.pop(msg, None)

    def default_interval(self, msg: str) -> float | None:
        """The interval a message returns to when asked for its default (interval 0)."""
        for group, (_, msgs, _) in STREAM_GROUPS.items():
            if msg in msgs:
                hz = self.group_hz[group]
                return 1.0 / hz if hz > 0 else None
        return FIXED_DEFAULTS.get(msg)

    def due(self, now_s: float) -> list[str]:
        """Messages due at now_s; at most one of each per call (the tick rate caps a stream)."""
        out = []
        for msg, t in self.next_due.items():
            if now_s + 1e-9 >= t:
                out.append(msg)
                interval = self.intervals[msg] or 1.0
                nxt = t + interval
                self.next_due[msg] = nxt if nxt > now_s - interval else now_s + interval
        return out


def request_data_stream(link: Link, msg: Any, now_s: float) -> list[str]:
    """Act on a REQUEST_DATA_STREAM as ArduPilot does; return the groups whose rate it set.

    Stop sets the group rate to 0, start sets it to req_message_rate (at most 50 Hz; a start at
    0 Hz changes nothing); MAV_DATA_STREAM_ALL names every group. The caller updates the SRn_
    parameters of the groups returned.
    """
    hz = 0.0 if msg.start_stop == 0 else float(msg.req_message_rate)
    if msg.start_stop != 0 and hz == 0.0:
        return []
    changed = []
    for group, (stream_id, _, _) in STREAM_GROUPS.items():
        if msg.req_stream_id in (mavlink.MAV_DATA_STREAM_ALL, stream_id):
            link.set_group_rate(group, min(hz, 50.0), now_s)
            changed.append(group)
    return changed


def set_message_interval(link: Link, name: str, interval_us: float, now_s: float) -> int:
    """MAV_CMD_SET_MESSAGE_INTERVAL for a message the endpoint can send; a MAV_RESULT.

    0 restores the default interval, a negative interval stops the message, a positive one is
    taken in microseconds (at least 1 ms). A NaN interval is DENIED: it would stop the stream for
    good.
    """
    if not math.isfinite(interval_us):
        return mavlink.MAV_RESULT_DENIED
    if interval_us == 0:
        interval = link.default_interval(name)
    elif interval_us < 0:
        interval = None
    else:
        interval = max(interval_us * 1e-6, 0.001)
    link.set_interval(name, interval, now_s)
    return mavlink.MAV_RESULT_ACCEPTED


def message_interval_us(link: Link, name: str) -> int:
    """MESSAGE_INTERVAL.interval_us of a message on a link (-1: not streamed)."""
    interval = link.intervals.get(name)
    return -1 if interval is None else round(interval * 1e6)
