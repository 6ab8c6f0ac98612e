"""ArduPlane readings the endpoint copies: type_mask, base_mode, link URLs, signing keys."""

from __future__ import annotations

import hashlib
import math

import pytest
from hypothesis import strategies as st

from flightsim.mavlink.ardupilot import arduplane_base_mode, read_attitude_target
from flightsim.mavlink.common import mavlink
from flightsim.mavlink.endpoint import parse_link_url
from flightsim.mavlink.streams import Link
from infotrack.config import UserError
from infotrack.mavlink.signing import load_signing_key
from infotrack.quaternion import quaternion_from_euler

angles = st.floats(-1.4, 1.4)


def test_type_mask_read_as_arduplane() -> None:
    q = quaternion_from_euler(math.radians(20), math.radians(5), 1.0)
    # attitude used, all rates ignored, throttle ignored: roll and pitch (ArduPlane: q -> rpy)
    got = read_attitude_target(0b0100_0111, q, 0.7)
    assert got.keys() == {"roll", "pitch"}
    assert got["roll"] == pytest.approx(math.radians(20))
    assert got["pitch"] == pytest.approx(math.radians(5))
    # attitude ignored but roll-rate bit in use: ArduPlane still takes the roll from q
    assert read_attitude_target(0b1100_0110, q, 0.7).keys() == {"roll"}
    # throttle in use: thrust becomes throttle
    got = read_attitude_target(0b0000_0111, q, 0.7)
    assert got["throttle"] == pytest.approx(0.7)
    # everything ignored: nothing taken
    assert read_attitude_target(0xFF, q, 0.7) == {}


def test_base_mode_like_arduplane() -> None:
    f = mavlink
    nav = (
        f.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | f.MAV_MODE_FLAG_GUIDED_ENABLED
        | f.MAV_MODE_FLAG_STABILIZE_ENABLED
        | f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    )
    assert arduplane_base_mode(15, armed=True) == nav | f.MAV_MODE_FLAG_SAFETY_ARMED == 217
    assert arduplane_base_mode(12, armed=False) == nav == 89
    assert arduplane_base_mode(0, armed=False) == (
        f.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    )
    fbwa = arduplane_base_mode(5, armed=False)
    assert fbwa & f.MAV_MODE_FLAG_STABILIZE_ENABLED and not fbwa & f.MAV_MODE_FLAG_GUIDED_ENABLED


@pytest.mark.parametrize(
    "url", ["udpout:127.0.0.1:14550", "tcpin:127.0.0.1:5760", "udpin:127.0.0.1:0", "/dev/ttyS0"]
)
def test_link_urls_accepted(url: str) -> None:
    assert parse_link_url(url) == url


@pytest.mark.parametrize("url", ["14550", "udpout:127.0.0.1", "tcp:host:port", "ftp:1.2.3.4:5"])
def test_link_urls_rejected_in_one_line(url: str) -> None:
    with pytest.raises(UserError, match="--mavlink") as exc:
        parse_link_url(url)
    assert "\n" not in str(exc.value)


def test_stream_intervals_follow_groups_and_overrides() -> None:
    link = Link(0, "udpout:127.0.0.1:1", conn=None)
    assert link.intervals["ATTITUDE"] == pytest.approx(0.25)
    link.set_interval("ATTITUDE", 0.02, now_s=10.0)
    sent = [t / 50 for t in range(500, 600) if "ATTITUDE" in link.due(t / 50)]
    assert len(sent) == 100  # one per 20 ms tick for 2 s
    link.set_group_rate("EXTRA1", 2.0, now_s=20.0)  # REQUEST_DATA_STREAM resets the override
    assert link.intervals["ATTITUDE"] == pytest.approx(0.5)
    link.set_group_rate("EXTRA1", 0.0, now_s=20.0)
    assert link.intervals["ATTITUDE"] is None
    assert not any("ATTITUDE" in link.due(t / 50) for t in range(1000, 1200))


def test_signing_key_raw_or_passphrase(tmp_path) -> None:
    raw = bytes(range(32))
    (tmp_path / "raw.key").write_bytes(raw)
    assert load_signing_key(tmp_path / "raw.key") == raw
    (tmp_path / "pass.key").write_text("  correct horse battery\n")
    assert (
        load_signing_key(tmp_path / "pass.key") == hashlib.sha256(b"correct horse battery").digest()
    )
    (tmp_path / "empty.key").write_text("\n")
    with pytest.raises(UserError, match="empty"):
        load_signing_key(tmp_path / "empty.key")
    with pytest.raises(UserError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")
