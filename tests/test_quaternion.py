"""The one attitude quaternion of the simulator and the companion (infotrack/quaternion.py)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.link.gimbal import quaternion_to_euler
from infotrack.quaternion import euler_from_quaternion, quaternion_from_euler

angles = st.floats(-1.4, 1.4)


@given(angles, angles, st.floats(-3.1, 3.1))
def test_quaternion_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = quaternion_from_euler(roll, pitch, yaw)
    assert math.isclose(sum(v * v for v in q), 1.0, rel_tol=1e-9)
    r, p, y = euler_from_quaternion(q)
    assert r == pytest.approx(roll, abs=1e-9)
    assert p == pytest.approx(pitch, abs=1e-9)
    assert math.remainder(y - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_a_quarter_turn_of_roll_is_the_textbook_quaternion() -> None:
    w, x, y, z = quaternion_from_euler(math.pi / 2, 0.0, 0.0)
    assert (w, x, y, z) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0))
    w, x, y, z = quaternion_from_euler(0.0, 0.0, math.pi / 2)  # yaw east
    assert (w, x, y, z) == pytest.approx((math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)))


def test_the_companion_normalises_what_it_reads_and_refuses_no_rotation() -> None:
    q = [2.0 * v for v in quaternion_from_euler(0.2, -0.3, 1.0)]
    assert quaternion_to_euler(q) == pytest.approx((0.2, -0.3, 1.0))
    with pytest.raises(ValueError):
        quaternion_to_euler([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        quaternion_to_euler([math.nan, 0.0, 0.0, 1.0])
