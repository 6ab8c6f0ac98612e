"""H.264 over RTP as the simulator sends it and the companion reads it (RFC 3550, RFC 6184).

The simulator's camera goes out as a standard RTP/H.264 stream (payload type 96, packetization
mode 1, UDP, by default to 127.0.0.1:5600 where QGroundControl listens), and one thing about it is
ours: **the RTP timestamp of each frame is its sim exposure time on the 90 kHz RTP clock**
(``round(time_s * 90000) mod 2**32``) and its SSRC is ``SIM_SSRC`` (``"INFT"``), so a reader that
sees that SSRC recovers every frame's exposure time exactly (the clock wraps every 13.25 h; a
reader unwraps it near its own estimate of the time). Any other sender's timestamps start at a
random value (RFC 3550) and only their differences mean something.

This module holds what both ends share: the RTP fixed header, the SDP text players need (a
``.sdp`` file), and its parsing. The packetising is FFmpeg's (libavformat's RTP muxer, through
PyAV); the companion's reader reassembles the three packet types of RFC 6184 mode 0/1 (single
NAL unit, STAP-A, FU-A) and hands whole frames to FFmpeg's H.264 decoder.
"""

from __future__ import annotations

import base64
import ipaddress
import re
import struct
from dataclasses import dataclass
from pathlib import Path

from infotrack.config import UserError

RTP_CLOCK_HZ = 90_000
SIM_SSRC = 0x494E4654  # b"INFT": the simulator's stream; its timestamps are exposure times
PAYLOAD_TYPE = 96
DEFAULT_RTP_PORT = 5600  # QGroundControl's default video port
WRAP_S = 2**32 / RTP_CLOCK_HZ  # 47721.86 s
_HEADER = struct.Struct(">BBHII")


def sim_rtp_timestamp(time_s: float) -> int:
    """The RTP timestamp of a frame exposed at sim time ``time_s``."""
    return round(time_s * RTP_CLOCK_HZ) & 0xFFFFFFFF


def unwrap_sim_time(ts: int, near_s: float | None) -> float:
    """Sim time of RTP timestamp ``ts`` (90 kHz), the wrap nearest ``near_s`` (0 when None)."""
    t = ts / RTP_CLOCK_HZ
    if near_s is None:
        return t
    k = round((near_s - t) / WRAP_S)
    return t + k * WRAP_S


@dataclass(frozen=True)
class RtpHeader:
    marker: bool
    payload_type: int
    seq: int
    timestamp: int
    ssrc: int
    payload_offset: int
    payload_end: int


def parse_rtp(data: bytes) -> RtpHeader:
    """The fixed header of one RTP packet (CSRCs, extension and padding skipped).

    ValueError when it is not an RTP version 2 packet or its lengths do not add up."""
    if len(data) < 12:
        raise ValueError(f"{len(data)} bytes: shorter than an RTP header")
    b0, b1, seq, ts, ssrc = _HEADER.unpack_from(data)
    if b0 >> 6 != 2:
        raise ValueError(f"RTP version {b0 >> 6}")
    off = 12 + 4 * (b0 & 0x0F)
    if b0 & 0x10:  # header extension: 16-bit profile, 16-bit length in words
        if len(data) < off + 4:
            raise ValueError("truncated header extension")
        off += 4 + 4 * struct.unpack_from(">H", data, off + 2)[0]
    end = len(data)
    if b0 & 0x20:
        end -= data[-1]
    if off > end:
        raise ValueError("header longer than the packet")
    return RtpHeader(bool(b1 & 0x80), b1 & 0x7F, seq, ts, ssrc, off, end)


def is_rtcp(data: bytes) -> bool:
    """An RTCP packet (SR, RR, SDES, BYE, APP: types 200-204) sharing the RTP port (RFC 5761)."""
    return len(data) >= 2 and 200 <= data[1] <= 204


# ------------------------------------------------------------------------------------- URLs
def parse_rtp_url(url: str, option: str = "--video-out") -> tuple[str, int]:
    """``rtp://HOST:PORT`` (HOST may be empty or ``@`` for every interface) -> (host, port)."""
    m = re.fullmatch(r"rtp://(\[[^\]]*\]|[^:/?]*):(\d+)/?", url.strip())
    if m is None:
        raise UserError(
            f"{option} {url}: expected rtp://HOST:PORT (for example rtp://127.0.0.1:5600)"
        )
    host, port = m.group(1).strip("[]"), int(m.group(2))
    if not 1 <= port <= 65535:
        raise UserError(f"{option} {url}: port {port} outside 1-65535")
    if host in ("", "@"):
        host = "0.0.0.0"
    return host, port


# -------------------------------------------------------------------------------------- SDP
def split_annexb(data: bytes) -> list[bytes]:
    """NAL units of an Annex B byte stream (start codes 00 00 01 / 00 00 00 01)."""
    out, i, n = [], 0, len(data)
    starts = []
    while True:
        j = data.find(b"\x00\x00\x01", i)
        if j < 0:
            break
        starts.append(j + 3)
        i = j + 3
    for k, s in enumerate(starts):
        e = starts[k + 1] - 3 if k + 1 < len(starts) else n
        nal = data[s:e].rstrip(b"\x00") if k + 1 < len(starts) else data[s:e]
        if nal:
            out.append(nal)
    return out


def parameter_sets(extradata: bytes | None) -> list[bytes]:
    """SPS and PPS NAL units from a codec's extradata (Annex B or avcC)."""
    if not extradata:
        return []
    if extradata[:1] == b"\x01" and len(extradata) > 7:  # avcC
        out, i = [], 6
        for count_at_sps in (True, False):
            n = extradata[i - 1] & 0x1F if count_at_sps else extradata[i]
            i += 0 if count_at_sps else 1
            for _ in range(n):
                size = struct.unpack_from(">H", extradata, i)[0]
                out.append(extradata[i + 2 : i + 2 + size])
                i += 2 + size
        return out
    return [n for n in split_annexb(extradata) if n[0] & 0x1F in (7, 8)]


def sdp_text(
    host: str,
    port: int,
    sps_pps: list[bytes],
    fps: float,
    width: int,
    height: int,
    session: str = "infotrack flightsim camera",
) -> str:
    """An SDP (RFC 4566) describing one H.264 RTP stream to HOST:PORT, as players read it."""
    family = "IP6" if ":" in host else "IP4"
    conn = host
    try:
        if ipaddress.ip_address(host).is_multicast and family == "IP4":
            conn = f"{host}/16"
    except ValueError:
        pass
    fmtp = "packetization-mode=1"
    sps = [n for n in sps_pps if n[0] & 0x1F == 7]
    if sps and len(sps[0]) >= 4:
        fmtp += f"; profile-level-id={sps[0][1:4].hex().upper()}"
    if sps_pps:
        sets = ",".join(base64.b64encode(n).decode("ascii") for n in sps_pps)
        fmtp += f"; sprop-parameter-sets={sets}"
    lines = [
        "v=0",
        f"o=- 0 0 IN {family} {host}",
        f"s={session}",
        f"c=IN {family} {conn}",
        "t=0 0",
        "a=tool:infotrack flightsim (RTP timestamp = sim exposure time, 90 kHz)",
        f"m=video {port} RTP/AVP {PAYLOAD_TYPE}",
        f"a=rtpmap:{PAYLOAD_TYPE} H264/{RTP_CLOCK_HZ}",
        f"a=fmtp:{PAYLOAD_TYPE} {fmtp}",
        f"a=framerate:{fps:g}",
        f"a=x-dimensions:{width},{height}",
    ]
    return "\r\n".join(lines) + "\r\n"


@dataclass(frozen=True)
class SdpStream:
    """The one video stream of an SDP file, as the companion needs it."""

    host: str
    port: int
    payload_type: int
    encoding: str  # "H264"
    clock_hz: int
    sprop: tuple[bytes, ...]


def parse_sdp(path: str | Path) -> SdpStream:
    """The first ``m=video`` stream of an SDP file (H.264 only: the companion's decoder)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise UserError(f"--video {p}: cannot read the SDP file: {exc.strerror}") from None
    host, media, rtpmap, fmtp = None, None, {}, {}
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("c=") and (media is None or host is None):
            parts = line[2:].split()
            if len(parts) >= 3:
                host = parts[2].split("/")[0]
        elif line.startswith("m="):
            if media is not None:
                break  # only the first stream
            parts = line[2:].split()
            if parts and parts[0] == "video" and len(parts) >= 4:
                media = (int(parts[1]), [int(x) for x in parts[3:] if x.isdigit()])
        elif line.startswith("a=rtpmap:") and media is not None:
            pt, _, enc = line[len("a=rtpmap:") :].partition(" ")
            rtpmap[int(pt)] = enc.strip()
        elif line.startswith("a=fmtp:") and media is not None:
            pt, _, params = line[len("a=fmtp:") :].partition(" ")
            fmtp[int(pt)] = params
    if media is None:
        raise UserError(f"--video {p}: no m=video line (not an SDP file for a video stream?)")
    port, pts = media
    pt = next((x for x in pts if rtpmap.get(x, "").upper().startswith("H264/")), None)
    if pt is None:
        found = ", ".join(f"{k} {v}" for k, v in rtpmap.items()) or "none"
        raise UserError(
            f"--video {p}: no H264 payload in the video stream (rtpmap: {found}); the companion "
            "decodes H.264 over RTP (an MPEG-TS or other stream: use udp:// or rtsp:// instead)"
        )
    clock = int(rtpmap[pt].split("/")[1]) if "/" in rtpmap[pt] else RTP_CLOCK_HZ
    sprop: list[bytes] = []
    m = re.search(r"sprop-parameter-sets=([^;\s]+)", fmtp.get(pt, ""))
    if m:
        for item in m.group(1).split(","):
            try:
                sprop.append(base64.b64decode(item + "=" * (-len(item) % 4)))
            except ValueError:
                pass
    return SdpStream(host or "0.0.0.0", port, pt, "H264", clock, tuple(n for n in sprop if n))
