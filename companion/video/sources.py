"""Frame sources for the live loop: RTP/H.264, the flightsim frame stream and any OpenCV source.

Every source yields ``VideoFrame``s stamped on the autopilot's boot clock. A reader thread fills a
small bounded queue; when the consumer falls behind, the oldest queued frame is dropped and counted.
Dropped, lost or corrupt frames are only counted: they are never turned into "no detection"
observations (only frames actually looked at remove probability from the footprint).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from companion.video.base import FrameSource, VideoFrame
from infotrack.config import UserError

log = logging.getLogger(__name__)


class OpenCVSource(FrameSource):
    """A device index, /dev/videoN, rtsp/http URL or file read with OpenCV.

    Frames are stamped on arrival with the local monotonic clock minus ``latency_s``, mapped to the
    autopilot clock with ``to_boot`` (TIMESYNC); a frame that arrives before the clock is known is
    dropped and counted. A file is paced at its own frame rate when ``pace_files`` is true.
    """

    name = "opencv"

    def __init__(
        self,
        uri: str,
        to_boot: Callable[[float], float | None],
        latency_s: float = 0.0,
        pace_files: bool = True,
        queue_size: int = 4,
        backend: str | None = None,
    ) -> None:
        super().__init__(queue_size)
        import cv2

        self.uri = uri
        self.to_boot = to_boot
        self.latency_s = float(latency_s)
        target: int | str = int(uri) if uri.isdigit() else uri
        if backend == "gstreamer":
            if not gstreamer_available():
                raise UserError(
                    f"--video {uri!r}: a GStreamer pipeline, but this OpenCV has no GStreamer "
                    "backend (pip's opencv-python-headless has none): install an OpenCV built "
                    "with GStreamer, or end the pipeline in rtph264pay ! udpsink and read it "
                    "with --video rtp://HOST:PORT"
                )
            self._cap = cv2.VideoCapture(uri, cv2.CAP_GSTREAMER)
        else:
            self._cap = cv2.VideoCapture(target)
        if not self._cap.isOpened():
            raise UserError(f"--video {uri}: OpenCV cannot open this source")
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        is_file = (
            backend is None
            and not uri.isdigit()
            and "://" not in uri
            and not uri.startswith("/dev/")
        )
        self._period = (1.0 / fps) if (pace_files and is_file and fps and fps > 0) else 0.0

    def _run(self) -> None:
        seq = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            ok, image = self._cap.read()
            arrival = time.monotonic()
            if not ok or image is None:
                self.counters["end_or_error"] += 1
                break
            seq += 1
            if image.ndim != 3 or image.shape[2] != 3:
                self.counters["corrupt"] += 1
                continue
            boot = self.to_boot(arrival - self.latency_s)
            if boot is None:
                self.counters["unstamped"] += 1
                continue
            self._push(VideoFrame(seq, boot, image, received_s=arrival))
            if self._period:
                next_t += self._period
                self._stop.wait(max(0.0, next_t - time.monotonic()))
        self._cap.release()


class SimStreamSource(FrameSource):
    """The flightsim frame stream (``sim://HOST:PORT``): frames carry their exact sim timestamps.

    Gaps in the sequence numbers are frames the server dropped for us (counted as ``lost``); an
    undecodable frame is counted as ``corrupt`` and skipped. A closed connection is retried
    every ``retry_s`` (counted as ``reconnects``) so tracking resumes when the stream returns.
    """

    name = "sim-stream"

    def __init__(
        self,
        host: str,
        port: int,
        queue_size: int = 4,
        retry_s: float = 0.5,
        connect_timeout_s: float = 5.0,
    ) -> None:
        super().__init__(queue_size)
        self.host, self.port = host, port
        self.retry_s = retry_s
        self._sock = None
        self._last_seq: int | None = None
        self._connect(connect_timeout_s)

    @classmethod
    def from_uri(cls, uri: str, **kw) -> SimStreamSource:
        rest = uri[len("sim://") :]
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit():
            raise UserError(f"--video {uri}: expected sim://HOST:PORT")
        return cls(host, int(port), **kw)

    def _connect(self, timeout_s: float) -> None:
        import socket

        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._sock = socket.create_connection((self.host, self.port), timeout=2.0)
                self._sock.settimeout(None)  # close() shuts the socket down to unblock reads
                return
            except OSError as exc:
                if time.monotonic() >= deadline:
                    raise UserError(
                        f"--video sim://{self.host}:{self.port}: cannot connect: "
                        f"{exc.strerror or exc}"
                    ) from None
                time.sleep(0.1)

    def _run(self) -> None:
        import socket

        from infotrack.frame_wire import FrameDecodeError, read_frame_timed

        while not self._stop.is_set():
            if self._sock is None:
                try:
                    self._sock = socket.create_connection((self.host, self.port), timeout=1.0)
                    self._sock.settimeout(None)
                    self.counters["reconnects"] += 1
                except OSError:
                    self._stop.wait(self.retry_s)
                    continue
            try:
                header, image, arrival = read_frame_timed(self._sock)
            except FrameDecodeError as exc:
                self.counters["corrupt"] += 1  # framing intact: skip it, keep the connection
                self._last_seq = exc.header.seq
                continue
            except ValueError:
                self.counters["corrupt"] += 1
                self._drop_connection()  # framing lost: resynchronise on a new connection
                continue
            except (ConnectionError, OSError):
                self._drop_connection()
                continue
            if self._last_seq is not None and header.seq > self._last_seq + 1:
                self.counters["lost"] += header.seq - self._last_seq - 1
            self._last_seq = header.seq
            self._push(
                VideoFrame(header.seq, header.timestamp_us * 1e-6, image, received_s=arrival)
            )

    def _drop_connection(self) -> None:
        sock, self._sock = self._sock, None  # the reader and close() may both get here
        if sock is None:
            return
        try:
            sock.shutdown(2)  # SHUT_RDWR: wakes a blocked read
        except OSError:
            pass
        try:
            sock.close()
        except OSError:
            pass

    def close(self) -> None:
        self._stop.set()
        self._drop_connection()
        super().close()


def open_source(
    uri: str, to_boot: Callable[[float], float | None], latency_s: float = 0.0
) -> FrameSource:
    """The source ``--video`` names.

    - ``rtp://HOST:PORT`` or ``FILE.sdp``: H.264 over RTP (``companion.video.rtp``);
    - ``sim://HOST:PORT``: the flightsim private frame stream (exact lockstep use);
    - a string with ``!`` in it: a GStreamer pipeline ending in ``appsink``, when this OpenCV has
      the GStreamer backend (pip's opencv-python-headless does not: then one clear error);
    - anything else OpenCV (its FFmpeg backend) opens: ``udp://`` (MPEG-TS), ``rtsp://``,
      ``http://``, a device index or ``/dev/videoN``, a file.
    """
    from companion.video.rtp import RtpSource, is_rtp_uri

    if uri.startswith("sim://"):
        return SimStreamSource.from_uri(uri)
    if is_rtp_uri(uri):
        return RtpSource.from_uri(uri, to_boot, latency_s)
    if "!" in uri:
        return OpenCVSource(uri, to_boot, latency_s, backend="gstreamer")
    return OpenCVSource(uri, to_boot, latency_s)


def gstreamer_available() -> bool:
    """Whether this OpenCV build has the GStreamer backend."""
    import cv2

    info = cv2.getBuildInformation()
    for line in info.splitlines():
        if line.strip().startswith("GStreamer:"):
            return line.split(":", 1)[1].strip().upper().startswith("YES")
    return False
