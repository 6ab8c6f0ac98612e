"""The RTP/H.264 pieces on their own: header parsing, SDP text and parsing, the RFC 6184
reassembly, loss / lateness / corruption counting, the key-frame rule, and ``--video`` routing."""

from __future__ import annotations

import argparse
import socket
import struct
import time
from fractions import Fraction

import numpy as np
import pytest

av = pytest.importorskip("av")

from companion.video.rtp import RtpSource, _AccessUnit  # noqa: E402
from companion.video.sources import OpenCVSource, gstreamer_available, open_source  # noqa: E402
from infotrack.config import UserError  # noqa: E402
from infotrack.rtp_video import (  # noqa: E402
    SIM_SSRC,
    WRAP_S,
    parameter_sets,
    parse_rtp,
    parse_rtp_url,
    parse_sdp,
    sdp_text,
    sim_rtp_timestamp,
    unwrap_sim_time,
)


def rtp(seq: int, ts: int, payload: bytes, marker: bool = False, ssrc: int = SIM_SSRC) -> bytes:
    return struct.pack(">BBHII", 0x80, (0x80 if marker else 0) | 96, seq, ts, ssrc) + payload


def test_header_fields_extension_and_padding() -> None:
    h = parse_rtp(rtp(7, 123456, b"\x65abc", marker=True))
    assert (h.seq, h.timestamp, h.ssrc, h.marker, h.payload_type) == (7, 123456, SIM_SSRC, True, 96)
    # one CSRC, an extension of one word, two bytes of padding
    data = struct.pack(">BBHII", 0x80 | 0x20 | 0x10 | 1, 96, 1, 2, 3) + b"\0" * 4
    data += b"\xbe\xde\x00\x01" + b"\0" * 4 + b"\x41xy" + b"\x00\x02"
    h = parse_rtp(data)
    assert data[h.payload_offset : h.payload_end] == b"\x41xy"
    for bad in (b"\x80\x60", b"\x40" + b"\0" * 11):  # short; version 1
        with pytest.raises(ValueError):
            parse_rtp(bad)


def test_sim_clock_round_trip_and_wrap() -> None:
    for t in (0.1, 12.3, 3600.05, WRAP_S + 5.0):
        ts = sim_rtp_timestamp(t)
        assert abs(unwrap_sim_time(ts, t + 0.5) - t) < 1e-9
    assert unwrap_sim_time(sim_rtp_timestamp(5.0), None) == 5.0


def test_urls() -> None:
    assert parse_rtp_url("rtp://127.0.0.1:5600") == ("127.0.0.1", 5600)
    assert parse_rtp_url("rtp://@:5600") == ("0.0.0.0", 5600)
    assert parse_rtp_url("rtp://[::1]:5004") == ("::1", 5004)
    for bad in ("rtp://host", "udp://1.2.3.4:5", "rtp://h:70000"):
        with pytest.raises(UserError):
            parse_rtp_url(bad)


def test_sdp_round_trip(tmp_path) -> None:
    sps, pps = b"\x67\x42\xc0\x16\xda", b"\x68\xce\x0f\xc8"
    assert parameter_sets(b"\0\0\0\x01" + sps + b"\0\0\0\x01" + pps) == [sps, pps]
    avcc = b"\x01\x42\xc0\x16\xff\xe1" + struct.pack(">H", len(sps)) + sps
    avcc += b"\x01" + struct.pack(">H", len(pps)) + pps
    assert parameter_sets(avcc) == [sps, pps]
    text = sdp_text("127.0.0.1", 5600, [sps, pps], 10.0, 640, 480)
    assert "m=video 5600 RTP/AVP 96" in text and "profile-level-id=42C016" in text
    path = tmp_path / "s.sdp"
    path.write_text(text)
    s = parse_sdp(path)
    assert (s.host, s.port, s.payload_type, s.clock_hz, s.sprop) == (
        "127.0.0.1", 5600, 96, 90000, (sps, pps)
    )  # fmt: skip
    path.write_text(text.replace("H264/90000", "H265/90000"))
    with pytest.raises(UserError, match="no H264 payload"):
        parse_sdp(path)


def test_reassembly_single_stap_fu() -> None:
    au = _AccessUnit(0, 0)
    au.add(b"\x67spsdata")  # single NAL unit
    stap = b"\x78" + struct.pack(">H", 3) + b"\x68pp" + struct.pack(">H", 2) + b"\x06s"
    au.add(stap)
    nal = b"\x65" + bytes(range(200))
    fu_ind = (nal[0] & 0xE0) | 28
    au.add(bytes([fu_ind, 0x80 | 5]) + nal[1:80])
    au.add(bytes([fu_ind, 5]) + nal[80:150])
    au.add(bytes([fu_ind, 0x40 | 5]) + nal[150:])
    assert au.nals == [b"\x67spsdata", b"\x68pp", b"\x06s", nal] and au.idr
    with pytest.raises(ValueError):
        _AccessUnit(0, 0).add(bytes([fu_ind, 5]) + b"middle")  # no start
    with pytest.raises(ValueError):
        _AccessUnit(0, 0).add(b"\x78\x00\x09ab")  # STAP-A size past the end


class _Encoder:
    """libx264 through PyAV, as the simulator encodes: Annex B access units, one per frame."""

    def __init__(self, keyint: int = 5) -> None:
        self.cc = av.CodecContext.create("libx264", "w")
        self.cc.width, self.cc.height, self.cc.pix_fmt = 64, 48, "yuv420p"
        self.cc.time_base = Fraction(1, 90000)
        self.cc.options = {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "x264-params": f"keyint={keyint}:min-keyint={keyint}:scenecut=0",
        }
        self.n = 0

    def au(self) -> bytes:
        img = np.full((72, 64), 16 + 7 * self.n % 200, np.uint8)
        f = av.VideoFrame.from_ndarray(img, format="yuv420p")
        f.pts = self.n * 9000
        self.n += 1
        return b"".join(bytes(p) for p in self.cc.encode(f))


def _nals(annexb: bytes) -> list[bytes]:
    from infotrack.rtp_video import split_annexb

    return split_annexb(annexb)


class _Sender:
    """Each NAL unit in its own packet, the last one marked (enough for these tests)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port, self.seq = port, 100

    def frame(self, au: bytes, t: float, skip: set[int] = frozenset(), ssrc: int = SIM_SSRC):
        nals = _nals(au)
        for i, nal in enumerate(nals):
            self.seq += 1
            if i in skip:
                continue
            pkt = rtp(self.seq & 0xFFFF, sim_rtp_timestamp(t), nal, i == len(nals) - 1, ssrc)
            self.sock.sendto(pkt, ("127.0.0.1", self.port))


def _collect(src: RtpSource, n: int, timeout_s: float = 5.0) -> list:
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        f = src.read(0.05)
        if f is not None:
            out.append(f)
    return out


def test_loss_marks_frames_until_the_next_key_frame() -> None:
    src = RtpSource("127.0.0.1", 0, lambda t: None, queue_size=32).start()
    try:
        enc, tx = _Encoder(keyint=5), _Sender(src.port)
        times = [round(0.1 * (k + 1), 1) for k in range(15)]
        for k, t in enumerate(times):
            # frame 6 (a P frame) loses its slice; frames 6-9 depend on it; 10 is a key frame
            tx.frame(enc.au(), t, skip={0} if k == 6 else set())
            time.sleep(0.01)
        got = _collect(src, 11)
        stamps = [f.time_s for f in got]
        assert stamps == times[:6] + times[10:], stamps
        c = src.counters
        # frame 6 had no packet left; 7-9 decode from a broken reference: unused, counted
        assert c["packets_lost"] == 1 and c["frames_corrupt"] == 3, dict(c)
        assert all(f.rtp_timestamp == sim_rtp_timestamp(f.time_s) for f in got)
        # late and duplicated packets: counted, dropped
        tx.sock.sendto(rtp((tx.seq - 3) & 0xFFFF, 0, b"\x41x"), ("127.0.0.1", src.port))
        tx.sock.sendto(rtp(tx.seq & 0xFFFF, 0, b"\x41x"), ("127.0.0.1", src.port))
        tx.sock.sendto(b"\x00garbage!!!!!", ("127.0.0.1", src.port))
        time.sleep(0.3)
        assert c["packets_late"] == 1 and c["packets_duplicate"] == 1
        assert c["packets_corrupt"] == 1
    finally:
        src.close()


def test_joining_mid_stream_waits_for_a_key_frame_and_other_senders_use_arrival() -> None:
    clock = {"offset": 100.0}
    src = RtpSource(
        "127.0.0.1", 0, lambda t: t + clock["offset"], latency_s=0.05, queue_size=32
    ).start()
    try:
        enc, tx = _Encoder(keyint=4), _Sender(src.port)
        for k in range(8):
            au = enc.au()
            if k >= 2:  # the reader "joins" at frame 2: frames 2, 3 precede the key frame 4
                tx.frame(au, 0.1 * (k + 1), ssrc=0x1234)
            time.sleep(0.01)
        got = _collect(src, 4)
        assert len(got) == 4 and src.counters["frames_awaiting_key"] == 2
        assert src.counters["stamped_arrival"] == 4
        for f in got:  # arrival of the last packet - latency, mapped to the autopilot clock
            assert f.time_s == pytest.approx(f.received_s - 0.05 + 100.0)
    finally:
        src.close()


def test_video_routing(tmp_path) -> None:
    with pytest.raises(UserError, match="cannot read the SDP"):
        open_source(str(tmp_path / "missing.sdp"), lambda t: t)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    src = open_source(f"rtp://127.0.0.1:{port}", lambda t: t)
    assert isinstance(src, RtpSource) and src.port == port
    src.close()
    sdp = tmp_path / "s.sdp"
    sdp.write_text(sdp_text("127.0.0.1", port, [], 10.0, 64, 48))
    src = open_source(str(sdp), lambda t: t)
    assert isinstance(src, RtpSource) and src.port == port
    src.close()
    if not gstreamer_available():
        with pytest.raises(UserError, match="no GStreamer backend"):
            open_source("videotestsrc ! videoconvert ! appsink", lambda t: t)
    with pytest.raises(UserError, match="OpenCV cannot open"):
        OpenCVSource(str(tmp_path / "nothing.mp4"), lambda t: t)


def test_flightsim_video_out_default_is_qgroundcontrols_port() -> None:
    from flightsim.run import add_parser

    p = argparse.ArgumentParser()
    add_parser(p.add_subparsers())
    args = p.parse_args(["run", "demo", "--video-out", "--video-out", "rtp://10.1.2.3:5004"])
    assert args.video_out == ["rtp://127.0.0.1:5600", "rtp://10.1.2.3:5004"]


def test_a_restarted_sender_is_a_jump_not_thousands_of_lost_packets() -> None:
    src = RtpSource("127.0.0.1", 0, lambda t: None, queue_size=32).start()
    try:
        enc, tx = _Encoder(keyint=3), _Sender(src.port)
        for k in range(3):
            tx.frame(enc.au(), 0.1 * (k + 1))
        tx.seq += 30000  # the simulator restarted: FFmpeg numbers its packets afresh
        enc2 = _Encoder(keyint=3)
        for k in range(3):
            tx.frame(enc2.au(), 0.1 * (k + 1))
            time.sleep(0.01)
        got = _collect(src, 6)
        assert len(got) == 6, dict(src.counters)
        assert src.counters["sequence_jumps"] == 1 and src.counters["packets_lost"] == 0
    finally:
        src.close()
