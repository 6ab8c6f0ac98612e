"""Map the autopilot's boot clock to the companion's monotonic clock from TIMESYNC exchanges.

Each exchange gives the autopilot time ``tc`` seen between our send ``t0`` and receive ``t1``;
``offset = tc - (t0 + t1) / 2`` with error bounded by half the round trip. The estimate keeps the
offset of the lowest-round-trip exchanges in a sliding window (round trips inflated by queueing
only ever add error). Until a TIMESYNC answer arrives, telemetry arrival gives a lower bound: a
message stamped ``tb`` that arrives at local time ``tl`` proves ``offset >= tb - tl``.
"""

from __future__ import annotations

import threading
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


class StampClock:
    """The autopilot's time now, from the newest telemetry stamp and how long ago it arrived.

    Between two telemetry samples the autopilot's clock keeps running: at 10 Hz telemetry the
    newest stamp is up to 100 ms old, and anything timed by it (the setpoint stream) would run
    at the telemetry's rate, not its own. The estimate is the newest stamp plus the time since
    its arrival scaled by the rate of the stamps against the arrivals over the last few seconds
    (1 for a real autopilot, K for a simulator sped up K times), never more than ``max_ahead_s``
    past the newest stamp (a stalled stream is not extrapolated) and never going back.
    """

    def __init__(self, window_s: float = 3.0, max_ahead_s: float = 0.5) -> None:
        self.window_s = float(window_s)
        self.max_ahead_s = float(max_ahead_s)
        self._samples: deque[tuple[float, float]] = deque()  # (local arrival, stamp)
        self._last_estimate: float | None = None
        self._lock = threading.Lock()  # stamps come from the receive thread, queries from others

    def reset(self) -> None:
        """The autopilot's clock restarted."""
        with self._lock:
            self._samples.clear()
            self._last_estimate = None

    def add(self, stamp_s: float, local_s: float) -> None:
        """A telemetry stamp accepted into the pose history, arriving at ``local_s``."""
        with self._lock:
            if self._samples and stamp_s <= self._samples[-1][1]:
                return
            self._samples.append((local_s, stamp_s))
            while local_s - self._samples[0][0] > self.window_s:
                self._samples.popleft()

    def rate(self) -> float:
        with self._lock:
            return self._rate()

    def _rate(self) -> float:
        """Autopilot seconds per local second (1 until a second of stamps has arrived)."""
        if len(self._samples) < 2:
            return 1.0
        (l0, s0), (l1, s1) = self._samples[0], self._samples[-1]
        if l1 - l0 < 1.0:
            return 1.0
        return min(max((s1 - s0) / (l1 - l0), 0.01), 1000.0)

    def now(self, local_s: float) -> float | None:
        """The autopilot's time at ``local_s`` (None before the first stamp)."""
        with self._lock:
            if not self._samples:
                return None
            arrived, stamp = self._samples[-1]
            ahead = min(max(local_s - arrived, 0.0) * self._rate(), self.max_ahead_s)
            t = stamp + ahead
            if self._last_estimate is not None and t < self._last_estimate:
                t = self._last_estimate
            self._last_estimate = t
            return t

    def wait_s(self, stamp_s: float, longest_s: float) -> float:
        """Local seconds until the autopilot's clock reaches ``stamp_s`` (within 2 ms and
        ``longest_s``): how long a loop timed by the autopilot's clock may sleep."""
        with self._lock:
            if not self._samples or self._last_estimate is None:
                return longest_s
            ahead = (stamp_s - self._last_estimate) / self._rate()
        return min(max(ahead, 0.002), longest_s)
