"""The replay's overlay video written off the tracker loop's thread."""

from __future__ import annotations

import numpy as np


class BackgroundWriter:
    """Encodes overlay frames on its own thread (OpenCV releases the GIL while encoding), so the
    tracker loop does not wait for the MP4 encoder; a bounded queue keeps memory flat."""

    def __init__(self, writer, depth: int = 8) -> None:
        import queue
        import threading

        self.writer = writer
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._thread = threading.Thread(target=self._run, name="overlay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (image := self._q.get()) is not None:
            self.writer.write(image)

    def write(self, image: np.ndarray) -> None:
        self._q.put(image)

    def release(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=60.0)
        self.writer.release()
