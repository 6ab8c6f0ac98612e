"""MAVLink 2 signing shared by `flightsim run` and `companion run` (``--signing-key FILE``).

The key file holds either exactly 32 raw key bytes, or a passphrase (surrounding whitespace
stripped) that becomes the key as SHA-256 of its UTF-8 bytes, as MAVProxy's ``signing setup
PASSPHRASE`` derives it. A key file readable by group or others is used, with a warning.

``install_signing`` puts the key on a pymavlink connection and closes a hole in pymavlink's
``check_signature``: it records a stream's timestamp *before* it verifies the signature, so one
forged packet with a far-future timestamp would make every later rightly signed packet of that
stream look replayed (a denial of service), and forged packets with made-up (link, system,
component) ids would grow its table without bound. Here a packet whose signature fails leaves the
timestamp table as it was; the replay check itself (a timestamp not newer than the stream's last
is rejected) is pymavlink's and is kept.

``RateLimitedWarning`` logs the first rejection at once and then at most one summary line per
interval, so a flood of unsigned packets cannot flood the log.
"""

from __future__ import annotations

import hashlib
import logging
import stat
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from infotrack.config import UserError

KEY_BYTES = 32
log = logging.getLogger(__name__)


def load_signing_key(path: str | Path, flag: str = "--signing-key") -> bytes:
    """The 32-byte signing key in ``path`` (raw key or passphrase); UserError if unusable."""
    p = Path(path)
    try:
        raw = p.read_bytes()
        mode = p.stat().st_mode
    except OSError as exc:
        raise UserError(f"{flag} {p}: cannot read: {exc.strerror}") from None
    if mode & (stat.S_IRGRP | stat.S_IROTH):
        log.warning("%s %s: the key file is readable by others (chmod 600 %s)", flag, p, p)
    if len(raw) == KEY_BYTES:
        return raw
    text = raw.decode("utf-8", errors="replace").strip()
    if not text:
        raise UserError(f"{flag} {p}: the file is empty")
    return hashlib.sha256(text.encode("utf-8")).digest()


def install_signing(
    conn: Any,
    key: bytes,
    *,
    link_id: int = 0,
    allow_unsigned: Callable[[Any, int], bool] | None = None,
) -> None:
    """Sign everything ``conn`` (a mavutil connection) sends; accept only rightly signed input.

    ``allow_unsigned(mav, msg_id)`` may let some unsigned messages through (default: none).
    A failed signature check does not move the stream's replay timestamp (see module docstring).
    """
    conn.setup_signing(
        key,
        sign_outgoing=True,
        allow_unsigned_callback=allow_unsigned or (lambda mav, msg_id: False),
        link_id=link_id,
    )
    mav = conn.mav
    original = mav.check_signature

    def checked(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        table = mav.signing.stream_timestamps
        stream = (msgbuf[-13], src_system, src_component)
        before = table.get(stream)
        ok = original(msgbuf, src_system, src_component)
        if not ok:
            if before is None:
                table.pop(stream, None)
            else:
                table[stream] = before
        return ok

    mav.check_signature = checked


class RateLimitedWarning:
    """A warning logged at the first event, then at most once per ``interval_s`` with a count."""

    def __init__(
        self,
        logger: logging.Logger,
        what: str,
        interval_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger = logger
        self.what = what
        self.interval_s = interval_s
        self.clock = clock
        self.total = 0
        self.logged = 0
        self._pending = 0
        self._last = -float("inf")

    def note(self, detail: str = "") -> None:
        """Count one event; log if the interval since the last line has passed."""
        self.total += 1
        self._pending += 1
        now = self.clock()
        if now - self._last >= self.interval_s:
            suffix = f" ({detail})" if detail else ""
            self.logger.warning(
                "%s: %d ignored since the last report, %d in all%s",
                self.what,
                self._pending,
                self.total,
                suffix,
            )
            self.logged += 1
            self._pending = 0
            self._last = now
