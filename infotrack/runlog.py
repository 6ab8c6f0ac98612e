"""Run records shared by every command: versions, JSON files and a flushed JSONL log.

A run writes one directory; its JSONL log is flushed line by line (a crash loses at most the last
line) and its summary records seed, config and versions.
"""

from __future__ import annotations

import errno
import json
import logging
import math
import os
import platform
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from infotrack.config import UserError

log = logging.getLogger(__name__)
_LIBS = ("numpy", "scipy", "pymavlink", "jsbsim", "opencv-python-headless")


def versions() -> dict[str, str]:
    """Versions of the code and the libraries a result depends on."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("infotrack", *_LIBS):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def plain(obj: Any) -> Any:
    """JSON-ready copy: arrays to lists, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, np.generic):
        return plain(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def make_run_dir(path: str | Path, flag: str = "--out") -> Path:
    """Create the run directory (one clear error if it cannot be)."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{flag} {p}: cannot create directory: {exc.strerror}") from None
    return p


def write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON (NaN/inf as null)."""
    p = Path(path)
    try:
        p.write_text(json.dumps(plain(obj), indent=2) + "\n")
    except OSError as exc:
        raise UserError(f"{p}: cannot write: {exc.strerror}") from None


def output_path(path: Path, flag: str) -> Path:
    """``path`` with its parent directory made (one clear error naming ``flag`` if it cannot be)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{flag} {path}: cannot create directory: {exc.strerror}") from None
    return path


def write_output_json(path: Path, obj: Any, flag: str) -> None:
    """An experiment's result JSON at the path a flag named, exactly as ``json.dumps`` writes it."""
    try:
        output_path(path, flag).write_text(json.dumps(obj, indent=2) + "\n")
    except OSError as exc:
        raise UserError(f"{flag} {path}: cannot write: {exc.strerror}") from None


def report_json(
    obj: Any, path: str | Path | None = None, show: tuple[str, ...] | None = None
) -> None:
    """A command's JSON result: written to ``path`` (parents made) when given, and printed to
    stdout, all of it or only the ``show`` keys (the shared tail of the benchmarks)."""
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        write_json(path, obj)
    shown = obj if show is None else {k: obj[k] for k in show}
    print(json.dumps(plain(shown), indent=2))


class GuardedFile:
    """An output file that never stops the run: a write that fails (disk full, permission or
    device lost) is counted and warned about, not raised.

    Each record is one unbuffered ``os.write`` of its whole bytes (looping on a short write); a
    record that cannot be written whole is cut off again, so the file always ends at the last
    whole record (a tlog or JSONL reader never meets half a record) and writing resumes cleanly
    when space returns. The first failure is logged at once, later ones at most once per
    ``warn_interval_s`` with the count so far. ``report()`` is what a summary records.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        binary: bool = True,
        warn_interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = Path(path)
        self.binary = binary
        try:
            self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise UserError(f"{self.path}: cannot write: {exc.strerror}") from None
        self.size = 0  # bytes of whole records in the file
        self.written = 0  # records written
        self.lost = 0  # records that could not be written
        self.lost_bytes = 0
        self.last_error: str | None = None
        self.warn_interval_s = warn_interval_s
        self.clock = clock
        self.warnings = 0
        self._warned_at = -math.inf
        self._lost_since_warning = 0

    @property
    def closed(self) -> bool:
        return self._fd is None

    def write(self, data: bytes | str) -> bool:
        """Write one whole record; False (counted, warned) if it could not be."""
        if self._fd is None:
            return False
        buf = memoryview(data.encode() if isinstance(data, str) else data)
        done = 0
        try:
            while done < len(buf):
                n = os.write(self._fd, buf[done:])
                if n <= 0:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                done += n
        except OSError as exc:
            self._failed(exc, len(buf), done)
            return False
        self.size += done
        self.written += 1
        return True

    def _failed(self, exc: OSError, length: int, done: int) -> None:
        if done:  # cut the partial record off again
            try:
                os.ftruncate(self._fd, self.size)
                os.lseek(self._fd, self.size, os.SEEK_SET)
            except OSError:
                pass
        self.lost += 1
        self.lost_bytes += length
        self._lost_since_warning += 1
        self.last_error = exc.strerror or str(exc)
        now = self.clock()
        if now - self._warned_at >= self.warn_interval_s:
            log.warning(
                "%s: cannot write (%s): %d record(s) lost since the last report, %d in all; "
                "the run goes on",
                self.path,
                self.last_error,
                self._lost_since_warning,
                self.lost,
            )
            self._warned_at = now
            self._lost_since_warning = 0
            self.warnings += 1

    def flush(self) -> None:
        """Nothing to do: every record is written through at once."""

    def report(self) -> dict[str, Any]:
        return {
            "written": self.written,
            "lost": self.lost,
            "lost_bytes": self.lost_bytes,
            "last_error": self.last_error,
        }

    def close(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError as exc:
                self.last_error = exc.strerror or str(exc)
            self._fd = None


class JsonlWriter:
    """Append-only JSON-lines log, each record written through at once (a crash loses at most
    the line being written); a record that cannot be written (disk full) is counted, not
    raised (``GuardedFile``): the run that logs goes on."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.file = GuardedFile(self.path, binary=False)

    @property
    def count(self) -> int:
        return self.file.written

    @property
    def lost(self) -> int:
        return self.file.lost

    def write(self, record: dict[str, Any]) -> bool:
        return self.file.write(json.dumps(plain(record), separators=(",", ":")) + "\n")

    def close(self) -> None:
        self.file.close()


class GuardedVideo:
    """A video writer (OpenCV's ``VideoWriter`` or anything with ``write`` / ``release``) that
    never stops the run. OpenCV reports no write failure, so a frame is handed over only while
    the file's filesystem is writable and has ``min_free_bytes`` free (checked with ``statvfs``,
    a few microseconds); frames held back, and writes that raise, are counted and warned about like
    ``GuardedFile``'s records. Writing resumes when space returns."""

    def __init__(
        self,
        writer: Any,
        path: str | Path,
        *,
        min_free_bytes: int = 4 << 20,
        warn_interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.writer = writer
        self.path = Path(path)
        self.min_free_bytes = int(min_free_bytes)
        self.written = 0
        self.lost = 0
        self.last_error: str | None = None
        self.warnings = 0
        self.warn_interval_s = warn_interval_s
        self.clock = clock
        self._warned_at = -math.inf
        self._lost_since_warning = 0

    def _room(self) -> str | None:
        """None when there is room for a frame, else why not."""
        try:
            st = os.statvfs(self.path.parent)
        except OSError as exc:
            return exc.strerror or str(exc)
        if st.f_flag & os.ST_RDONLY:
            return os.strerror(errno.EROFS)
        if st.f_bavail * st.f_frsize < self.min_free_bytes:
            return os.strerror(errno.ENOSPC)
        return None

    def write(self, image: Any) -> bool:
        why = self._room()
        if why is None:
            try:
                self.writer.write(image)
                self.written += 1
                return True
            except Exception as exc:  # OpenCV raises cv2.error; a failing encoder anything
                why = str(exc) or type(exc).__name__
        self.lost += 1
        self._lost_since_warning += 1
        self.last_error = why
        now = self.clock()
        if now - self._warned_at >= self.warn_interval_s:
            log.warning(
                "%s: frame not written (%s): %d frame(s) lost since the last report, %d in all; "
                "the run goes on",
                self.path,
                why,
                self._lost_since_warning,
                self.lost,
            )
            self._warned_at, self._lost_since_warning = now, 0
            self.warnings += 1
        return False

    def report(self) -> dict[str, Any]:
        return {"written": self.written, "lost": self.lost, "last_error": self.last_error}

    def release(self) -> None:
        try:
            self.writer.release()
        except Exception as exc:
            self.last_error = str(exc) or type(exc).__name__


class SummaryReserve:
    """Room kept on the output disk for the run's summary: a file of ``size`` bytes made at the
    start and deleted when the summary is written, or just before a second try if writing it
    failed (a full disk). If even then it cannot be written, ``write`` prints the summary to
    stdout (the one place left) and returns False."""

    def __init__(self, directory: str | Path, size: int = 256 << 10) -> None:
        self.path = Path(directory) / ".summary-reserve"
        self.made = False
        try:
            with self.path.open("wb") as fh:
                fh.write(b"\0" * size)
            self.made = True
        except OSError as exc:
            log.warning("%s: no room kept for the summary (%s)", self.path, exc.strerror)
            self.path.unlink(missing_ok=True)

    def release(self) -> None:
        try:
            self.path.unlink(missing_ok=True)
        except OSError:
            pass

    def write(self, path: str | Path, obj: Any) -> bool:
        """Write ``obj`` as JSON to ``path`` (using the reserved room if the disk is full)."""
        p = Path(path)
        text = json.dumps(plain(obj), indent=2) + "\n"
        for attempt in range(2):
            try:
                p.write_text(text)
                self.release()
                return True
            except OSError as exc:
                try:
                    p.unlink(missing_ok=True)
                except OSError:
                    pass
                self.release()  # the room kept for this: try once more
                if attempt:
                    log.warning("%s: cannot write (%s): the summary follows on stdout", p, exc)
        print(text, end="", flush=True)
        return False


def lost_writes(*outputs: Any) -> dict[str, Any]:
    """The summary's account of the outputs (``GuardedFile`` / ``GuardedVideo``, None for one
    not written): per file name what was written and lost, and the total lost."""
    files = {out.path.name: out.report() for out in outputs if out is not None}
    return {"lost": sum(f["lost"] for f in files.values()), "files": files}
