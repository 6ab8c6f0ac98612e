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
        starts = [j for j in (rest.find(b"\xfd", i), rest.find(b"\xfe", i)) if j >= 0]
        if not starts:
            return None  # only garbage left: the parser skips it, it completes nothing
        i = min(starts)
        if rest[i] == _V2:
            need = 12 + rest[i + 1] + (13 if rest[i + 2] & 0x01 else 0) if i + 10 <= n else None
        else:
            need = 8 + rest[i + 1] if i + 6 <= n else None
        if need is None or i + need > n:
            return i
        i += need
    return None


class DatagramGuard:
    """Installed on one pymavlink UDP connection by ``whole_datagrams``.

    Each datagram is checked alone when it arrives (O(its length)); if it ends in a cut frame,
    that tail is removed from the parser's buffer when the next datagram arrives (the buffer
    then ends with it: nothing else was appended in between).
    """

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.dropped = 0
        self._tail = 0  # length of the cut frame at the end of the last datagram
        self._recv = conn.recv
        conn.recv = self.recv

    def recv(self, n: int | None = None) -> bytes:
        data = self._recv(n)
        if not data:
            return data
        mav = self.conn.mav
        if self._tail:
            drop = min(self._tail, mav.buf_len())
            if drop > 0:
                self.dropped += 1
                del mav.buf[len(mav.buf) - drop :]
                if mav.buf_len() == 0:
                    mav.expected_length = 8  # pymavlink's initial value (HEADER_LEN_V1 + 2)
        cut = cut_tail(data)
        self._tail = 0 if cut is None else len(data) - cut
        return data


def whole_datagrams(conn: Any) -> DatagramGuard | None:
    """Guard a pymavlink connection if it is a UDP one; None otherwise."""
    from pymavlink import mavutil

    if not isinstance(conn, mavutil.mavudp):
        return None
    return DatagramGuard(conn)
