"""Wire format of the camera frame stream (flightsim serves it, the companion reads it).

Little-endian, one message per frame: a 28-byte header then the payload.

    offset size field
    0      4    magic          b"IFRM"
    4      1    version        1
    5      1    encoding       0 = raw BGR8 (height x width x 3, row-major), 1 = JPEG
    6      2    header_size    28 (payload starts here; later versions may append fields)
    8      4    seq            frame sequence number (uint32, +1 per rendered frame)
    12     8    timestamp_us   sim time of the exposure in microseconds (the clock of time_boot_ms)
    20     2    width          pixels
    22     2    height         pixels
    24     4    payload_size   bytes that follow

Optional blocks follow the 28 bytes inside ``header_size`` (a reader that knows none of them skips
them, so the version stays 1): with a gimbal, ``header_size`` is 48 and the camera's gimbal
attitude at the exposure follows.

    28     4    tag            b"GMBL"
    32     4    roll           float32 radians, from the horizon (earth frame)
    36     4    pitch          float32 radians, from the horizon (0: horizon, -pi/2: straight down)
    40     4    yaw            float32 radians, from the heading (flags bit 0 clear) or from north
    44     4    flags          uint32; bit 0: yaw in the earth frame

It lives in the base package (both sides import it) so the two ends share one codec.
"""

from __future__ import annotations

import math
import socket
import struct
from dataclasses import dataclass, replace

import cv2
import numpy as np

MAGIC = b"IFRM"
VERSION = 1
HEADER = struct.Struct("<4sBBHIQHHI")
GIMBAL_TAG = b"GMBL"
GIMBAL_BLOCK = struct.Struct("<4sfffI")
GIMBAL_YAW_EARTH = 1  # flags bit: the yaw is from north
ENCODINGS = {"raw": 0, "jpeg": 1}
MAX_SIDE = 8192  # pixels (the camera config's limit): a larger frame header is not a header
JPEG_SLACK = 65536  # bytes a JPEG may take beyond the raw image's size (markers, tables)
RECV_CHUNK = 1 << 20  # bytes asked of the socket at once (recv allocates what it is asked)


@dataclass(frozen=True)
class FrameGimbal:
    """The camera's gimbal attitude at a frame's exposure (radians): roll and pitch from the
    horizon, yaw from the heading (``yaw_in_earth_frame`` False) or from north."""

    roll: float
    pitch: float
    yaw: float
    yaw_in_earth_frame: bool = False


@dataclass(frozen=True)
class FrameHeader:
    """A decoded frame header (``gimbal``: the optional gimbal block, None when absent)."""

    seq: int
    timestamp_us: int
    encoding: int
    width: int
    height: int
    payload_size: int
    header_size: int = HEADER.size
    gimbal: FrameGimbal | None = None


def pack_header(
    seq: int,
    timestamp_us: int,
    encoding: int,
    width: int,
    height: int,
    size: int,
    gimbal: FrameGimbal | None = None,
) -> bytes:
    """The header of one frame message: 28 bytes, 48 with a gimbal block."""
    hsize = HEADER.size + (0 if gimbal is None else GIMBAL_BLOCK.size)
    head = HEADER.pack(
        MAGIC, VERSION, encoding, hsize, seq & 0xFFFFFFFF, timestamp_us, width, height, size
    )
    if gimbal is None:
        return head
    flags = GIMBAL_YAW_EARTH if gimbal.yaw_in_earth_frame else 0
    return head + GIMBAL_BLOCK.pack(GIMBAL_TAG, gimbal.roll, gimbal.pitch, gimbal.yaw, flags)


def read_blocks(header: FrameHeader, extra: bytes) -> FrameHeader:
    """The header with the optional blocks of ``extra`` (the bytes from 28 to header_size)
    decoded; unknown or short blocks are skipped, a non-finite gimbal angle drops the block."""
    if len(extra) >= GIMBAL_BLOCK.size and extra[:4] == GIMBAL_TAG:
        _, roll, pitch, yaw, flags = GIMBAL_BLOCK.unpack_from(extra)
        if all(math.isfinite(a) for a in (roll, pitch, yaw)):
            gimbal = FrameGimbal(roll, pitch, yaw, bool(flags & GIMBAL_YAW_EARTH))
            return replace(header, gimbal=gimbal)
    return header


def unpack_header(data: bytes) -> FrameHeader:
    """Parse a header (and its optional blocks when ``data`` holds them); ValueError on a wrong
    magic or version, or a size no frame of the announced dimensions has (a corrupt or hostile
    size would otherwise make the reader swallow gigabytes of the stream as one payload)."""
    magic, version, enc, hsize, seq, ts, w, h, size = HEADER.unpack(data[: HEADER.size])
    if magic != MAGIC or version != VERSION or hsize < HEADER.size:
        raise ValueError(f"not a frame header (magic {magic!r}, version {version})")
    if not (0 < w <= MAX_SIDE and 0 < h <= MAX_SIDE):
        raise ValueError(f"frame header: {w} x {h} pixels (at most {MAX_SIDE} a side)")
    raw_size = w * h * 3
    limit = raw_size if enc == ENCODINGS["raw"] else raw_size + JPEG_SLACK
    if not 0 < size <= limit:
        raise ValueError(f"frame header: {size} payload bytes for {w} x {h} (at most {limit})")
    header = FrameHeader(seq, ts, enc, w, h, size, hsize)
    if len(data) >= hsize > HEADER.size:
        header = read_blocks(header, data[HEADER.size : hsize])
    return header


def encode_frame(
    seq: int,
    time_s: float,
    image: np.ndarray,
    encoding: str = "jpeg",
    jpeg_quality: int = 90,
    gimbal: FrameGimbal | None = None,
) -> bytes:
    """One complete wire message for a BGR uint8 image (with the gimbal block if ``gimbal``)."""
    h, w = image.shape[:2]
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError("JPEG encoding failed")
        payload = buf.tobytes()
    else:
        payload = np.ascontiguousarray(image, dtype=np.uint8).tobytes()
    ts = round(time_s * 1e6)
    return pack_header(seq, ts, ENCODINGS[encoding], w, h, len(payload), gimbal) + payload


class FrameDecodeError(ValueError):
    """A well-framed message whose image cannot be decoded (the stream stays in sync)."""

    def __init__(self, header: FrameHeader, why: str) -> None:
        super().__init__(f"frame {header.seq}: {why}")
        self.header = header


def decode_payload(header: FrameHeader, payload: bytes) -> np.ndarray:
    """The BGR image of a frame message; FrameDecodeError if it cannot be decoded."""
    if header.encoding == ENCODINGS["jpeg"]:
        img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise FrameDecodeError(header, "undecodable JPEG")
        return img
    if header.encoding != ENCODINGS["raw"] or len(payload) != header.width * header.height * 3:
        raise FrameDecodeError(header, f"bad raw payload ({len(payload)} bytes)")
    return np.frombuffer(payload, np.uint8).reshape(header.height, header.width, 3)


def recv_exact(sock: socket.socket, n: int) -> bytes:
    chunks = bytearray()
    while len(chunks) < n:
        chunk = sock.recv(min(n - len(chunks), RECV_CHUNK))
        if not chunk:
            raise ConnectionError("frame stream closed")
        chunks += chunk
    return bytes(chunks)


def read_frame(sock: socket.socket) -> tuple[FrameHeader, np.ndarray]:
    """Read one frame message from a connected socket (blocking); ConnectionError at the end."""
    header = _read_header(sock)
    return header, decode_payload(header, recv_exact(sock, header.payload_size))


def _read_header(sock: socket.socket) -> FrameHeader:
    header = unpack_header(recv_exact(sock, HEADER.size))
    if header.header_size > HEADER.size:
        header = read_blocks(header, recv_exact(sock, header.header_size - HEADER.size))
    return header


def read_frame_timed(sock: socket.socket) -> tuple[FrameHeader, np.ndarray, float]:
    """``read_frame`` plus the local monotonic time its bytes had all arrived (before decoding)."""
    import time

    header = _read_header(sock)
    payload = recv_exact(sock, header.payload_size)
    arrival = time.monotonic()
    return header, decode_payload(header, payload), arrival
