"""The estimate as a ground station on the aircraft's network receives it from the companion's
link: CAMERA_TRACKING_GEO_STATUS, NAMED_VALUE_FLOAT ENTROPY / PDETECT and, when asked, an
ADSB_VEHICLE; a non-finite estimate is refused and counted. Real pymavlink over real UDP."""

from __future__ import annotations

import time

import pytest

from tests.link.conftest import until
from tests.link.fake_autopilot import mavlink


def test_the_estimate_reaches_the_network_as_a_ground_station_reads_it(link_and_peer):
    link, peer = link_and_peer
    link.publish_estimate(47.3980001, 8.5460002, 488.0, 4.5, (3.0, -4.0), 2.25, 0.625, adsb=True)
    geo = until(lambda: peer.last.get("CAMERA_TRACKING_GEO_STATUS"))
    assert geo.tracking_status & mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    assert (geo.lat, geo.lon) == (473980001, 85460002)
    assert geo.alt == pytest.approx(488.0)
    assert geo.h_acc == pytest.approx(4.5)
    assert (geo.vel_n, geo.vel_e) == pytest.approx((3.0, -4.0))
    until(lambda: "PDETECT" if sum(k == "NAMED_VALUE_FLOAT" for k in peer.received) >= 2 else None)
    adsb = until(lambda: peer.last.get("ADSB_VEHICLE"))
    assert (adsb.lat, adsb.lon) == (473980001, 85460002)
    assert adsb.altitude == 488000
    assert adsb.heading == pytest.approx(100 * (360 - 53.13), abs=2)  # north 3, east -4
    assert adsb.hor_velocity == 500  # 5 m/s in cm/s
    assert adsb.callsign == "TARGET"


def test_without_adsb_no_adsb_and_a_nan_estimate_is_refused(link_and_peer):
    link, peer = link_and_peer
    link.publish_estimate(float("nan"), 8.5, 488.0, 4.0, (0.0, 0.0), 1.0, 0.5)
    assert link.status.counters["estimates_refused"] == 1
    link.publish_estimate(47.398, 8.546, 488.0, 4.0, (0.0, 0.0), 1.0, 0.5)
    until(lambda: peer.last.get("CAMERA_TRACKING_GEO_STATUS"))
    time.sleep(0.3)
    assert "ADSB_VEHICLE" not in peer.received
    assert peer.received.count("CAMERA_TRACKING_GEO_STATUS") == 1
