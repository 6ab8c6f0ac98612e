"""MAVLink FTP as the simulator answers it: a NAK to every request (it has no files).

Ground stations open files over FTP (parameter files, the mission) and fall back to the
ordinary protocols on a NAK, so a correct NAK is all they need: FILE_NOT_FOUND for the
operations that name a file or folder, FAIL for any other.
"""

from __future__ import annotations

import struct
from typing import Any

from flightsim.mavlink.common import mavlink

# MAVLink FTP opcodes and NAK error codes (payload layout of FILE_TRANSFER_PROTOCOL).
_FTP_NAK = 129
_FTP_ERR_FAIL = 1
_FTP_ERR_FILE_NOT_FOUND = 10
_FTP_OPEN_OPS = {3, 4, 6, 11, 12, 13}  # ListDirectory, OpenFileRO, CreateFile, Remove..., CRC32


def ftp_nak(msg: Any) -> Any:
    """The FILE_TRANSFER_PROTOCOL message answering one request with a NAK."""
    payload = bytes(msg.payload)
    seq, session, opcode = struct.unpack_from("<HBB", payload)
    error = _FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_OPEN_OPS else _FTP_ERR_FAIL
    reply = bytearray(251)
    struct.pack_into(
        "<HBBBBBBI", reply, 0, (seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0, 0
    )
    reply[12] = error
    return mavlink.MAVLink_file_transfer_protocol_message(
        0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)
    )
