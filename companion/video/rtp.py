"""H.264 over RTP/UDP (``rtp://HOST:PORT`` or an ``.sdp`` file): what cameras and encoders send.

A reader thread owns the UDP socket. Each RTP packet's fixed header is read
(``infotrack.rtp_video``): its sequence number counts packets **lost** (a gap), **late**
(arriving after a later one: it was counted lost, and is now counted late instead and dropped)
and duplicated; a packet that is not RTP, or whose H.264 payload does not parse, is counted
**corrupt**. The packets of one frame (one RTP timestamp, the last one marked) are put back
together (RFC 6184 mode 0/1: single NAL unit, STAP-A, FU-A) and decoded by FFmpeg's H.264
decoder (PyAV) as soon as the marked packet arrives (the SDP demuxer of libavformat would hold
each frame until the next one's first packet, one frame period later, and hides the RTP
timestamps this reader needs).

A frame with a lost or corrupt packet, and every frame after it until the next complete IDR
(key) frame, is decoded (the decoder keeps its state) but not used: counted in
``frames_corrupt``, never turned into a "no detection" (which would wrongly clear the footprint).
Frames before the first key frame (a reader that joins a running stream) are counted in
``frames_awaiting_key`` and not decoded.
A silence longer than ``stall_s`` is counted in ``stalls`` (``stall_s_total`` seconds).

Timestamps: when the sender is the simulator (SSRC ``SIM_SSRC``), the RTP timestamp is the sim
exposure time, used exactly (unwrapped near the TIMESYNC estimate). Any other sender's frames are
stamped with the arrival of their last packet minus ``latency_s``, mapped to the autopilot clock
through TIMESYNC (``to_boot``), as OpenCV sources are; a frame that arrives before the clock is
known is counted ``unstamped``. ``received_s`` of every frame is that arrival (monotonic), so
frame-to-update latency includes the decode.
"""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from companion.video.base import FrameSource, VideoFrame
from infotrack.config import UserError
from infotrack.rtp_video import (
    PAYLOAD_TYPE,
    RTP_CLOCK_HZ,
    SIM_SSRC,
    is_rtcp,
    parse_rtp,
    parse_rtp_url,
    parse_sdp,
    unwrap_sim_time,
)
from infotrack.udp_batch import Receiver

log = logging.getLogger(__name__)
START = b"\x00\x00\x00\x01"
MAX_DROPOUT = 3000  # packets: a larger step forward is a restart, not a loss (RFC 3550 A.1)
MAX_MISORDER = 100  # packets: a larger step back is a restart, not a late packet
RECV_BUFFER = 4 << 20  # a second of video at a few Mbit/s while the decoder is busy


@dataclass
class _AccessUnit:
    """The packets of one frame (one RTP timestamp), reassembled into NAL units."""

    timestamp: int
    ssrc: int
    nals: list[bytes] = field(default_factory=list)
    fragment: bytearray | None = None
    damaged: bool = False
    idr: bool = False
    arrival_s: float = 0.0

    def add(self, payload: bytes) -> None:
        """One packet's H.264 payload (RFC 6184); ValueError on what does not parse."""
        if not payload:
            raise ValueError("empty payload")
        kind = payload[0] & 0x1F
        if 1 <= kind <= 23:
            self._nal(bytes(payload))
        elif kind == 24:  # STAP-A: 16-bit sizes, each followed by a NAL unit
            i = 1
            while i < len(payload):
                if i + 2 > len(payload):
                    raise ValueError("truncated STAP-A")
                n = int.from_bytes(payload[i : i + 2], "big")
                if n == 0 or i + 2 + n > len(payload):
                    raise ValueError("bad STAP-A size")
                self._nal(bytes(payload[i + 2 : i + 2 + n]))
                i += 2 + n
        elif kind == 28:  # FU-A: a fragment of one NAL unit
            if len(payload) < 2:
                raise ValueError("truncated FU-A")
            fu = payload[1]
            if fu & 0x80:  # start
                self.fragment = bytearray([(payload[0] & 0xE0) | (fu & 0x1F)])
            elif self.fragment is None:
                raise ValueError("FU-A continuation without its start")
            self.fragment += payload[2:]
            if fu & 0x40:  # end
                self._nal(bytes(self.fragment))
                self.fragment = None
        else:
            raise ValueError(f"NAL unit type {kind} (STAP-B, MTAP, FU-B) not supported")

    def _nal(self, nal: bytes) -> None:
        if nal[0] & 0x1F == 5:
            self.idr = True
        self.nals.append(nal)

    def annexb(self, prefix: list[bytes]) -> bytes:
        return b"".join(START + n for n in [*prefix, *self.nals])


class RtpSource(FrameSource):
    """H.264 RTP frames from a UDP port (bound on ``host``), optionally described by an SDP."""

    name = "rtp"

    def __init__(
        self,
        host: str,
        port: int,
        to_boot: Callable[[float], float | None],
        latency_s: float = 0.0,
        *,
        payload_type: int = PAYLOAD_TYPE,
        sprop: tuple[bytes, ...] = (),
        label: str | None = None,
        queue_size: int = 4,
        stall_s: float = 1.0,
    ) -> None:
        super().__init__(queue_size)
        try:
            import av
        except ImportError:
            raise UserError(
                "--video rtp: H.264 decoding needs PyAV (FFmpeg's libraries): "
                "pip install 'infotrack[video]'"
            ) from None
        self._av = av
        self.label = label or f"rtp://{host}:{port}"
        self.to_boot = to_boot
        self.latency_s = float(latency_s)
        self.payload_type = payload_type
        self.sprop = list(sprop)
        self.stall_s = stall_s
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER)
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise UserError(
                f"--video {self.label}: cannot listen on UDP {host}:{port}: {exc.strerror or exc}"
            ) from None
        self._sock.settimeout(0.2)
        self.port = self._sock.getsockname()[1]
        self._receiver = Receiver(self._sock)
        self._decoder = self._new_decoder()
        self._au: _AccessUnit | None = None
        self._ssrc: int | None = None
        self._max_seq: int | None = None
        self._recent_lost: set[int] = set()
        self._broken = False  # decoder state damaged: frames unusable until a complete IDR
        self._keyed = False  # a complete IDR frame seen (a reader may join mid-stream)
        self._need_sprop = bool(self.sprop)
        self._frame_seq = 0
        self._pending: dict[int, tuple[_AccessUnit, bool]] = {}  # decoder pts -> its AU
        self._pts = 0
        self._last_packet: float | None = None
        self._in_stall = False

    @classmethod
    def from_uri(cls, uri: str, to_boot, latency_s: float = 0.0, **kw) -> RtpSource:
        """``rtp://HOST:PORT`` (H.264, payload type 96) or a path to an ``.sdp`` file."""
        if uri.startswith("rtp://"):
            host, port = parse_rtp_url(uri, "--video")
            return cls(host, port, to_boot, latency_s, label=uri, **kw)
        sdp = parse_sdp(uri)
        if sdp.clock_hz != RTP_CLOCK_HZ:
            raise UserError(f"--video {uri}: H.264 clock {sdp.clock_hz} Hz (RFC 6184: 90000)")
        host = sdp.host
        try:  # bind where the stream is sent when that is ours, else every interface
            socket.getaddrinfo(host, None)
            probe = socket.socket(
                socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM
            )
            try:
                probe.bind((host, 0))
            finally:
                probe.close()
        except OSError:
            host = "0.0.0.0"
        return cls(
            host,
            sdp.port,
            to_boot,
            latency_s,
            payload_type=sdp.payload_type,
            sprop=sdp.sprop,
            label=uri,
            **kw,
        )

    def _new_decoder(self):
        ctx = self._av.CodecContext.create("h264", "r")
        ctx.thread_count = 1  # frame threads would hold frames back
        ctx.flags |= self._av.codec.context.Flags.low_delay
        return ctx

    # -- the reader thread -----------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                self._check_stall(time.monotonic())
                continue
            except OSError:
                if self._stop.is_set():
                    return
                raise
            # the frame's other packets, already waiting: taken without giving the GIL away
            batch = [data, *self._receiver.drain()]
            now = time.monotonic()
            if self._last_packet is not None and now - self._last_packet > self.stall_s:
                if not self._in_stall:
                    self.counters["stalls"] += 1
                self.counters["stall_s_total"] += round(now - self._last_packet, 3)
            self._in_stall = False
            self._last_packet = now
            for packet in batch:
                self._packet(packet, now)

    def _check_stall(self, now: float) -> None:
        last = self._last_packet
        if last is None:
            return
        gap = now - last
        if gap > self.stall_s and not self._in_stall:
            self._in_stall = True
            self.counters["stalls"] += 1
            log.warning("%s: no video for %.1f s", self.label, gap)

    def _packet(self, data: bytes, now: float) -> None:
        c = self.counters
        if is_rtcp(data):
            c["rtcp_packets"] += 1
            return
        try:
            h = parse_rtp(data)
        except ValueError:
            c["packets_corrupt"] += 1
            self._damage()
            return
        if h.payload_type != self.payload_type:
            c["packets_other_payload"] += 1
            return
        c["packets"] += 1
        if self._ssrc != h.ssrc:
            if self._ssrc is not None:
                c["sender_changes"] += 1  # a restarted sender: its stream starts afresh
                self._flush()
                self._broken = True
            self._ssrc, self._max_seq = h.ssrc, None
            self._recent_lost.clear()
        if not self._sequence(h.seq):
            return
        au = self._au
        if au is not None and au.timestamp != h.timestamp:
            self._flush()  # the frame's marked packet never came
            au = None
        if au is None:
            au = self._au = _AccessUnit(h.timestamp, h.ssrc)
        au.arrival_s = now
        try:
            au.add(data[h.payload_offset : h.payload_end])
        except ValueError as exc:
            c["packets_corrupt"] += 1
            au.damaged = True
            log.debug("%s: corrupt packet %d: %s", self.label, h.seq, exc)
        if h.marker:
            self._flush()

    def _sequence(self, seq: int) -> bool:
        """Count loss, lateness and duplicates by sequence number; False: drop the packet.

        As RFC 3550 (appendix A.1): a step forward of up to ``MAX_DROPOUT`` packets is a loss,
        up to ``MAX_MISORDER`` back is a late packet, anything else a restart of the sender's
        numbering (counted in ``sequence_jumps``; the stream resynchronises on it)."""
        c = self.counters
        if self._max_seq is None:
            self._max_seq = seq
            return True
        d = (seq - self._max_seq) & 0xFFFF
        if d == 0:
            c["packets_duplicate"] += 1
            return False
        if d < MAX_DROPOUT:
            if d > 1:
                c["packets_lost"] += d - 1
                self._recent_lost.update((self._max_seq + k) & 0xFFFF for k in range(1, d))
                if len(self._recent_lost) > 4 * MAX_DROPOUT:
                    self._recent_lost.clear()
                self._damage()
            self._max_seq = seq
            return True
        if d >= 0x10000 - MAX_MISORDER:
            if seq in self._recent_lost:  # counted lost, came after all: late, and too late
                self._recent_lost.discard(seq)
                c["packets_lost"] -= 1
            c["packets_late"] += 1
            return False
        c["sequence_jumps"] += 1
        self._max_seq = seq
        self._recent_lost.clear()
        self._damage()
        return True

    def _damage(self) -> None:
        if self._au is not None:
            self._au.damaged = True
            self._au.fragment = None
        else:
            self._broken = True

    # -- decoding ----------------------------------------------------------------------------
    def _flush(self) -> None:
        au, self._au = self._au, None
        if au is None or not au.nals:
            if au is not None:
                self._broken = True  # a frame with nothing usable
                self.counters["frames_corrupt"] += 1
            return
        if au.fragment is not None:
            au.damaged = True  # its last fragment never came
        if au.damaged:
            self._broken = True
        elif au.idr:
            self._broken = False
            self._keyed = True
        if not self._keyed:  # joined mid-stream: nothing decodes before the first key frame
            self.counters["frames_awaiting_key"] += 1
            return
        usable = not (au.damaged or self._broken)
        prefix: list[bytes] = []
        if self._need_sprop and not any(n[0] & 0x1F == 7 for n in au.nals):
            prefix = self.sprop
        self._pts += 1
        self._pending[self._pts] = (au, usable)
        if len(self._pending) > 64:
            self._pending.pop(min(self._pending))
        packet = self._av.Packet(au.annexb(prefix))
        packet.pts = packet.dts = self._pts
        try:
            frames = self._decoder.decode(packet)
        except self._av.error.FFmpegError as exc:
            self.counters["decode_errors"] += 1
            self.counters["frames_corrupt"] += 1
            self._broken = True
            log.debug("%s: decode error: %s", self.label, exc)
            return
        if prefix:
            self._need_sprop = False
        for frame in frames:
            self._emit(frame)

    def _emit(self, frame) -> None:
        entry = self._pending.pop(frame.pts, None) if frame.pts is not None else None
        if entry is None:
            self.counters["frames_unmatched"] += 1
            return
        au, usable = entry
        self.counters["frames_decoded"] += 1
        if not usable or frame.is_corrupt:
            self.counters["frames_corrupt"] += 1
            return
        if au.ssrc == SIM_SSRC:  # the simulator: the RTP clock is the exposure time
            stamp = unwrap_sim_time(au.timestamp, self.to_boot(au.arrival_s))
            self.counters["stamped_rtp_clock"] += 1
        else:
            stamp = self.to_boot(au.arrival_s - self.latency_s)
            if stamp is None:
                self.counters["unstamped"] += 1
                return
            self.counters["stamped_arrival"] += 1
        self._frame_seq += 1
        image = frame.to_ndarray(format="bgr24")
        self._push(
            VideoFrame(
                self._frame_seq, stamp, image, received_s=au.arrival_s, rtp_timestamp=au.timestamp
            )
        )

    def close(self) -> None:
        self._stop.set()
        super().close()
        try:
            self._sock.close()
        except OSError:
            pass


def is_rtp_uri(uri: str) -> bool:
    return uri.startswith("rtp://") or ("://" not in uri and Path(uri).suffix.lower() == ".sdp")
