"""MP4 recordings in H.264 (``camera.mp4``, ``overlay.mp4``): what browsers and players show.

Written with PyAV (FFmpeg's libavformat + libx264): H.264 (High profile; Constrained Baseline at
``ultrafast``, the overlay's preset), 4:2:0, the index at the
end as before (a recording cut before its end is refused whole, not half read), an IDR frame
every ``keyint_s`` (a player seeks, and `ffmpeg -c copy` can start a stream from any 2 s).
The writer has the ``write(image)`` / ``release()`` / ``isOpened()`` of ``cv2.VideoWriter``, so
the recorders treat both alike. Without PyAV (the ``video`` extra not installed) or for an odd
image size (4:2:0 needs an even one), the recording falls back to OpenCV's MPEG-4 Part 2
(``mp4v``), with a warning. Reading stays OpenCV's (its FFmpeg decodes both H.264 and the older
``mp4v`` files).
"""

from __future__ import annotations

import logging
from fractions import Fraction
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


class H264Writer:
    """An H.264 MP4 file written frame by frame (BGR uint8 images of one size)."""

    codec = "h264"

    def __init__(
        self,
        path: str | Path,
        fps: float,
        size: tuple[int, int],
        *,
        crf: int = 23,
        preset: str = "superfast",
        keyint_s: float = 2.0,
    ) -> None:
        import av

        self.path = Path(path)
        self.width, self.height = int(size[0]), int(size[1])
        self.container = av.open(str(self.path), "w", format="mp4")
        rate = Fraction(float(fps)).limit_denominator(1001) if fps and fps > 0 else Fraction(10)
        st = self.container.add_stream("libx264", rate=rate)
        st.width, st.height, st.pix_fmt = self.width, self.height, "yuv420p"
        keyint = max(1, round(keyint_s * float(rate)))
        st.codec_context.thread_count = 1  # beside the simulation / the tracker: one core at most
        st.codec_context.options = {
            "preset": preset,
            "crf": str(crf),
            "x264-params": f"keyint={keyint}:min-keyint={keyint}:scenecut=0",
        }
        self.stream = st
        self.count = 0
        self._open = True

    def isOpened(self) -> bool:
        return self._open

    def write(self, image: np.ndarray) -> None:
        import av
        import cv2

        if image.shape[:2] != (self.height, self.width):
            image = cv2.resize(image, (self.width, self.height))
        frame = av.VideoFrame.from_ndarray(
            cv2.cvtColor(image, cv2.COLOR_BGR2YUV_I420), format="yuv420p"
        )
        frame.pts = self.count
        frame.time_base = self.stream.codec_context.time_base or Fraction(1, 10)
        for packet in self.stream.encode(frame):
            self.container.mux(packet)
        self.count += 1

    def release(self) -> None:
        if not self._open:
            return
        self._open = False
        for packet in self.stream.encode(None):
            self.container.mux(packet)
        self.container.close()


def open_mp4_writer(path: str | Path, fps: float, size: tuple[int, int], **kw):
    """An H.264 writer when PyAV is there (and the size is even), else OpenCV's ``mp4v``."""
    import cv2

    w, h = int(size[0]), int(size[1])
    why = None
    if w % 2 or h % 2:
        why = f"{w}x{h} is odd (H.264 4:2:0 needs an even size)"
    else:
        try:
            return H264Writer(path, fps, (w, h), **kw)
        except ImportError:
            why = "PyAV is not installed (pip install 'infotrack[video]')"
        except Exception as exc:  # an FFmpeg without libx264, a bad path: say so, fall back
            why = f"cannot open the H.264 writer: {exc}"
    log.warning("%s: recorded as MPEG-4 Part 2 (mp4v): %s", path, why)
    return cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
