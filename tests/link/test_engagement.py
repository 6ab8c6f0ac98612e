"""Engage / release state machine for both profiles."""

from companion.link.engagement import Engagement, SpeedCommandGate
from companion.link.profiles import ARDUPILOT, PX4

GUIDED, LOITER, FBWA = 15, 12, 5
OFFBOARD, HOLD = 6 << 16, (4 << 16) | (3 << 24)


def test_advisory_sends_nothing():
    e = Engagement(ARDUPILOT, engage=False)
    for k in range(50):
        d = e.update(k * 0.1, True, LOITER)
        assert not d.send_setpoint and d.mode_request is None
    assert e.on_exit(5.0, True, LOITER) is None


def test_arduplane_engage_then_pilot_takes_over():
    e = Engagement(ARDUPILOT, engage=True)
    d = e.update(0.0, True, LOITER)
    assert d.send_setpoint and d.mode_request == (1, GUIDED, 0)
    assert e.update(0.2, True, LOITER).mode_request is None  # waits retry_s before asking again
    assert e.update(1.1, True, LOITER).mode_request == (1, GUIDED, 0)
    assert e.update(1.3, True, GUIDED).send_setpoint and e.state == "engaged"
    d = e.update(1.5, True, FBWA)  # the pilot switched
    assert not d.send_setpoint and e.state == "released"
    for k in range(20):
        assert not e.update(2 + 0.1 * k, True, FBWA).send_setpoint  # never fights back
    assert e.on_exit(5.0, True, FBWA) is None


def test_px4_streams_before_offboard_switch():
    e = Engagement(PX4, engage=True)
    requests = []
    t = 0.0
    while t < 3.0:
        d = e.update(t, True, OFFBOARD if requests else HOLD)
        assert d.send_setpoint
        if d.mode_request:
            requests.append(t)
        t += 0.1
    assert requests and requests[0] >= PX4.pre_stream_s - 1e-9
    assert e.state == "engaged"
    assert e.on_exit(3.0, True, OFFBOARD) == (1, 4, 3)


def test_link_loss_stops_and_needs_a_new_engage():
    e = Engagement(ARDUPILOT, engage=True)
    e.update(0.0, True, GUIDED)
    assert e.state == "engaged"
    assert not e.update(0.5, False, GUIDED).send_setpoint and e.state == "link_lost"
    # link back: still not commanding until told
    for k in range(10):
        assert not e.update(1 + 0.1 * k, True, GUIDED).send_setpoint
    e.request_engage()
    assert e.update(3.0, True, GUIDED).send_setpoint and e.state == "engaged"


def _engaged(resume_s: float) -> Engagement:
    e = Engagement(ARDUPILOT, engage=True, resume_s=resume_s)
    e.update(0.0, True, GUIDED)
    assert e.state == "engaged"
    return e


def test_a_short_outage_resumes_when_the_autopilot_is_still_in_the_engage_mode():
    e = _engaged(resume_s=3.0)
    assert not e.update(1.0, False, GUIDED).send_setpoint and e.state == "link_lost"
    assert not e.update(2.5, False, GUIDED).send_setpoint  # still silent
    d = e.update(3.9, True, GUIDED)  # back 2.9 s after the loss, still GUIDED
    assert d.send_setpoint and d.mode_request is None and e.state == "engaged"
    assert e.resumed == 1
    assert [s for _, s in e.history] == ["engaged", "link_lost", "engaged"]


def test_a_long_outage_or_a_mode_change_waits_to_be_told():
    e = _engaged(resume_s=3.0)
    e.update(1.0, False, GUIDED)
    assert not e.update(4.1, True, GUIDED).send_setpoint  # 3.1 s: too long
    assert not e.update(4.2, True, GUIDED).send_setpoint and e.state == "link_lost"
    e = _engaged(resume_s=3.0)
    e.update(1.0, False, GUIDED)
    d = e.update(1.5, True, FBWA)  # the pilot took it meanwhile
    assert not d.send_setpoint and d.mode_request is None and e.state == "link_lost"
    assert not e.update(1.6, True, GUIDED).send_setpoint  # and later GUIDED is not ours either
    assert e.resumed == 0


def test_no_resume_of_what_was_not_engaged_or_was_released():
    e = Engagement(ARDUPILOT, engage=True, resume_s=3.0)
    e.update(0.0, True, LOITER)  # switching: not yet engaged
    e.update(0.5, False, LOITER)
    assert not e.update(1.0, True, GUIDED).send_setpoint and e.state == "link_lost"
    e = _engaged(resume_s=3.0)
    e.update(1.0, False, GUIDED)
    e.request_release()  # the operator's release during the outage wins
    d = e.update(1.5, True, GUIDED)
    assert not d.send_setpoint and e.state == "link_lost" and e.resumed == 0


def test_gives_up_when_mode_is_refused():
    e = Engagement(ARDUPILOT, engage=True, max_tries=3)
    asked = sum(e.update(0.5 * k, True, LOITER).mode_request is not None for k in range(20))
    assert asked == 3 and e.state == "advisory"


def test_pilot_mode_change_during_the_switch_is_respected():
    e = Engagement(ARDUPILOT, engage=True)
    assert e.update(0.0, True, LOITER).mode_request == (1, GUIDED, 0)
    assert not e.update(0.5, True, FBWA).send_setpoint  # the pilot chose FBWA meanwhile
    assert e.state == "released"
    assert all(e.update(1 + k, True, FBWA).mode_request is None for k in range(5))


def test_accepted_request_is_not_repeated_before_confirmation():
    e = Engagement(ARDUPILOT, engage=True, retry_s=1.0, confirm_s=3.0)
    assert e.update(0.0, True, LOITER).mode_request is not None
    # accepted but the heartbeat has not shown GUIDED yet: no second request within confirm_s
    assert all(e.update(0.1 * k, True, LOITER, ack=0).mode_request is None for k in range(1, 29))
    assert e.update(3.05, True, LOITER, ack=0).mode_request is not None
    # refused: asked again after retry_s
    e = Engagement(ARDUPILOT, engage=True)
    e.update(0.0, True, LOITER)
    assert e.update(1.05, True, LOITER, ack=4).mode_request is not None


def test_speed_gate_sends_only_engaged_on_change_refresh_and_reengagement():
    g = SpeedCommandGate(step_mps=0.5, refresh_s=5.0)
    assert g.decide(0.0, False, 18.0) is None  # advisory / released: nothing
    assert g.decide(0.1, True, 18.0) == 18.0
    assert g.decide(0.2, True, 18.0) is None
    assert g.decide(0.3, True, 18.4) is None  # below the step
    assert g.decide(0.4, True, 19.0) == 19.0
    assert g.decide(0.5, True, None) is None and g.decide(0.6, True, float("nan")) is None
    assert g.decide(5.3, True, 19.0) is None
    assert g.decide(5.4, True, 19.0) == 19.0  # repeated in case it was lost
    assert g.decide(6.0, False, 19.0) is None  # the pilot took over: the autopilot dropped it
    assert g.decide(6.1, True, 19.0) == 19.0  # re-engaged: sent afresh
    assert ARDUPILOT.speed_command and not PX4.speed_command


def test_release_request_hands_back_once_and_stops_commanding():
    e = Engagement(ARDUPILOT, engage=True)
    e.update(0.0, True, LOITER)
    assert e.update(0.2, True, GUIDED).send_setpoint and e.state == "engaged"
    e.request_release()
    d = e.update(0.3, True, GUIDED)
    assert not d.send_setpoint and d.mode_request == (1, LOITER, 0) and e.state == "released"
    for k in range(10):  # still GUIDED until the autopilot switches: nothing more is sent
        d = e.update(0.4 + 0.1 * k, True, GUIDED)
        assert not d.send_setpoint and d.mode_request is None
    e.request_engage()  # and it can be engaged again
    assert e.update(2.0, True, LOITER).mode_request == (1, GUIDED, 0)


def test_release_request_while_advisory_sends_nothing():
    e = Engagement(PX4, engage=False)
    e.request_release()
    d = e.update(0.0, True, HOLD)
    assert not d.send_setpoint and d.mode_request is None and e.state == "advisory"
