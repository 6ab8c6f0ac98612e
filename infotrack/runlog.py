"""Run records shared by every command: versions, JSON files and a flushed JSONL log.

A run writes one directory; its JSONL log is flushed line by line (a crash loses at most the last
line) and its summary records seed, config and versions.
"""

from __future__ import annotations

import json
import math
import platform
from importlib import metadata
from pathlib import Path
from typing import IO, Any

import numpy as np

from infotrack.config import UserError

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


def _plain(obj: Any) -> Any:
    """JSON-ready copy: arrays to lists, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return _plain(obj.item())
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
        p.write_text(json.dumps(_plain(obj), indent=2) + "\n")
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
    print(json.dumps(_plain(shown), indent=2))


class JsonlWriter:
    """Append-only JSON-lines log, flushed after every record."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._fh: IO[str] | None = self.path.open("w")
        except OSError as exc:
            raise UserError(f"{self.path}: cannot write: {exc.strerror}") from None
        self.count = 0

    def write(self, record: dict[str, Any]) -> None:
        if self._fh is None:
            return
        self._fh.write(json.dumps(_plain(record), separators=(",", ":")) + "\n")
        self._fh.flush()
        self.count += 1

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
