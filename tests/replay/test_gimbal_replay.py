"""`companion replay` with a gimballed camera (issue 22): a real gimbal flight, recorded and
replayed. A pymavlink ground station on UDP asks `flightsim run --record` for the gimbal's
attitude at 20 Hz and keeps pointing the camera at the car (GIMBAL_MANAGER_SET_PITCHYAW, so the
gimbal really moves) while the simulator writes camera.mp4, frames.csv (with the gimbal's angles
at each exposure) and flight.tlog (everything it sent). Replayed on the tlog's gimbal attitudes
the estimate follows the car; replayed as if the camera were fixed (the same config without
``[camera.gimbal]``) the frames land elsewhere and the error grows; replayed on the frames
file's angles (a tlog with the gimbal's messages taken out) or on DataFlash MNT records it
agrees with the tlog replay."""

from __future__ import annotations

import json
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")  # the gimbal's messages are MAVLink 2 only
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from camera.pointing import look_at
from companion.cli import main
from companion.link.gimbal import send_pitchyaw
from tests.sitl.conftest import ROOT, SitlProcess, free_port

from .dataflash import tlog_to_dataflash
from .test_replay import one_line_error

SCENARIO = ROOT / "tests" / "data" / "e2e_gimbal.toml"
SIM_S = 30.0  # seconds of sim time flown (at speedup 3)


@dataclass(frozen=True)
class GimbalFlight:
    dir: Path
    video: Path
    frames: Path
    tlog: Path
    truth: Path
    config: Path  # the scenario (with [camera.gimbal])
    fixed: Path  # the same without [camera.gimbal]: a replay that ignores the gimbal


def _without_gimbal_table(text: str) -> str:
    """The scenario's TOML with its [camera.gimbal] table cut out."""
    head, rest = text.split("[camera.gimbal]\n", 1)
    return head + rest[rest.index("\n[") + 1 :]


def _tlog_without(tlog: Path, out: Path, kind: str) -> int:
    """A copy of a tlog without the messages of ``kind`` (a log where they were not logged);
    how many were left out."""
    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    dropped = 0
    with out.open("wb") as fh:
        while (m := conn.recv_msg()) is not None:
            if m.get_type() == "BAD_DATA":
                continue
            if m.get_type() == kind:
                dropped += 1
                continue
            fh.write(struct.pack(">Q", int(m._timestamp * 1e6)) + m.get_msgbuf())
    conn.close()
    return dropped


def _truth_now(truth: Path) -> dict | None:
    """The newest complete record of a truth.jsonl being written."""
    lines = truth.read_text().splitlines() if truth.is_file() else []
    for line in reversed(lines):
        try:
            return json.loads(line)
        except json.JSONDecodeError:
            continue
    return None


def _operate_gimbal(conn, sim: SitlProcess, wall_s: float) -> int:
    """A camera operator on a ground station: asks for the gimbal's attitude at 20 Hz and points
    the camera at the car (from the simulator's truth) about 5 times a second until the flight
    ends; how many pointing commands were sent."""
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    conn.wait_heartbeat(timeout=30)
    conn.mav.command_long_send(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, 50_000, 0, 0, 0, 0, 0,
    )  # fmt: skip
    sent = 0
    deadline = time.monotonic() + wall_s
    while sim.proc.poll() is None and time.monotonic() < deadline:
        while conn.recv_match(blocking=False) is not None:
            pass
        now = _truth_now(sim.out / "truth.jsonl")
        if now is not None:
            uav, target = now["aircraft"], now["target"]["position_ne"]
            pitch, yaw = look_at(uav["position_ned"], uav["yaw"], [*target, 0.0])
            sent += send_pitchyaw(lambda fn, *a: fn(*a), conn.mav, 1, 0, pitch, yaw)
        time.sleep(0.2)
    return sent


@pytest.fixture(scope="session")
def gimbal_flight(tmp_path_factory) -> GimbalFlight:
    d = tmp_path_factory.mktemp("gimbal_flight")
    port = free_port()
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, dialect="ardupilotmega"
    )
    sim = SitlProcess(
        [
            *(str(SCENARIO), "--record", "--duration", str(SIM_S), "--speedup", "3"),
            *("--video-port", "-1", "--mavlink", f"udpout:127.0.0.1:{port}", "--wait-for-peer"),
        ],
        d / "sim",
    )
    try:
        sim.wait_ready()
        sent = _operate_gimbal(conn, sim, wall_s=240.0)
        rc = sim.proc.wait(timeout=60)
    finally:
        sim.stop()
        conn.close()
    assert rc == 0, sim.log()[-3000:]
    assert sent >= 20
    fixed = d / "fixed.toml"
    fixed.write_text(_without_gimbal_table(SCENARIO.read_text()))
    return GimbalFlight(
        d,
        sim.out / "camera.mp4",
        sim.out / "frames.csv",
        sim.out / "flight.tlog",
        sim.out / "truth.jsonl",
        SCENARIO,
        fixed,
    )


def _replay(flight: GimbalFlight, out: Path, config: Path, tlog: Path | None = None) -> dict:
    rc = main(
        [
            *("replay", "--video", str(flight.video), "--telemetry", str(tlog or flight.tlog)),
            *(
                "--frames",
                str(flight.frames),
                "--config",
                str(config),
                "--truth",
                str(flight.truth),
            ),
            *("--out", str(out), "--no-overlay", "--no-plots"),
        ]
    )
    assert rc == 0
    return json.loads((out / "summary.json").read_text())


def _frames(out: Path) -> dict[int, dict]:
    steps = [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]
    return {s["video_frame"]: s for s in steps if s.get("kind") == "frame"}


@pytest.fixture(scope="session")
def on_tlog(gimbal_flight, tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("replay_gimbal_tlog")
    return _replay(gimbal_flight, out, gimbal_flight.config), out


@pytest.mark.e2e
def test_the_recording_has_a_moving_gimbal(gimbal_flight):
    rows = np.genfromtxt(gimbal_flight.frames, delimiter=",", names=True)
    pitch = rows["gimbal_pitch_rad"]
    assert np.all(np.isfinite(pitch))
    assert pitch.max() - pitch.min() > 0.3  # look-at took it well off the nadir
    assert np.ptp(rows["gimbal_yaw_rad"]) > 0.05


@pytest.mark.e2e
def test_replay_places_frames_on_the_tlog_gimbal_attitude_and_tracks(on_tlog):
    s, _ = on_tlog
    assert s["gimbal_source"] == "log GIMBAL_DEVICE_ATTITUDE_STATUS"
    assert s["telemetry_counts"]["gimbal_samples"] >= 10 * s["video_time_s"]  # 20 Hz asked
    assert s["frames_no_gimbal"] <= 0.02 * s["frames_read"]
    assert s["frames_processed"] >= 0.9 * s["frames_read"]
    assert s["detections"] >= 20
    rms = s["score"]["rms_position_error_m_after_acquisition"]
    assert rms is not None and rms < 25.0, s["score"]


@pytest.mark.e2e
def test_a_replay_that_ignores_the_gimbal_is_worse(gimbal_flight, on_tlog, tmp_path):
    s_gimbal, out_gimbal = on_tlog
    s_fixed = _replay(gimbal_flight, tmp_path / "fixed", gimbal_flight.fixed)
    assert s_fixed["gimbal_source"] is None and s_fixed["frames_no_gimbal"] == 0
    # the same frames, placed on a nadir camera: the footprint is elsewhere
    a, b = _frames(out_gimbal), _frames(tmp_path / "fixed")
    both = sorted(set(a) & set(b))
    assert len(both) >= 0.9 * len(a)
    r_gimbal = s_gimbal["score"]["rms_position_error_m_after_acquisition"]
    r_fixed = s_fixed["score"]["rms_position_error_m_after_acquisition"]
    assert r_fixed is None or r_fixed > 2.0 * r_gimbal, (r_fixed, r_gimbal)


def _assert_agree(s_a: dict, out_a: Path, s_b: dict, out_b: Path) -> None:
    """Two replays of one flight on the gimbal attitudes from two sources: the same frames
    placed on nearly the same angles, nearly the same estimates and score."""
    a, b = _frames(out_a), _frames(out_b)
    both = sorted(set(a) & set(b))
    assert len(both) >= 0.95 * len(a)
    angles = np.array([[a[i]["gimbal"][k] - b[i]["gimbal"][k] for k in ("pitch", "yaw")]
                       for i in both])  # fmt: skip
    assert np.percentile(np.abs(angles), 95) < np.radians(1.0), np.abs(angles).max(axis=0)
    gap = [np.linalg.norm(np.subtract(a[i]["estimate"]["mean_ne"], b[i]["estimate"]["mean_ne"]))
           for i in both]  # fmt: skip
    assert np.median(gap) < 3.0, np.percentile(gap, [50, 90])
    r_a = s_a["score"]["rms_position_error_m_after_acquisition"]
    r_b = s_b["score"]["rms_position_error_m_after_acquisition"]
    assert r_b is not None and abs(r_b - r_a) < 0.25 * r_a + 1.0, (r_b, r_a)
    assert abs(s_b["detections"] - s_a["detections"]) <= 0.1 * s_a["detections"] + 2


@pytest.mark.e2e
def test_frames_file_attitudes_agree_with_the_tlog_ones(gimbal_flight, on_tlog, tmp_path):
    s_tlog, out_tlog = on_tlog
    bare = tmp_path / "no_gimbal.tlog"
    assert _tlog_without(gimbal_flight.tlog, bare, "GIMBAL_DEVICE_ATTITUDE_STATUS") > 0
    s_csv = _replay(gimbal_flight, tmp_path / "csv", gimbal_flight.config, tlog=bare)
    assert s_csv["gimbal_source"] == "frames file gimbal_pitch_rad,gimbal_yaw_rad"
    assert s_csv["frames_no_gimbal"] == 0
    _assert_agree(s_tlog, out_tlog, s_csv, tmp_path / "csv")


@pytest.mark.e2e
def test_dataflash_mnt_attitudes_agree_with_the_tlog_ones(gimbal_flight, on_tlog, tmp_path):
    s_tlog, out_tlog = on_tlog
    bin_path = tmp_path / "flight.bin"
    tlog_to_dataflash(gimbal_flight.tlog, bin_path, mount=True)
    s_bin = _replay(gimbal_flight, tmp_path / "bin", gimbal_flight.config, tlog=bin_path)
    assert s_bin["telemetry_kind"] == "dataflash" and s_bin["gimbal_source"] == "log MNT"
    assert s_bin["frames_no_gimbal"] <= 0.02 * s_bin["frames_read"]
    _assert_agree(s_tlog, out_tlog, s_bin, tmp_path / "bin")


@pytest.mark.e2e
def test_a_gimbal_config_without_any_gimbal_attitude_is_one_error_line(
    gimbal_flight, tmp_path, capsys
):
    bare = tmp_path / "no_gimbal.tlog"
    _tlog_without(gimbal_flight.tlog, bare, "GIMBAL_DEVICE_ATTITUDE_STATUS")
    frames = tmp_path / "frames.csv"
    rows = gimbal_flight.frames.read_text().splitlines()
    frames.write_text("\n".join(",".join(r.split(",")[:2]) for r in rows) + "\n")  # no angles
    rc = main(
        [
            *("replay", "--video", str(gimbal_flight.video), "--telemetry", str(bare)),
            *("--frames", str(frames), "--config", str(gimbal_flight.config)),
            *("--out", str(tmp_path / "out"), "--no-overlay", "--no-plots"),
        ]
    )
    err = one_line_error(capsys)
    assert rc == 2 and "[camera.gimbal]" in err and str(bare) in err, err
    assert not (tmp_path / "out").exists()  # an input error before anything is written
