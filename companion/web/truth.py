"""The simulator's truth for the web view: follow a growing ``truth.jsonl`` (``flightsim run``).

Only the view reads it (the true target on the map); the tracker never sees it. A line is taken
once it is complete; a truncated or corrupt line is counted and skipped.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger(__name__)


class TruthFollower:
    """A thread that reads new complete lines of a JSONL file and hands each target position on."""

    def __init__(
        self, path: str | Path, on_truth: Callable[[float, tuple[float, float]], None]
    ) -> None:
        self.path = Path(path)
        self.on_truth = on_truth
        self.records = 0
        self.bad_lines = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="truth-follower", daemon=True)

    def start(self) -> TruthFollower:
        self._thread.start()
        return self

    def _run(self) -> None:
        offset, partial = 0, b""
        while not self._stop.wait(0.1):
            try:
                with self.path.open("rb") as fh:
                    fh.seek(offset)
                    chunk = fh.read()
            except OSError:
                continue  # not written yet
            offset += len(chunk)
            *lines, partial = (partial + chunk).split(b"\n")
            for line in lines:
                self._take(line)

    def _take(self, line: bytes) -> None:
        try:
            rec = json.loads(line)
            n, e = rec["target"]["position_ne"][:2]
            self.on_truth(float(rec["time_s"]), (float(n), float(e)))
            self.records += 1
        except (ValueError, KeyError, TypeError, IndexError):
            self.bad_lines += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
