"""UDP datagrams sent and received a frame at a time, without handing the GIL over per datagram.

A video frame is 5-20 RTP packets. Python's ``socket`` releases the interpreter lock around every
``send``/``recv``; when another thread is busy in Python (the simulation loop, the tracker), the
thread that gave the lock up waits for it again, up to the switch interval (5 ms) each time, so a
frame's packets were spread over tens of milliseconds on a loaded machine. Here the packets of one
frame are sent, and the packets already waiting are received, by libc's ``send``/``recv`` called
through ``ctypes.PyDLL`` (which keeps the lock: each call takes microseconds and never blocks,
``MSG_DONTWAIT``). Where libc cannot be loaded (not POSIX) it falls back to the ``socket`` calls.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import socket

MSG_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0x40)


def _libc():
    try:
        lib = ctypes.PyDLL(ctypes.util.find_library("c") or None, use_errno=True)
        send, recv = lib.send, lib.recv
    except (OSError, AttributeError):
        return None
    for f in (send, recv):
        f.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        f.restype = ctypes.c_ssize_t
    return send, recv


_LIBC = _libc()


def send_batch(sock: socket.socket, packets: list[bytes]) -> int:
    """Send each packet on a *connected* UDP socket; returns how many could not be sent
    (a full buffer, or ICMP port unreachable: nobody listening yet)."""
    failed = 0
    if _LIBC is None or MSG_DONTWAIT == 0:
        for p in packets:
            try:
                sock.send(p)
            except OSError:
                failed += 1
        return failed
    send = _LIBC[0]
    fd = sock.fileno()
    for p in packets:
        if send(fd, p, len(p), MSG_DONTWAIT) < 0:
            failed += 1
    return failed


class Receiver:
    """Drains the datagrams waiting on a UDP socket (never blocks)."""

    def __init__(self, sock: socket.socket, size: int = 65536) -> None:
        self.sock = sock
        self.size = size
        self.buf = ctypes.create_string_buffer(size)

    def drain(self, limit: int = 256) -> list[bytes]:
        out: list[bytes] = []
        if _LIBC is None:
            return out  # the caller's blocking recv takes them one by one
        recv = _LIBC[1]
        fd = self.sock.fileno()
        while len(out) < limit:
            n = recv(fd, self.buf, self.size, MSG_DONTWAIT)
            if n < 0:
                err = ctypes.get_errno()
                if err in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                    break
                raise OSError(err, "recv")
            out.append(ctypes.string_at(self.buf, n))
        return out
