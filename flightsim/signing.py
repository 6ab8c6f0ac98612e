"""MAVLink 2 signing key for `flightsim run --signing-key FILE`.

The file holds either exactly 32 raw key bytes, or a passphrase (surrounding whitespace stripped)
that becomes the key as SHA-256 of its UTF-8 bytes, as MAVProxy's ``signing setup PASSPHRASE``
derives it. The companion reads the same file the same way (companion/link/mavlink_link.py; the
simulator may not import the companion, so the rule is written here too).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from camera.config import UserError

KEY_BYTES = 32


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte signing key in ``path`` (raw key or passphrase); UserError if unusable."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise UserError(f"--signing-key {p}: cannot read: {exc.strerror}") from None
    if len(raw) == KEY_BYTES:
        return raw
    text = raw.decode("utf-8", errors="replace").strip()
    if not text:
        raise UserError(f"--signing-key {p}: the file is empty")
    return hashlib.sha256(text.encode("utf-8")).digest()
