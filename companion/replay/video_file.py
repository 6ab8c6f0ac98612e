"""`companion replay`'s video: the frames of a recorded file, or of a directory of images (a
camera's stills, a frame dump: in name order, each read as OpenCV's ``imread`` reads it), in
order, decoded ahead on a thread."""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from infotrack.config import UserError

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


class VideoReader:
    """Frames of a video file, or of the images in a directory, in order, via OpenCV; knows the
    frame count it announces."""

    def __init__(self, path: str | Path) -> None:
        import cv2

        self.path = Path(path)
        self.images: list[Path] | None = None
        if self.path.is_dir():
            self.images = sorted(
                p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
            )
            if not self.images:
                raise UserError(f"--video {self.path}: a directory with no images in it")
            self.cap, self.fps, self.announced, self.read_count = None, 0.0, len(self.images), 0
            return
        if not self.path.is_file():
            raise UserError(f"--video {self.path}: file not found")
        self.cap = cv2.VideoCapture(str(self.path))
        if not self.cap.isOpened():
            raise UserError(
                f"--video {self.path}: OpenCV cannot open it as a video (not a video, damaged, "
                "or an MP4 cut before its index was written)"
            )
        self.fps = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)
        count = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.announced = count if count > 0 else None
        self.read_count = 0

    def beside(self, name: str) -> Path:
        """A file that goes with the video: next to the file, or inside the directory."""
        return self.path / name if self.images is not None else self.path.with_name(name)

    def _read(self, n: int) -> tuple[bool, np.ndarray | None]:
        if self.images is None:
            return self.cap.read()
        if n >= len(self.images):
            return False, None
        import cv2

        image = cv2.imread(str(self.images[n]), cv2.IMREAD_COLOR)
        if image is None:
            log.warning("%s: cannot read it as an image; the images end here", self.images[n])
        return image is not None, image

    def _decode(self, out: queue.Queue, stop: threading.Event) -> None:
        """Decode ahead on a thread (OpenCV releases the GIL), None at the end."""
        n = 0
        while not stop.is_set():
            try:
                ok, image = self._read(n)
            except Exception as exc:
                log.warning("%s: read failed at frame %d: %s", self.path, n, exc)
                ok, image = False, None
            item = image if ok and image is not None else None
            while not stop.is_set():
                try:
                    out.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if item is None:
                return
            n += 1

    def frames(self, prefetch: int = 8) -> Iterator[tuple[int, np.ndarray]]:
        """(index, BGR image) of every readable frame, in order, decoded ``prefetch`` ahead."""
        q: queue.Queue = queue.Queue(maxsize=prefetch)
        stop = threading.Event()
        worker = threading.Thread(target=self._decode, args=(q, stop), name="video", daemon=True)
        worker.start()
        try:
            while (image := q.get()) is not None:
                i = self.read_count
                self.read_count += 1
                yield i, image
        finally:
            stop.set()
            worker.join(timeout=10.0)

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
