"""Whole-datagram MAVLink parsing on UDP links (shared by `flightsim run` and `companion run`).

pymavlink parses a UDP link as one byte stream: a frame cut short at the end of one datagram is
completed with the bytes of the next datagram, whoever sent it. One truncated packet from any
sender therefore swallows the next real one (both fail their CRC), and a steady trickle of cut
frames can hide every HEARTBEAT of the autopilot. On UDP a frame never continues in another
datagram, so ``whole_datagrams(conn)`` drops what is left of a cut frame when the next
datagram arrives (counted in the returned guard's ``dropped``). Complete frames left in the
parser (several frames in one datagram) are kept. TCP and serial links are left alone.
"""

from __future__ import annotations

from typing import Any

_V2, _V1 = 0xFD, 0xFE


def cut_tail(rest: bytes | bytearray) -> int | None:
    """Offset in ``rest`` (unparsed bytes) where a frame starts that the bytes do not complete;
    None if every frame in ``rest`` is whole. Bytes before a frame marker are skipped, as the
    parser skips them."""
    i, n = 0, len(rest)
    while i < n:
        if rest[i] == _V2:
            need = 12 + rest[i + 1] + (13 if rest[i + 2] & 0x01 else 0) if i + 10 <= n else None
        elif rest[i] == _V1:
            need = 8 + rest[i + 1] if i + 6 <= n else None
        else:
            i += 1
            continue
        if need is None or i + need > n:
            return i
        i += need
    return None


class DatagramGuard:
    """Installed on one pymavlink UDP connection by ``whole_datagrams``."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.dropped = 0
        self._recv = conn.recv
        conn.recv = self.recv

    def recv(self, n: int | None = None) -> bytes:
        data = self._recv(n)
        if data:
            mav = self.conn.mav
            cut = cut_tail(mav.buf[mav.buf_index :])
            if cut is not None:
                self.dropped += 1
                del mav.buf[mav.buf_index + cut :]
                if cut == 0:  # the parser was waiting for the rest of this frame
                    mav.expected_length = 8  # pymavlink's initial value (HEADER_LEN_V1 + 2)
        return data


def whole_datagrams(conn: Any) -> DatagramGuard | None:
    """Guard a pymavlink connection if it is a UDP one; None otherwise."""
    from pymavlink import mavutil

    if not isinstance(conn, mavutil.mavudp):
        return None
    return DatagramGuard(conn)
