"""The rate negotiator's back-off and the pose limits sized to the rate obtained (pure)."""

from __future__ import annotations

import itertools

import pytest

from companion.link.rates import RateNegotiator, pose_limits, silence_limit

STREAMS = ("ATTITUDE", "GLOBAL_POSITION_INT")


def _flight(neg: RateNegotiator, rate_at, until_s: float, window_s: float = 2.0):
    """Drive the negotiator as the link does (a measurement every window); what it decided."""
    neg.asked(0.0)
    warnings, infos, t = [], [], 0.0
    while t < until_s:
        t += window_s
        d = neg.update(t, {k: rate_at(t) for k in STREAMS})
        if d.request:
            neg.asked(t, "test")
        warnings += [d.warning] if d.warning else []
        infos += [d.info] if d.info else []
    return warnings, infos


def test_a_held_rate_is_asked_a_few_times_then_accepted_with_one_warning() -> None:
    neg = RateNegotiator(50.0)
    warnings, _ = _flight(neg, lambda t: 10.0, 120.0)
    times = [h["time_s"] for h in neg.history]
    assert neg.requests == len(times) <= 6
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert gaps == sorted(gaps) and gaps[-1] > gaps[0]  # growing intervals
    assert len(warnings) == 1 and "10.0 Hz" in warnings[0] and "asked 50 Hz" in warnings[0]
    assert neg.settled == {k: 10.0 for k in STREAMS}


def test_a_change_of_the_held_rate_asks_once_more_and_a_full_rate_clears_it() -> None:
    neg = RateNegotiator(50.0)
    warnings, infos = _flight(neg, lambda t: 10.0 if t < 60 else (4.0 if t < 90 else 50.0), 120.0)
    settled_requests = 4  # what a steady held rate costs (previous test)
    assert neg.requests == settled_requests + 1  # one for the drop to 4 Hz, none for 50 Hz
    assert len(warnings) == 1
    assert any("changed" in i for i in infos) and any("rate asked" in i for i in infos)
    assert neg.settled is None


def test_a_restart_negotiates_again() -> None:
    neg = RateNegotiator(50.0)
    _flight(neg, lambda t: 10.0, 40.0)
    before = neg.requests
    neg.restart()
    d = neg.update(42.0, {k: 10.0 for k in STREAMS})
    assert d.request and before == 4


def test_a_rate_at_the_asked_rate_never_asks_again() -> None:
    neg = RateNegotiator(50.0)
    warnings, _ = _flight(neg, lambda t: 48.0, 60.0)
    assert neg.requests == 1 and not warnings


@pytest.mark.parametrize(
    ("hz", "gap", "wait"), [(50.0, 0.5, 0.3), (10.0, 0.5, 0.3), (2.0, 1.25, 1.0)]
)
def test_pose_limits_follow_the_slowest_stream(hz: float, gap: float, wait: float) -> None:
    assert pose_limits({"A": hz, "B": 40.0}, 0.5, 0.3) == pytest.approx((gap, wait))
    assert pose_limits({"A": 0.0, "B": 0.0}, 0.5, 0.3) == (0.5, 0.3)  # no telemetry: unchanged


def test_silence_follows_the_packet_spacing_and_ignores_one_outage() -> None:
    dense = [0.02] * 31 + [5.0]  # 50 Hz, with one 5 s outage among the gaps
    assert silence_limit(dense, 0.4) == pytest.approx(0.4)
    sparse = [0.0, 0.67] * 16  # two messages every 0.67 s (a 1.5 Hz link)
    assert silence_limit(sparse, 0.4) == pytest.approx(1.5 * 0.67)
    assert silence_limit([0.02] * 20, 0.4) == 1.0  # spacing not known yet: a second


def test_stamp_clock_runs_between_samples_at_the_stamps_rate() -> None:
    from companion.link.clock import StampClock

    clock = StampClock(max_ahead_s=0.5)
    assert clock.now(0.0) is None
    for i in range(60):  # 10 Hz of stamps from a simulator sped up 4 times: 25 ms apart
        clock.add(0.1 * i, 0.025 * i)
    assert clock.rate() == pytest.approx(4.0)
    last_arrival = 0.025 * 59
    assert clock.now(last_arrival + 0.0125) == pytest.approx(5.9 + 0.05)  # half a period on
    assert clock.now(last_arrival + 10.0) == pytest.approx(5.9 + 0.5)  # a stalled stream: capped
    assert clock.now(last_arrival) == pytest.approx(5.9 + 0.5)  # never back
    assert clock.wait_s(5.9 + 0.5 + 0.04, 0.02) == pytest.approx(0.01)
    clock.reset()
    assert clock.now(5.0) is None
