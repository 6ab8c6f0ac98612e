"""Telemetry rates: how often to ask the autopilot again, and what the rate obtained implies.

An autopilot may hold a stream below the rate asked with MAV_CMD_SET_MESSAGE_INTERVAL (a radio
link, a busy autopilot, a ground station that set it, a firmware that ignores the command); it
still answers ACCEPTED. Asking again every couple of seconds for the whole flight only loads the
link. ``RateNegotiator`` asks again at growing intervals (``RETRY_DELAYS_S`` after the first ask),
then settles on the rate it got, says so once, and asks again only when that rate changes (or
the autopilot restarted, which resets its streams). ``pose_limits`` sizes what waits on
telemetry (the largest pose gap bridged, how long a frame waits for its pose) to the rate there
is, and ``silence_limit`` how long a quiet link may be before the autopilot counts as silent to
the spacing of its packets. Pure: the link feeds them measurements and its own clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

RETRY_DELAYS_S = (2.0, 4.0, 8.0)  # after the first ask: ask again after these waits, then settle
SETTLE_WAIT_S = 4.0  # after the last ask, this long to see whether it took
LOW_SHARE = 0.8  # a stream under this share of the asked rate is low
CHANGE_SHARE = 0.25  # once settled, a relative change above this is a change worth asking on
GAP_PERIODS = 2.5  # the pose gap bridged: at least this many sample periods (one lost sample)
WAIT_PERIODS = 2.0  # a frame waits for its pose at least this many sample periods
SILENCE_SPACING = 1.5  # silent after this many times the autopilot's longest usual spacing
SILENCE_UNKNOWN_S = 1.0  # ... and after this long while too few gaps are known to tell it
SILENCE_GAPS = 128  # the gaps kept: many streams at one capped rate line up only now and then


@dataclass
class RateDecision:
    """What the link should do after a measurement: ask again, and what to say (None: nothing)."""

    request: bool = False
    warning: str | None = None
    info: str | None = None


@dataclass
class RateNegotiator:
    """Back-off of the rate requests for the streams asked at ``asked_hz``."""

    asked_hz: float
    requests: int = 0  # rate requests made (each one asks every stream)
    settled: dict[str, float] | None = None  # the rates accepted as what the autopilot gives
    warned: bool = False
    _attempt: int = 0  # asks since the last (re)start of the negotiation
    _next_s: float = math.inf  # when the next judgement is due
    history: list[dict] = field(default_factory=list)  # (time, why) of every request

    def asked(self, now_s: float, why: str = "start") -> None:
        """A request was just sent (the first one, or one this negotiator decided)."""
        self.requests += 1
        self._attempt += 1
        self.history.append({"time_s": round(now_s, 3), "why": why})
        k = self._attempt - 1
        self._next_s = now_s + (RETRY_DELAYS_S[k] if k < len(RETRY_DELAYS_S) else SETTLE_WAIT_S)

    def restart(self) -> None:
        """The autopilot restarted (its streams are back to their defaults): negotiate anew."""
        self.settled = None
        self._attempt = 0
        self._next_s = -math.inf

    def low(self, rates: dict[str, float]) -> list[str]:
        return [k for k, r in rates.items() if r < LOW_SHARE * self.asked_hz]

    def update(self, now_s: float, rates: dict[str, float]) -> RateDecision:
        """A measurement of every stream's rate (Hz on the autopilot's clock) at ``now_s``."""
        if not rates:
            return RateDecision()
        low = self.low(rates)
        if not low:
            was = self.settled
            self.settled, self._attempt, self._next_s = None, 0, -math.inf  # a drop: ask at once
            if was is not None:
                return RateDecision(info=f"telemetry now at the rate asked ({_rates(rates)})")
            return RateDecision()
        if self.settled is not None:
            if not self._changed(rates):
                return RateDecision()
            before = self.settled
            self.settled, self._attempt, self._next_s = None, len(RETRY_DELAYS_S), -math.inf
            return RateDecision(
                request=True,
                info=f"telemetry rate changed ({_rates(before)} -> {_rates(rates)}); asking again",
            )
        if now_s < self._next_s:
            return RateDecision()
        if self._attempt <= len(RETRY_DELAYS_S):
            return RateDecision(request=True)
        self.settled = dict(rates)
        if self.warned:
            return RateDecision(info=f"telemetry settled at {_rates(rates)}")
        self.warned = True
        return RateDecision(
            warning=(
                f"the autopilot holds telemetry at {_rates(rates)} (asked {self.asked_hz:g} Hz "
                f"{self.requests} times): using that rate, asking again only if it changes"
            )
        )

    def _changed(self, rates: dict[str, float]) -> bool:
        assert self.settled is not None
        for k, r in rates.items():
            was = self.settled.get(k, 0.0)
            if abs(r - was) > CHANGE_SHARE * max(was, 1e-9):
                return True
        return False


def pose_limits(
    rates: dict[str, float], max_gap_s: float, pose_wait_s: float
) -> tuple[float, float]:
    """(largest pose gap bridged, frame wait for its pose) for the slowest measured stream: the
    configured values, raised to ``GAP_PERIODS`` / ``WAIT_PERIODS`` sample periods when the
    telemetry is slower than they assume (never lowered; a dead stream changes nothing)."""
    alive = [r for r in rates.values() if r > 0.0]
    if not alive:
        return max_gap_s, pose_wait_s
    period = 1.0 / min(alive)
    return max(max_gap_s, GAP_PERIODS * period), max(pose_wait_s, WAIT_PERIODS * period)


def silence_limit(gaps_s: Sequence[float], silence_s: float) -> float:
    """How long the link may be quiet before the autopilot counts as silent: ``silence_s``, or
    ``SILENCE_SPACING`` times the second-longest of the recent gaps between its packets when it
    sends that sparsely (a 1.5 Hz link is not silent between two samples); the longest is left
    out, so one outage among the ``SILENCE_GAPS`` gaps the link keeps does not raise the limit.
    Until 32 gaps are known (just after connecting) the spacing is unknown and the link is given
    ``SILENCE_UNKNOWN_S``."""
    if len(gaps_s) < 32:
        return max(silence_s, SILENCE_UNKNOWN_S)
    return max(silence_s, SILENCE_SPACING * float(np.sort(np.asarray(gaps_s, float))[-2]))


def _rates(rates: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.1f} Hz" for k, v in rates.items())
