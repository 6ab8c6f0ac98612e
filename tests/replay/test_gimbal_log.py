"""The replay's gimbal stream (companion/replay/gimbal_log.py) on logs written here: pymavlink's
own GIMBAL_DEVICE_ATTITUDE_STATUS messages across an autopilot reboot, DataFlash MNT records
read back by pymavlink's DFReader, and the frames file's gimbal columns."""

from __future__ import annotations

import math
import os
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.link.gimbal import YAW_IN_EARTH_FRAME, YAW_IN_VEHICLE_FRAME
from companion.replay.inputs import Series, TelemetryLog, read_frames_csv, read_telemetry
from infotrack.geodesy import Home
from infotrack.quaternion import quaternion_from_euler as euler_to_quaternion

from .dataflash import DataFlashWriter

HOME = Home(47.3977, 8.5456, 488.0)


def _attitude_status(t_ms: int, pitch: float, yaw: float, flags: int, heading: float):
    q = euler_to_quaternion(0.0, pitch, yaw)
    nan = math.nan
    return mavlink.MAVLink_gimbal_device_attitude_status_message(
        1, 154, t_ms, flags, list(q), nan, nan, nan, 0, heading, nan, 0
    )


def _log(boots: list[tuple[float, float]], gimbal: list) -> TelemetryLog:
    """A tlog's content: 10 Hz attitude (heading 0.3 rad) and position per boot (start, end s)."""
    att, pos = Series("attitude"), Series("position")
    for start, end in boots:
        for t in np.arange(start, end, 0.1):
            att.add(t, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0)
            pos.add(t, HOME.lat_deg, HOME.lon_deg, HOME.alt_m + 150.0, 150.0, 0.0, 0.0, 0.0)
    out = TelemetryLog(Path("x.tlog"), "tlog", att, pos, HOME, "test", Counter(), [])
    for m in gimbal:
        out.gimbal.add_message(m)
    return out


def test_the_gimbal_stream_follows_an_autopilot_reboot():
    flags = YAW_IN_VEHICLE_FRAME
    first = [_attitude_status(int(t * 1000), -0.5, 0.2, flags, 0.3) for t in np.arange(0, 30, 0.05)]
    second = [
        _attitude_status(int(t * 1000), -1.0, -0.4, flags, 0.3) for t in np.arange(0, 20, 0.05)
    ]
    tl = _log([(0.0, 30.0), (0.0, 20.0)], first + second)
    hist, _, counts, boots = tl.pose_history(HOME, 0.5)
    assert boots.count == 1
    assert counts["gimbal_samples"] == len(first) + len(second)
    _, pitch, yaw = hist.gimbal_at(10.0)
    assert (pitch, yaw) == pytest.approx((-0.5, 0.2), abs=1e-6)
    later = boots.line_time(1, 10.0)  # 10 s into the second boot, on the replay clock
    assert later > 30.0
    _, pitch, yaw = hist.gimbal_at(later)
    assert (pitch, yaw) == pytest.approx((-1.0, -0.4), abs=1e-6)
    assert hist.gimbal_at(30.0 + 0.5 * (later - 10.0 - 30.0)) is None  # nothing across the reboot


def test_an_earth_frame_yaw_is_turned_into_the_vehicle_frame():
    flags = YAW_IN_EARTH_FRAME
    msgs = [_attitude_status(int(t * 1000), -0.7, 1.0, flags, 0.3) for t in np.arange(0, 5, 0.05)]
    hist, _, counts, _ = _log([(0.0, 5.0)], msgs).pose_history(HOME, 0.5)
    _, pitch, yaw = hist.gimbal_at(2.0)
    assert (pitch, yaw) == pytest.approx((-0.7, 0.7), abs=1e-6)  # 1.0 from north, heading 0.3
    assert counts.get("bad_gimbal_device_attitude_status", 0) == 0


def _dataflash_with_mount(path: Path, yaw_b: float, yaw_e: float, pitch: float = -60.0) -> None:
    w = DataFlashWriter(path, ("ATT", "POS", "ORGN", "MNT"))
    w.write("ORGN", 0, 0, int(HOME.lat_deg * 1e7), int(HOME.lon_deg * 1e7), HOME.alt_m)
    for k in range(100):
        t_us = k * 100_000
        w.write("ATT", t_us, 0.0, 0.0, 30.0)
        w.write("POS", t_us, int(HOME.lat_deg * 1e7), int(HOME.lon_deg * 1e7), 638.0, 150.0)
        w.write("MNT", t_us + 50_000, 0, 0.0, 0.0, pitch, pitch, yaw_b, yaw_b, yaw_e, yaw_e)
    w.write("MNT", 99 * 100_000 + 60_000, 0, 0.0, 0.0, math.nan, math.nan, 0.0, 0.0, 0.0, 0.0)
    w.close()


def test_dataflash_mnt_body_frame_yaw(tmp_path):
    path = tmp_path / "mount.bin"
    _dataflash_with_mount(path, yaw_b=20.0, yaw_e=50.0)
    tl = read_telemetry(path)
    assert tl.gimbal.source == "log MNT" and len(tl.gimbal) == 101
    hist, _, counts, _ = tl.pose_history(HOME, 0.5)
    assert counts["gimbal_samples"] == 100 and counts["bad_mnt"] == 1  # the NaN pitch
    _, pitch, yaw = hist.gimbal_at(4.0)
    assert (pitch, yaw) == pytest.approx((math.radians(-60.0), math.radians(20.0)), abs=1e-5)


def test_dataflash_mnt_earth_frame_yaw_only(tmp_path):
    path = tmp_path / "mount.bin"
    _dataflash_with_mount(path, yaw_b=math.nan, yaw_e=50.0)
    hist, _, _, _ = read_telemetry(path).pose_history(HOME, 0.5)
    _, pitch, yaw = hist.gimbal_at(4.0)
    assert pitch == pytest.approx(math.radians(-60.0), abs=1e-5)
    assert yaw == pytest.approx(math.radians(50.0 - 30.0), abs=1e-5)  # from north - heading


def test_frames_file_gimbal_columns(tmp_path):
    p = tmp_path / "frames.csv"
    rows = ["seq,time_us,gimbal_pitch_rad,gimbal_yaw_rad", "0,100000,-1.2,0.1", "1,200000,nan,0.2"]
    p.write_text("\n".join([*rows, "2,300000,-1.0,x", "3,400000,-0.9,-0.3"]) + "\n")
    f = read_frames_csv(p)
    assert f.gimbal_of(0) == pytest.approx((0.0, -1.2, 0.1))
    assert f.gimbal_of(1) is None and f.gimbal_of(2) is None  # unknown: not placed
    assert f.gimbal_of(3) == pytest.approx((0.0, -0.9, -0.3))
    assert f.gimbal_of(4) is None
    plain = tmp_path / "plain.csv"
    plain.write_text("seq,time_us\n0,100000\n")
    assert read_frames_csv(plain).gimbal_of(0) is None
