"""`flightsim run --video-out rtp://HOST:PORT`: the camera as H.264 over RTP/UDP, with an SDP.

What a camera or video encoder on a real aircraft sends (and ArduPilot's Gazebo SITL, to UDP
5600, where QGroundControl listens by default). Encoding and packetising are FFmpeg's, through
PyAV (``av``: libx264, ``ultrafast`` + ``zerolatency``: no B-frames, no lookahead, one frame in,
one frame out; an IDR frame with SPS/PPS every second so a late or interrupted reader joins
within a second); libavformat's RTP muxer writes each packet to a Python sink, which sets its
timestamp to the frame's sim exposure time (``infotrack.rtp_video``: FFmpeg starts the RTP clock at
a random value and offers no option to fix it, so the sink removes that offset: the one change
made to FFmpeg's packets); a frame's packets then leave the UDP socket together
(``infotrack.udp_batch``). RTCP is not sent (players do not need
it for one stream).

Like the private frame stream, the simulation never waits: frames go through a short queue to an
encoder thread and, when it falls behind, the oldest waiting frame is dropped and counted.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
from collections import deque
from fractions import Fraction
from pathlib import Path

import numpy as np

from infotrack.config import UserError
from infotrack.rtp_video import (
    PAYLOAD_TYPE,
    RTP_CLOCK_HZ,
    SIM_SSRC,
    is_rtcp,
    parameter_sets,
    parse_rtp_url,
    sdp_text,
)
from infotrack.udp_batch import send_batch

log = logging.getLogger(__name__)
PACKET_SIZE = 1400  # bytes per RTP packet: fits a 1500-byte Ethernet MTU with IP/UDP headers


def require_av():
    """PyAV, or one clear error naming the extra that installs it."""
    try:
        import av
    except ImportError:
        raise UserError(
            "H.264 video needs PyAV (FFmpeg's libraries): pip install 'infotrack[video]'"
        ) from None
    return av


class _UdpSink:
    """The RTP muxer's output: one write per packet; re-stamps RTP packets and keeps them until
    ``send`` puts the frame's packets on the wire together (``infotrack.udp_batch``)."""

    def __init__(self, host: str, port: int) -> None:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.addr = (host, port)
        self.sock.connect(self.addr)  # send() needs no address; errors come back as ECONNREFUSED
        self.queued: list[bytes] = []
        self.offset: int | None = None  # FFmpeg's random base, removed from every timestamp
        self.expect_ts: int | None = None  # the first packet's wanted timestamp
        self.packets = 0
        self.bytes = 0
        self.send_errors = 0

    # file-like, as PyAV's custom I/O wants
    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def write(self, data) -> int:
        b = bytearray(data)
        if len(b) >= 12 and not is_rtcp(b) and (b[1] & 0x7F) == PAYLOAD_TYPE:
            ts = struct.unpack_from(">I", b, 4)[0]
            if self.offset is None:
                self.offset = (ts - (self.expect_ts or 0)) & 0xFFFFFFFF
            struct.pack_into(">I", b, 4, (ts - self.offset) & 0xFFFFFFFF)
        self.queued.append(bytes(b))
        return len(data)

    def send(self) -> None:
        """The queued packets, now (nobody listening or a full buffer: counted, lost)."""
        packets, self.queued = self.queued, []
        failed = send_batch(self.sock, packets)
        self.send_errors += failed
        self.packets += len(packets) - failed
        self.bytes += sum(len(p) for p in packets)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.sock.close()


class RtpVideoOut:
    """One ``--video-out rtp://HOST:PORT``: encoder thread, RTP muxer, UDP socket, SDP file."""

    def __init__(
        self,
        url: str,
        width: int,
        height: int,
        fps: float,
        sdp_path: str | Path | None,
        *,
        queue_len: int = 2,
        crf: int = 23,
        keyint_s: float = 1.0,
    ) -> None:
        av = require_av()
        self.url = url
        self.host, self.port = parse_rtp_url(url)
        if self.host == "0.0.0.0":
            raise UserError(f"--video-out {url}: name the receiver's address (rtp://HOST:PORT)")
        if width % 2 or height % 2:
            raise UserError(f"--video-out {url}: H.264 (4:2:0) needs an even image size")
        self.width, self.height, self.fps = int(width), int(height), float(fps)
        self.queue_len = queue_len
        self.sink = _UdpSink(self.host, self.port)
        self.container = av.open(
            self.sink,
            "w",
            format="rtp",
            options={
                "packetsize": str(PACKET_SIZE),
                "rtpflags": "skip_rtcp",
                "ssrc": str(SIM_SSRC),
                "payload_type": str(PAYLOAD_TYPE),
            },
        )
        keyint = max(1, round(keyint_s * self.fps))
        st = self.container.add_stream("libx264", rate=Fraction(self.fps).limit_denominator(1001))
        st.width, st.height, st.pix_fmt = self.width, self.height, "yuv420p"
        cc = st.codec_context
        cc.time_base = Fraction(1, RTP_CLOCK_HZ)
        cc.thread_count = 1
        cc.flags |= av.codec.context.Flags.global_header  # SPS/PPS for the SDP
        cc.options = {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "crf": str(crf),
            # SPS/PPS in the stream too (a reader that joins late has no SDP to read them from)
            "x264-params": f"keyint={keyint}:min-keyint={keyint}:scenecut=0:repeat-headers=1",
        }
        self.stream = st
        self.container.start_encoding()
        self.sps_pps = parameter_sets(bytes(cc.extradata or b""))
        self.sdp = sdp_text(self.host, self.port, self.sps_pps, self.fps, self.width, self.height)
        self.sdp_path = Path(sdp_path) if sdp_path is not None else None
        if self.sdp_path is not None:
            self.sdp_path.write_text(self.sdp, encoding="utf-8")
        self.frames_published = 0
        self.frames_encoded = 0
        self.frames_dropped = 0
        self.encode_errors = 0
        self.last_pts = -1
        self._pending: deque[tuple[int, float, np.ndarray]] = deque()
        self._cond = threading.Condition()
        self.running = True
        self.thread = threading.Thread(target=self._encode, name="rtp-encode", daemon=True)
        self.thread.start()
        log.info("video out: H.264 RTP to %s:%d (SDP %s)", self.host, self.port, self.sdp_path)

    def publish(self, seq: int, time_s: float, image: np.ndarray) -> None:
        """Queue one frame for the encoder; never blocks (the oldest waiting frame is dropped)."""
        self.frames_published += 1
        with self._cond:
            if len(self._pending) >= self.queue_len:
                self._pending.popleft()
                self.frames_dropped += 1
            self._pending.append((seq, time_s, np.array(image, dtype=np.uint8, copy=True)))
            self._cond.notify()

    def _encode(self) -> None:
        import av
        import cv2

        while True:
            with self._cond:
                while not self._pending and self.running:
                    self._cond.wait(0.5)
                if not self._pending:
                    return
                _seq, time_s, image = self._pending.popleft()
            pts = round(time_s * RTP_CLOCK_HZ)
            if pts <= self.last_pts:  # the encoder needs increasing stamps
                self.frames_dropped += 1
                continue
            if image.shape[:2] != (self.height, self.width):
                image = cv2.resize(image, (self.width, self.height))
            yuv = cv2.cvtColor(image, cv2.COLOR_BGR2YUV_I420)
            frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
            frame.pts = pts
            frame.time_base = Fraction(1, RTP_CLOCK_HZ)
            try:
                for packet in self.stream.encode(frame):
                    if self.sink.offset is None:
                        self.sink.expect_ts = int(packet.pts)
                    self.container.mux(packet)
                self.sink.send()
            except av.error.FFmpegError as exc:
                self.encode_errors += 1
                log.warning("video out %s: frame at %.3f s not sent: %s", self.url, time_s, exc)
                continue
            self.last_pts = pts
            self.frames_encoded += 1

    def drain(self, timeout_s: float = 2.0) -> None:
        import time

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._cond:
                if not self._pending:
                    return
            time.sleep(0.005)

    def stats(self) -> dict:
        return {
            "url": self.url,
            "sdp": None if self.sdp_path is None else str(self.sdp_path),
            "codec": "h264",
            "width": self.width,
            "height": self.height,
            "fps": self.fps,
            "published": self.frames_published,
            "encoded": self.frames_encoded,
            "dropped": self.frames_dropped,
            "encode_errors": self.encode_errors,
            "packets_sent": self.sink.packets,
            "bytes_sent": self.sink.bytes,
            "send_errors": self.sink.send_errors,
        }

    def close(self) -> None:
        self.drain()
        self.running = False
        with self._cond:
            self._cond.notify_all()
        self.thread.join(timeout=5.0)
        try:
            for packet in self.stream.encode(None):
                self.container.mux(packet)
            self.container.close()
            self.sink.send()
        except Exception as exc:  # closing must never hide the run's own result
            log.info("video out %s: close: %s", self.url, exc)
        self.sink.close()
