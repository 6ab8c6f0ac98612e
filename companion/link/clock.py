"""Map the autopilot's boot clock to the companion's monotonic clock from TIMESYNC exchanges.

Each exchange gives the autopilot time ``tc`` seen between our send ``t0`` and receive ``t1``;
``offset = tc - (t0 + t1) / 2`` with error bounded by half the round trip. The estimate keeps the
offset of the lowest-round-trip exchanges in a sliding window (round trips inflated by queueing
only ever add error). Until a TIMESYNC answer arrives, telemetry arrival gives a lower bound: a
message stamped ``tb`` that arrives at local time ``tl`` proves ``offset >= tb - tl``.
"""

from __future__ import annotations

from collections import deque


class ClockMap:
    """boot_time = local_time + offset, estimated from TIMESYNC round trips."""

    def __init__(self, window: int = 32) -> None:
        self._samples: deque[tuple[float, float]] = deque(maxlen=window)  # (rtt, offset)
        self.offset_s: float | None = None
        self.rtt_s: float | None = None

    def reset(self) -> None:
        """Forget every estimate: the remote clock restarted (an autopilot reboot)."""
        self._samples.clear()
        self.offset_s = None
        self.rtt_s = None

    def add_exchange(self, local_send_s: float, remote_s: float, local_recv_s: float) -> None:
        rtt = local_recv_s - local_send_s
        if rtt < 0 or rtt > 5.0:
            return
        self._samples.append((rtt, remote_s - 0.5 * (local_send_s + local_recv_s)))
        best = min(self._samples)
        self.rtt_s, self.offset_s = best

    def add_arrival(self, remote_stamp_s: float, local_recv_s: float) -> None:
        """Tighten the lower bound from a telemetry arrival while no TIMESYNC answer has come."""
        if self.rtt_s is not None:
            return
        bound = remote_stamp_s - local_recv_s
        if self.offset_s is None or bound > self.offset_s:
            self.offset_s = bound

    def to_boot(self, local_s: float) -> float | None:
        return None if self.offset_s is None else local_s + self.offset_s

    def to_local(self, boot_s: float) -> float | None:
        return None if self.offset_s is None else boot_s - self.offset_s
