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

It lives in the base package (both sides import it) so the two ends share one codec.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass

import cv2
import numpy as np

MAGIC = b"IFRM"
VERSION = 1
HEADER = struct.Struct("<4sBBHIQHHI")
ENCODINGS = {"raw": 0, "jpeg": 1}
MAX_SIDE = 8192  # pixels (the camera config's limit): a larger frame header is not a header
JPEG_SLACK = 65536  # bytes a JPEG may take beyond the raw image's size (markers, tables)
RECV_CHUNK = 1 << 20  # bytes asked of the socket at once (recv allocates what it is asked)


@dataclass(frozen=True)
class FrameHeader:
    """A decoded frame header."""

    seq: int
    timestamp_us: int
    encoding: int
    width: int
    height: int
    payload_size: int
    header_size: int = HEADER.size


def pack_header(
    seq: int, timestamp_us: int, encoding: int, width: int, height: int, size: int
) -> bytes:
    """The 28-byte header of one frame message."""
    return HEADER.pack(
        MAGIC, VERSION, encoding, HEADER.size, seq & 0xFFFFFFFF, timestamp_us, width, height, size
    )


def unpack_header(data: bytes) -> FrameHeader:
    """Parse a header; ValueError on a wrong magic or version, or a size no frame of the
    announced dimensions has (a corrupt or hostile size would otherwise make the reader swallow
    gigabytes of the stream as one payload)."""
    magic, version, enc, hsize, seq, ts, w, h, size = HEADER.unpack(data[: HEADER.size])
    if magic != MAGIC or version != VERSION or hsize < HEADER.size:
        raise ValueError(f"not a frame header (magic {magic!r}, version {version})")
    if not (0 < w <= MAX_SIDE and 0 < h <= MAX_SIDE):
        raise ValueError(f"frame header: {w} x {h} pixels (at most {MAX_SIDE} a side)")
    raw_size = w * h * 3
    limit = raw_size if enc == ENCODINGS["raw"] else raw_size + JPEG_SLACK
    if not 0 < size <= limit:
        raise ValueError(f"frame header: {size} payload bytes for {w} x {h} (at most {limit})")
    return FrameHeader(seq, ts, enc, w, h, size, hsize)


def encode_frame(
    seq: int, time_s: float, image: np.ndarray, encoding: str = "jpeg", jpeg_quality: int = 90
) -> bytes:
    """One complete wire message for a BGR uint8 image."""
    h, w = image.shape[:2]
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError("JPEG encoding failed")
        payload = buf.tobytes()
    else:
        payload = np.ascontiguousarray(image, dtype=np.uint8).tobytes()
    ts = round(time_s * 1e6)
    return pack_header(seq, ts, ENCODINGS[encoding], w, h, len(payload)) + payload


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
    header = unpack_header(recv_exact(sock, HEADER.size))
    if header.header_size > HEADER.size:
        recv_exact(sock, header.header_size - HEADER.size)
    return header, decode_payload(header, recv_exact(sock, header.payload_size))


def read_frame_timed(sock: socket.socket) -> tuple[FrameHeader, np.ndarray, float]:
    """``read_frame`` plus the local monotonic time its bytes had all arrived (before decoding)."""
    import time

    header = unpack_header(recv_exact(sock, HEADER.size))
    if header.header_size > HEADER.size:
        recv_exact(sock, header.header_size - HEADER.size)
    payload = recv_exact(sock, header.payload_size)
    arrival = time.monotonic()
    return header, decode_payload(header, payload), arrival
