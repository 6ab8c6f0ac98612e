"""What every frame source is: ``VideoFrame`` and the ``FrameSource`` base (a reader thread
filling a small bounded queue; when the consumer falls behind, the oldest frame is dropped and
counted). The sources: ``companion.video.sources`` and ``companion.video.rtp``."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VideoFrame:
    """One image with its capture time on the autopilot clock (s) and its sequence number.

    ``received_s``: local monotonic time its data arrived, before decoding (None: when read);
    ``rtp_timestamp``: its RTP timestamp (RTP sources only)."""

    seq: int
    time_s: float
    image: np.ndarray
    received_s: float | None = None
    rtp_timestamp: int | None = None


class FrameSource:
    """Base: a reader thread pushes frames into a bounded queue; ``read`` pops them."""

    name = "source"

    def __init__(self, queue_size: int = 4) -> None:
        self._queue: queue.Queue[VideoFrame] = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.counters: Counter = Counter()
        self.last_frame_local: float | None = None

    def start(self) -> FrameSource:
        self._thread = threading.Thread(target=self._run_guarded, name=self.name, daemon=True)
        self._thread.start()
        return self

    def _run_guarded(self) -> None:
        try:
            self._run()
        except Exception as exc:  # a reader must never take the process down
            self.counters["reader_failures"] += 1
            log.warning("%s reader stopped: %s", self.name, exc)

    def _run(self) -> None:  # pragma: no cover - subclasses implement
        raise NotImplementedError

    def _push(self, frame: VideoFrame) -> None:
        self.counters["received"] += 1
        self.last_frame_local = time.monotonic()
        while True:
            try:
                self._queue.put_nowait(frame)
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()
                    self.counters["dropped"] += 1
                except queue.Empty:
                    pass

    def read(self, timeout: float = 0.1) -> VideoFrame | None:
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
