"""End-to-end frame stream: `flightsim run` serves rendered frames on TCP 127.0.0.1 (issue 5).

Timestamps are monotonic, the period is 1/fps (+- 1 %), every frame is whole, and the colour
classifier finds the target in the frames where truth (truth.jsonl, the aircraft pose and target
position at the frame's own time) says it is in view. The --record outputs agree with the stream.
"""

from __future__ import annotations

import json
import re
import socket
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from camera.classify import ColourClassifier
from camera.geometry import Pose
from camera.target import TargetAppearance
from flightsim.scenario import SCENARIOS_DIR, load_scenario
from infotrack.frame_wire import ENCODINGS, HEADER, FrameHeader, decode_payload, unpack_header
from infotrack.frame_wire import recv_exact as _exact

from .conftest import free_port

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

MARGIN_PX = 40  # the classifier drops blobs touching the border; keep the truth well inside


def _scenario_with_static_target(tmp_path: Path) -> Path:
    """The demo scenario with a nadir 40 deg camera and a parked target under the initial
    loiter's camera track."""
    text = (SCENARIOS_DIR / "demo.toml").read_text()
    old = 'start_ne_m = [0.0, 100.0]\nmotion = "road"'
    assert old in text
    text = text.replace(old, 'start_ne_m = [-180.0, -20.0]\nmotion = "static"')
    text, n = re.subn(r"\[camera\]\n(?:.*\n)*?rate_hz", "[camera]\nhfov_deg = 40.0\nrate_hz", text)
    assert n == 1
    path = tmp_path / "frames.toml"
    path.write_text(text)
    return path


def _connect(port: int, timeout_s: float = 60.0) -> socket.socket:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=5.0)
            s.settimeout(30.0)
            return s
        except OSError:
            assert time.monotonic() < deadline, "frame server never accepted"
            time.sleep(0.1)


def test_frame_stream_timing_and_content(sitl, tmp_path: Path) -> None:
    scenario_path = _scenario_with_static_target(tmp_path)
    scenario = load_scenario(scenario_path)
    video = free_port(socket.SOCK_STREAM)
    proc = sitl(
        str(scenario_path), "--mavlink", f"udpout:127.0.0.1:{free_port()}",
        "--video-port", str(video), "--speedup", "3", "--duration", "40", "--record",
    )  # fmt: skip
    proc.wait_ready()
    sock = _connect(video)
    messages: list[tuple[FrameHeader, bytes]] = []  # kept encoded: decoded after the run
    try:
        while True:
            header = unpack_header(_exact(sock, HEADER.size))
            _exact(sock, header.header_size - HEADER.size)
            messages.append((header, _exact(sock, header.payload_size)))
    except ConnectionError:
        pass  # the run ended (--duration) and closed the stream
    finally:
        sock.close()
    assert proc.stop() == 0, proc.log()
    assert {h.encoding for h, _ in messages} == {ENCODINGS["jpeg"]}
    frames = [(h.seq, h.timestamp_us, decode_payload(h, payload)) for h, payload in messages]

    seq = np.array([f[0] for f in frames])
    ts = np.array([f[1] for f in frames], float)
    assert len(frames) > 250
    assert np.all(np.diff(ts) > 0) and np.all(np.diff(seq) > 0)
    period_us = 1e6 / scenario.camera.rate_hz
    consecutive = np.diff(seq) == 1
    assert consecutive.mean() > 0.95
    dt = np.diff(ts)[consecutive]
    assert np.all(np.abs(dt - period_us) <= 0.01 * period_us)
    assert frames[0][2].shape == (scenario.camera.height, scenario.camera.width, 3)

    # Truth at each frame's own time: the aircraft pose and the target, from truth.jsonl.
    truth = {}
    for line in (proc.out / "truth.jsonl").read_text().splitlines():
        rec = json.loads(line)
        truth[round(rec["time_s"] * 1e3)] = rec
    camera = scenario.camera
    appearance = TargetAppearance.from_config(scenario.raw["render"].get("target"), "render.target")
    classifier = ColourClassifier.from_config(
        scenario.raw.get("classifier"), "classifier", appearance
    )
    in_view = found = false_alarms = 0
    for _, t_us, image in frames:
        rec = truth[round(t_us / 1e3)]
        a = rec["aircraft"]
        pose = Pose(np.array(a["position_ned"]), a["roll"], a["pitch"], a["yaw"])
        target = np.array([rec["target"]["position_ne"]])
        px, visible = camera.project(pose, target)
        u, v = px[0]
        dets = classifier.detect(image, camera, altitude_m=-a["position_ned"][2])
        inside = bool(visible[0]) and MARGIN_PX < u < camera.width - MARGIN_PX
        inside = inside and MARGIN_PX < v < camera.height - MARGIN_PX
        near = [d for d in dets if np.hypot(*(d.centroid_px - px[0])) < 10.0]
        if inside:
            in_view += 1
            found += bool(near)
        elif not visible[0] or not (0 <= u < camera.width and 0 <= v < camera.height):
            false_alarms += len(dets)
    print(f"frames {len(frames)}, target in view {in_view}, found {found}, false {false_alarms}")
    assert in_view >= 20
    assert found >= 0.9 * in_view
    assert false_alarms <= 0.02 * len(frames)

    # --record: camera.mp4 + frames.csv hold the same frames, in order.
    rows = (proc.out / "frames.csv").read_text().splitlines()
    assert rows[0] == "seq,time_us"
    recorded = np.array([[int(x) for x in r.split(",")] for r in rows[1:]])
    streamed = dict(zip(seq.tolist(), ts.astype(int).tolist(), strict=True))
    assert all(streamed[s] == t for s, t in recorded if s in streamed)
    assert np.all(np.diff(recorded[:, 0]) == 1)
    cap = cv2.VideoCapture(str(proc.out / "camera.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(recorded)
    cap.release()
    stats = proc.summary()["frames"]
    assert stats["published"] == len(recorded)
    assert stats["sent"] + stats["dropped"] >= len(frames)
