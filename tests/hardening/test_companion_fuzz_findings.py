"""What `benchmarks/fuzz.py --target companion` found in the companion, each reproduced small.

- A HEARTBEAT forged with the autopilot's ids but another vehicle type or firmware (the fuzz
  mix's type 255 / autopilot 255 / mode 2**32-1 among them) was taken as the autopilot's: its
  mode released the engagement in the middle of the flood.
- An ATTITUDE with sane roll and pitch but an impossible yaw or body rate, or a
  GLOBAL_POSITION_INT off the globe, stamped a little ahead of the real stream, was taken: the
  real samples behind it were dropped as out of order (the setpoints, due on the newest stamp,
  paused), frames were posed towards it, and a receive thread lagging in the flood then saw the
  real stream as a clock restart (two "reboots" in one attacked flight).
- Airspeed limits read from a forged PARAM_VALUE (AIRSPEED_MAX 1e30) would have let a
  DO_CHANGE_SPEED go to any value.
- A frame header announcing gigabytes made the frame reader swallow the rest of the stream as
  one payload (asking the socket for the whole size at once): the video was gone for good.
- A whole, valid frame of another size than the camera's (twice as wide and tall) was read
  with the camera's geometry: its pixels gave bearings that were not the target's.
"""

from __future__ import annotations

import socket
import threading
import time

import cv2
import numpy as np
import pytest
from pymavlink import mavutil

from companion.link.mavlink_link import AutopilotLink
from companion.link.pose_history import PoseHistory
from companion.link.profiles import profile_for
from companion.pipeline.builders import build_filter, build_motion, build_sensor, estimator_name
from companion.pipeline.config import load_companion_config
from companion.pipeline.tracker_loop import FrameTracker
from companion.video.sources import SimStreamSource
from flightsim.scenario import load_scenario
from flightsim.sim import Simulation
from infotrack.frame_wire import (
    ENCODINGS,
    encode_frame,
    pack_header,
    read_frame,
)
from tests.link.fake_autopilot import FakeAutopilot
from tests.sitl.conftest import free_port

mavlink = mavutil.mavlink
GUIDED, LOITER = 15, 12


# ------------------------------------------------------------------------ forged heartbeats
def _wait(cond, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


@pytest.fixture
def forged_link():
    """The companion's link to a scripted ArduPilot peer in GUIDED, plus a forger's socket;
    yields (link, peer, send): ``send(msg)`` packs ``msg`` with the autopilot's ids (1/1)."""
    port = free_port()
    link = AutopilotLink(f"udpin:127.0.0.1:{port}", telemetry_hz=20.0)
    peer = FakeAutopilot(port, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, GUIDED)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        link.open(wait_s=10.0)
        yield link, peer, lambda msg: tx.sendto(bytes(msg.pack(enc)), ("127.0.0.1", port))
    finally:
        tx.close()
        link.close()
        peer.close()


def test_a_heartbeat_of_another_vehicle_on_the_autopilot_ids_changes_no_mode(forged_link) -> None:
    link, peer, send = forged_link
    forged = [  # (type, autopilot, mode): the fuzz mix's, a quadrotor, a PX4, a rover
        (255, 255, 2**32 - 1),
        (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, LOITER),
        (mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_PX4, 4 << 16),
        (mavlink.MAV_TYPE_GROUND_ROVER, 0, 0),
    ]
    assert link.status.custom_mode == GUIDED
    for _ in range(20):
        for hb_type, autopilot, mode in forged:
            send(mavlink.MAVLink_heartbeat_message(hb_type, autopilot, 0x81, mode, 4, 3))
        time.sleep(0.01)
    assert _wait(lambda: link.status.counters["foreign_heartbeats"] >= 60)
    assert link.status.custom_mode == GUIDED
    assert link.status.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    peer.custom_mode = LOITER  # the autopilot's own mode change is still seen
    assert _wait(lambda: link.status.custom_mode == LOITER)


# ------------------------------------------------------------------------------ frame wire
def _image(w: int = 64, h: int = 48) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2] = (40, 120, 60)
    img[h // 2 :, w // 2 :] = (200, 30, 30)
    return img


@pytest.fixture
def pair():
    a, b = socket.socketpair()
    a.settimeout(5.0)
    b.settimeout(5.0)
    yield a, b
    a.close()
    b.close()


def test_a_header_announcing_gigabytes_is_refused_before_any_payload_is_read(pair) -> None:
    tx, rx = pair
    payload = encode_frame(1, 0.1, _image())[28:]
    tx.sendall(pack_header(1, 100_000, ENCODINGS["jpeg"], 64, 48, 3_000_000_000) + payload)
    tx.sendall(encode_frame(2, 0.2, _image()))
    with pytest.raises(ValueError, match="payload bytes"):
        read_frame(rx)
    raw = pack_header(3, 0, ENCODINGS["raw"], 64, 48, 64 * 48 * 3 + 1)
    tx.sendall(raw)
    rx.recv(1 << 16)  # drop what is left (the reader would reconnect)
    tx.sendall(raw)
    with pytest.raises(ValueError, match="payload bytes"):  # raw: exactly w * h * 3
        read_frame(rx)


def test_the_sim_stream_resumes_after_a_gigabyte_claim() -> None:
    """The source drops the connection at the absurd header and, reconnected, reads on."""
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(2)
    srv.settimeout(10.0)

    def serve() -> None:
        try:
            c1, _ = srv.accept()
            try:
                c1.sendall(encode_frame(0, 0.0, _image()))
                c1.sendall(pack_header(1, 100_000, ENCODINGS["jpeg"], 64, 48, 2**32 - 1))
                for seq in range(2, 40):  # what the old reader swallowed as the claimed payload
                    c1.sendall(encode_frame(seq, seq * 0.1, _image()))
            except OSError:
                pass  # the reader hung up at the absurd header
            c2, _ = srv.accept()
            for seq in range(40, 43):
                c2.sendall(encode_frame(seq, seq * 0.1, _image()))
            time.sleep(1.0)
            c1.close()
            c2.close()
        except OSError:
            pass

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    src = SimStreamSource("127.0.0.1", srv.getsockname()[1], retry_s=0.1).start()
    seqs: list[int] = []
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and (not seqs or seqs[-1] < 42):
            fr = src.read(timeout=0.1)
            if fr is not None:
                seqs.append(fr.seq)
    finally:
        src.close()
        srv.close()
        thread.join(timeout=5.0)
    assert seqs[0] == 0 and seqs[-3:] == [40, 41, 42]
    assert src.counters["corrupt"] >= 1 and src.counters["reconnects"] >= 1


# ----------------------------------------------------------------------------- the tracker
def test_a_frame_not_of_the_camera_size_is_counted_and_not_looked_at() -> None:
    cfg = load_companion_config("demo")
    sim = Simulation(load_scenario("demo"), vehicle="kinematic", camera="rendered")
    sim.reset(seed=4)
    tracker = FrameTracker(
        build_filter(cfg, build_motion(cfg), np.random.default_rng(4)),
        build_sensor(cfg),
        cfg.classifier,
        cfg.camera,
        estimator_name(cfg),
    )
    frames = []
    while len(frames) < 2:
        frames += sim.tick()
    first, second = frames[:2]
    before = tracker.pf.particles.positions.copy()
    big = cv2.resize(first.image, (2 * first.image.shape[1], 2 * first.image.shape[0]))
    assert tracker.process(first.time_s, big, first.pose) is None
    assert tracker.counters["wrong_size"] == 1 and tracker.counters["frames"] == 0
    assert np.array_equal(tracker.pf.particles.positions, before)
    assert tracker.process(second.time_s, second.image, second.pose) is not None


# ------------------------------------------------------------------- forged telemetry values
def test_an_attitude_no_aircraft_has_is_rejected_and_does_not_block_the_real_stream() -> None:
    """A forged ATTITUDE stamped 1 s ahead with sane roll and pitch but a yaw of 1e30 (or body
    rates of 1e30) was taken: for that second every real sample was 'out of order' and the
    frames were posed by interpolating towards it."""
    poses = PoseHistory(max_gap_s=0.5)
    for k in range(10):
        assert poses.add_attitude(0.02 * k, 0.1, 0.0, 0.5)
    assert not poses.add_attitude(1.2, 0.1, 0.0, 1e30)
    assert not poses.add_attitude(1.2, 0.1, 0.0, 0.5, (1e30, 0.0, 0.0))
    assert poses.rejected == 2
    assert poses.add_attitude(0.2, 0.1, 0.0, 0.5)  # the real stream goes on


def test_a_position_beyond_the_globe_is_rejected_and_counted(forged_link) -> None:
    link, peer, send = forged_link
    link.wait_home(timeout_s=5.0)
    assert _wait(lambda: link.poses.latest_time() is not None)
    for k in range(10):  # stamped a little ahead of the peer's clock, off the globe
        ahead_ms = int((time.monotonic() - peer.t0) * 1000) + 300 + 10 * k
        send(
            mavlink.MAVLink_global_position_int_message(
                ahead_ms, 2_000_000_000, -1_900_000_000, 0, 150_000, 0, 0, 0, 0
            )
        )
    assert _wait(lambda: link.status.counters["bad_position"] >= 10)
    time.sleep(0.5)
    t = link.poses.latest_time()
    for dt in np.linspace(-0.4, 0.0, 9):
        s = link.poses.sample(t + dt)
        assert s is not None and np.linalg.norm(s.pose.position_ned[:2]) < 10_000.0


def test_airspeed_limits_that_are_no_airspeed_are_not_used() -> None:
    link = AutopilotLink("udpin:127.0.0.1:0")
    link.profile = profile_for(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    link.status.params.update({"AIRSPEED_MIN": 14.0, "AIRSPEED_MAX": 25.0})
    assert link.airspeed_limits() == (14.0, 25.0)
    link.status.params.update({"AIRSPEED_MIN": 900.0, "AIRSPEED_MAX": 1e30})  # forged
    assert link.airspeed_limits() != (900.0, 1e30)
    assert link.airspeed_limits() is None or link.airspeed_limits()[1] <= 150.0
