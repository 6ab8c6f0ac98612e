"""`companion replay` inputs: a telemetry log as a pose history, frame times, and the video.

Telemetry comes through pymavlink (``mavutil.mavlink_connection(path)``): a MAVLink ``.tlog``
(ATTITUDE + GLOBAL_POSITION_INT on the autopilot's boot clock, HOME_POSITION / GPS_GLOBAL_ORIGIN
for the home) or an ArduPilot DataFlash ``.bin`` (ATT or AHR2 for attitude, POS or AHR2 for
position, ORGN for the home; TimeUS is the boot clock). Real logs are imperfect, so every series is
made strictly increasing here: repeated stamps (the same message logged from two links) are
dropped and counted, a stamp that goes back is dropped and reported as a jump, and a forward gap
longer than the pose gap is reported as a jump (``PoseHistory`` then refuses poses inside it).
An autopilot reboot (both streams' clocks restarting, ``companion/replay/reboots.py``) is not a
jump: each boot is cleaned on its own and shifted onto one continuous replay clock.
A log that stops being readable before its end is read up to there, with a warning saying where.

With a gimballed camera the log's gimbal attitudes (GIMBAL_DEVICE_ATTITUDE_STATUS, DataFlash MNT)
are read too, and placed by ``companion/replay/gimbal_log.py``.

Frames are aligned by a frame-timestamp file (``frames.csv``: ``seq,time_us`` as `flightsim run
--record` writes it, one row per video frame in video order, with a gimbal also its angles) or
by a start time plus the frame rate; an offset is added in both cases (frame clock + offset =
telemetry clock). The video is read by ``companion/replay/video_file.py``.
"""

from __future__ import annotations

import logging
import math
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.link.pose_history import PoseHistory
from companion.replay.gimbal_log import (
    DATAFLASH_GIMBAL,
    TLOG_GIMBAL,
    GimbalLog,
    add_gimbal_log,
    angle_field,
)
from companion.replay.reboots import (
    BootMap,
    boot_offsets,
    epochs_of,
    paired_reboots,
    restart_points,
)
from infotrack.config import UserError
from infotrack.geodesy import Home, geodetic_to_ned

log = logging.getLogger(__name__)

TLOG_TYPES = ["HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"]
DATAFLASH_TYPES = ["ATT", "AHR2", "POS", "ORGN", DATAFLASH_GIMBAL]
GIMBAL_COLUMNS = ("gimbal_pitch_rad", "gimbal_yaw_rad")  # frames.csv of a gimbal recording
MAX_JUMPS_LISTED = 20
UNREAD_TAIL_BYTES = 4096  # a log read to within this of its end counts as read to the end


@dataclass
class Series:
    """One telemetry stream: times (s, boot clock) and rows, in log order."""

    name: str
    t: list[float] = field(default_factory=list)
    rows: list[tuple[float, ...]] = field(default_factory=list)
    log_t: list[float] = field(default_factory=list)  # the logger's clock (tlog), else nan

    def add(self, t: float, *row: float, log_t: float = math.nan) -> None:
        self.t.append(float(t))
        self.rows.append(tuple(float(v) for v in row))
        self.log_t.append(float(log_t))


@dataclass(frozen=True)
class Jump:
    """A timestamp discontinuity in one stream: the stamp before and the stamp after."""

    stream: str
    before_s: float
    after_s: float

    @property
    def kind(self) -> str:
        return "backward" if self.after_s < self.before_s else "gap"

    def to_dict(self) -> dict:
        return {
            "stream": self.stream,
            "kind": self.kind,
            "before_s": self.before_s,
            "after_s": self.after_s,
            "step_s": self.after_s - self.before_s,
        }


def clean_series(
    t: np.ndarray, max_gap_s: float, name: str
) -> tuple[np.ndarray, list[Jump], Counter]:
    """Mask of the samples kept in a strictly increasing series, its jumps, and counts.

    A sample stamped like the one kept before it is a duplicate; earlier than it, a backward jump
    (dropped until the stamps pass the last kept one again); later by more than ``max_gap_s``,
    a gap (kept, reported)."""
    t = np.asarray(t, float)
    keep = np.zeros(len(t), bool)
    jumps: list[Jump] = []
    counts: Counter = Counter()
    last = -math.inf
    going_back = False
    for i, ti in enumerate(t):
        if not math.isfinite(ti):
            counts["non_finite"] += 1
            continue
        if ti == last:
            counts["duplicates"] += 1
            continue
        if ti < last:
            counts["backward"] += 1
            if not going_back:
                jumps.append(Jump(name, last, float(ti)))
                going_back = True
            continue
        going_back = False
        if math.isfinite(last) and ti - last > max_gap_s:
            jumps.append(Jump(name, last, float(ti)))
            counts["gaps"] += 1
        keep[i] = True
        last = ti
    return keep, jumps, counts


def clean_epochs(
    t: np.ndarray, epoch: np.ndarray, max_gap_s: float, name: str
) -> tuple[np.ndarray, list[Jump], Counter]:
    """``clean_series`` on each boot epoch of a series on its own (epochs are index ranges)."""
    keep = np.zeros(len(t), bool)
    jumps: list[Jump] = []
    counts: Counter = Counter()
    for k in np.unique(epoch) if len(epoch) else ():
        idx = np.flatnonzero(epoch == k)
        kk, jj, cc = clean_series(t[idx], max_gap_s, name)
        keep[idx] = kk
        jumps += jj
        counts += cc
    return keep, jumps, counts


def finite_difference_velocity(t: np.ndarray, ned: np.ndarray) -> np.ndarray:
    """(N, 3) NED velocity by differences of positions (for logs without a velocity)."""
    if len(t) < 2:
        return np.zeros_like(ned)
    return np.gradient(ned, t, axis=0)


@dataclass
class TelemetryLog:
    """What was read from a log: raw series, the home it names, counts, and where it ended."""

    path: Path
    kind: str  # "tlog" or "dataflash"
    attitude: Series  # roll, pitch, yaw (rad), p, q, r (rad/s)
    position: Series  # lat_deg, lon_deg, alt_msl_m, rel_alt_m (nan: unknown), vn, ve, vd (nan)
    home: Home | None
    home_source: str | None
    counters: Counter
    warnings: list[str]
    end_time_s: float | None = None
    gimbal: GimbalLog = field(default_factory=GimbalLog)  # the gimbal's attitude, if logged

    def resolve_home(self, config_home: Home | None) -> tuple[Home, str]:
        """The config's [home], else the log's home, else the first position (ground below)."""
        if config_home is not None:
            return config_home, "config [home]"
        if self.home is not None:
            return self.home, self.home_source or "log"
        if self.position.rows:
            lat, lon, alt, rel = self.position.rows[0][:4]
            ground = alt - rel if math.isfinite(rel) else alt
            return Home(lat, lon, ground), "first position in the log"
        raise UserError(f"--telemetry {self.path}: no home and no position in the log")

    def pose_history(
        self, home: Home, max_gap_s: float
    ) -> tuple[PoseHistory, list[Jump], dict[str, int], BootMap]:
        """A PoseHistory holding the whole log on the replay clock (strictly increasing across
        reboots), its jumps, counts, and the boot epochs with their shifts."""
        att_t = np.asarray(self.attitude.t, float)
        pos_t = np.asarray(self.position.t, float)
        reboots = paired_reboots(restart_points(att_t), restart_points(pos_t))
        ep_a = epochs_of(len(att_t), [r[0] for r in reboots])
        ep_p = epochs_of(len(pos_t), [r[1] for r in reboots])
        keep_a, jumps_a, count_a = clean_epochs(att_t, ep_a, max_gap_s, "attitude")
        keep_p, jumps_p, count_p = clean_epochs(pos_t, ep_p, max_gap_s, "position")
        kept = [
            (t[k], np.asarray(series.log_t, float)[k], ep[k])
            for t, series, ep, k in (
                (att_t, self.attitude, ep_a, keep_a),
                (pos_t, self.position, ep_p, keep_p),
            )
        ]
        offsets, how = boot_offsets(kept, len(reboots) + 1, max_gap_s)
        boots = BootMap(offsets)
        for k, ((_, _, before, after), found) in enumerate(zip(reboots, how, strict=True), 1):
            boots.reboots.append(
                {"boot": k + 1, "before_s": before, "after_s": after, "shift_s": offsets[k]}
                | {"gap_from": found}
            )
        att_t = att_t + np.asarray(offsets)[ep_a]  # the replay clock
        pos_t = pos_t + np.asarray(offsets)[ep_p]
        if keep_a.any() and keep_p.any():
            ta, tp = att_t[keep_a], pos_t[keep_p]
            boots.span_s = (max(ta.min(), tp.min()), min(ta.max(), tp.max()))
        hist = PoseHistory(max(len(att_t), len(pos_t), len(self.gimbal), 2), max_gap_s)
        att = np.asarray(self.attitude.rows, float).reshape(-1, 6)[keep_a]
        for ti, row in zip(att_t[keep_a], att, strict=True):
            hist.add_attitude(ti, row[0], row[1], row[2], (row[3], row[4], row[5]))
        pos = np.asarray(self.position.rows, float).reshape(-1, 7)[keep_p]
        tp = pos_t[keep_p]
        if len(pos):
            ned = geodetic_to_ned(pos[:, 0], pos[:, 1], np.zeros(len(pos)), home)
            rel = np.where(np.isfinite(pos[:, 3]), pos[:, 3], pos[:, 2] - home.alt_m)
            ned[:, 2] = -rel
            vel = pos[:, 4:7]
            if not np.all(np.isfinite(vel)):
                fd = finite_difference_velocity(tp, ned)
                vel = np.where(np.isfinite(vel), vel, fd)
            for ti, p, v in zip(tp, ned, vel, strict=True):
                hist.add_position(ti, p, v)
        counts = {f"attitude_{k}": v for k, v in count_a.items()}
        counts |= {f"position_{k}": v for k, v in count_p.items()}
        counts["attitude_samples"] = int(keep_a.sum())
        counts["position_samples"] = int(keep_p.sum())
        counts |= add_gimbal_log(hist, self.gimbal, boots)  # after the aircraft's attitude
        counts["rejected_samples"] = hist.rejected
        counts["reboots"] = boots.count
        return hist, sorted(jumps_a + jumps_p, key=lambda j: j.before_s), counts, boots

    def span_s(self) -> tuple[float, float] | None:
        a, p = self.attitude.t, self.position.t
        if not a or not p:
            return None
        return max(min(a), min(p)), min(max(a), max(p))


def _open_log(path: Path, kind: str) -> tuple[object, str | None]:
    """pymavlink's reader for the file; a tlog its index cannot take is read as a stream.
    MAVLink 2's dialect: messages above id 255 (the gimbal's) are parsed, not bad data."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    mavutil.set_dialect("ardupilotmega")
    try:
        return mavutil.mavlink_connection(str(path)), None
    except Exception as exc:  # pymavlink raises many kinds on a bad file
        if kind != "tlog":
            raise UserError(f"--telemetry {path}: pymavlink cannot read it: {exc}") from None
        first = exc
    try:  # the indexed (mmap) tlog reader trips on some damage; the streaming one resyncs
        conn = mavutil.mavlogfile(str(path), robust_parsing=True)
    except Exception as exc:
        raise UserError(f"--telemetry {path}: pymavlink cannot read it: {exc}") from None
    return conn, (
        f"telemetry {path}: pymavlink's indexed reader failed ({first!r}), damaged log; "
        "read as a stream instead"
    )


def read_telemetry(path: str | Path) -> TelemetryLog:
    """Read a .tlog or DataFlash .bin into raw series (one clear error if it holds no pose)."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"--telemetry {p}: file not found")
    if p.stat().st_size == 0:
        raise UserError(f"--telemetry {p}: empty file")
    kind = "dataflash" if p.suffix.lower() in (".bin", ".px4log") else "tlog"
    conn, note = _open_log(p, kind)
    from pymavlink import DFReader

    if isinstance(conn, DFReader.DFReader):  # also a DataFlash text .log
        kind = "dataflash"
    out = TelemetryLog(
        p, kind, Series("attitude"), Series("position"), None, None, Counter(), [], None
    )
    if note is not None:
        out.warnings.append(note)
        log.warning("%s", note)
    reader = _read_dataflash if kind == "dataflash" else _read_tlog
    try:
        reader(conn, out)
    finally:
        try:
            conn.close()
        except Exception:
            pass
    if not out.attitude.t:
        raise UserError(
            f"--telemetry {p}: no attitude messages "
            f"({'ATT or AHR2' if kind == 'dataflash' else 'ATTITUDE'}) in the log"
        )
    if not out.position.t:
        raise UserError(
            f"--telemetry {p}: no position messages "
            f"({'POS or AHR2' if kind == 'dataflash' else 'GLOBAL_POSITION_INT'}) in the log"
        )
    span = out.span_s()
    out.end_time_s = span[1] if span else None
    return out


def _stopped_early(out: TelemetryLog, exc: Exception | None, last_offset: int) -> None:
    size = out.path.stat().st_size
    last_t = max(out.attitude.t[-1:] + out.position.t[-1:], default=None)
    where = f"t = {last_t:.2f} s" if last_t is not None else "the start"
    if exc is not None:
        msg = (
            f"telemetry {out.path}: unreadable after byte {last_offset} of {size} ({exc}); "
            f"processed up to {where}"
        )
    elif size - last_offset > UNREAD_TAIL_BYTES:
        msg = (
            f"telemetry {out.path}: no readable pose message after byte {last_offset} of {size} "
            f"(corrupt or truncated); processed up to {where}"
        )
    else:
        return
    out.warnings.append(msg)
    log.warning("%s", msg)


def _position(conn) -> int:
    """Byte offset in the log of the message just read (indexed or streaming reader)."""
    off = getattr(conn, "offset", None)
    if off is None and hasattr(conn, "f"):
        off = conn.f.tell()
    return int(off or 0)


def _read_messages(conn, types: list[str], out: TelemetryLog, handle) -> None:
    """Every message of ``types`` through ``handle(msg, kind)``; a damaged log ends the loop
    (with a warning saying where), a message with bad fields is counted and skipped."""
    last_offset = 0
    exc: Exception | None = None
    while True:
        try:
            msg = conn.recv_match(type=types)
        except Exception as e:
            exc = e
            break
        if msg is None:
            break
        kind = msg.get_type()
        out.counters[f"rx_{kind}"] += 1
        try:
            used = handle(msg, kind)
        except (AttributeError, TypeError, ValueError) as e:
            out.counters["bad_fields"] += 1
            log.debug("bad %s: %s", kind, e)
            continue
        if used:
            last_offset = _position(conn)
    _stopped_early(out, exc, last_offset)


def _read_tlog(conn, out: TelemetryLog) -> None:
    src: list[tuple[int, int]] = []  # the (system, component) the pose messages come from

    def handle(msg, kind: str) -> bool:
        if kind in ("ATTITUDE", "GLOBAL_POSITION_INT"):
            origin = (msg.get_srcSystem(), msg.get_srcComponent())
            src[:] = src or [origin]
            if origin != src[0]:
                out.counters["other_source"] += 1
                return False
        if kind == TLOG_GIMBAL:  # the autopilot's (its system; any component: the gimbal's)
            if src and msg.get_srcSystem() != src[0][0]:
                out.counters["other_source"] += 1
                return False
            out.gimbal.add_message(msg)
            return True
        log_t = getattr(msg, "_timestamp", math.nan)  # the logger's clock
        if kind == "ATTITUDE":
            out.attitude.add(
                msg.time_boot_ms / 1000.0,
                msg.roll,
                msg.pitch,
                msg.yaw,
                msg.rollspeed,
                msg.pitchspeed,
                msg.yawspeed,
                log_t=log_t,
            )
        elif kind == "GLOBAL_POSITION_INT":
            out.position.add(
                msg.time_boot_ms / 1000.0,
                msg.lat * 1e-7,
                msg.lon * 1e-7,
                msg.alt / 1000.0,
                msg.relative_alt / 1000.0,
                msg.vx / 100.0,
                msg.vy / 100.0,
                msg.vz / 100.0,
                log_t=log_t,
            )
        elif kind == "HOME_POSITION" and out.home_source != "HOME_POSITION":
            out.home = Home(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000.0)
            out.home_source = "HOME_POSITION"
        elif kind == "GPS_GLOBAL_ORIGIN" and out.home is None:
            out.home = Home(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000.0)
            out.home_source = "GPS_GLOBAL_ORIGIN"
        else:
            return False
        return True

    _read_messages(conn, [*TLOG_TYPES, TLOG_GIMBAL], out, handle)  # and the gimbal's


def _read_dataflash(conn, out: TelemetryLog) -> None:
    ahr2_att, ahr2_pos = Series("attitude"), Series("position")
    seen: Counter = Counter()

    def handle(msg, kind: str) -> bool:
        t = msg.TimeUS * 1e-6
        if kind == DATAFLASH_GIMBAL:
            out.gimbal.add_mount(msg)
            return True
        if kind in ("ATT", "AHR2"):
            r, p, y = (math.radians(v) for v in (msg.Roll, msg.Pitch, msg.Yaw))
            (out.attitude if kind == "ATT" else ahr2_att).add(t, r, p, y, 0.0, 0.0, 0.0)
        if kind == "POS":
            rel = getattr(msg, "RelHomeAlt", math.nan)
            out.position.add(t, msg.Lat, msg.Lng, msg.Alt, rel, *(math.nan,) * 3)
        elif kind == "AHR2":
            ahr2_pos.add(t, msg.Lat, msg.Lng, msg.Alt, math.nan, *(math.nan,) * 3)
        elif kind == "ORGN" and out.home is None:
            out.home = Home(msg.Lat, msg.Lng, msg.Alt)
            out.home_source = "ORGN"
        seen[kind] += 1
        return True

    _read_messages(conn, DATAFLASH_TYPES, out, handle)
    if not seen["ATT"]:
        out.attitude = ahr2_att
    if not seen["POS"]:
        out.position = ahr2_pos
    out.counters["attitude_from"] = "ATT" if seen["ATT"] else "AHR2"
    out.counters["position_from"] = "POS" if seen["POS"] else "AHR2"


# ----------------------------------------------------------------------------- frame times
@dataclass(frozen=True)
class FrameTimes:
    """Telemetry-clock time of each video frame: from a frames file or a start time + rate."""

    source: str
    times_s: np.ndarray | None  # from a frames file (None: start + i / fps)
    seqs: np.ndarray | None
    start_s: float | None
    fps: float | None
    offset_s: float
    warnings: tuple[str, ...] = ()
    gimbal: np.ndarray | None = None  # (N, 2) pitch, yaw from the heading (rad; NaN: unknown)

    def __len__(self) -> int:
        return len(self.times_s) if self.times_s is not None else 1 << 62

    def time_of(self, i: int) -> float | None:
        """Telemetry time of video frame ``i`` (None: the frames file has no row for it)."""
        if self.times_s is not None:
            return float(self.times_s[i]) + self.offset_s if i < len(self.times_s) else None
        return self.start_s + i / self.fps + self.offset_s

    def seq_of(self, i: int) -> int:
        return int(self.seqs[i]) if self.seqs is not None and i < len(self.seqs) else i

    def gimbal_of(self, i: int) -> tuple[float, float, float] | None:
        """The gimbal's roll, pitch and yaw at frame ``i``'s exposure from the frames file's
        gimbal columns (None: no such columns, no row, or not known for that frame)."""
        if self.gimbal is None or i >= len(self.gimbal) or not np.all(np.isfinite(self.gimbal[i])):
            return None
        return 0.0, float(self.gimbal[i, 0]), float(self.gimbal[i, 1])


def read_frames_csv(path: str | Path, offset_s: float = 0.0) -> FrameTimes:
    """``seq,time_us`` rows (a header line first); bad rows are skipped with a warning. With
    the columns ``gimbal_pitch_rad,gimbal_yaw_rad`` (a gimbal recording) their angles too; an
    unreadable angle is unknown (NaN), its frame is not placed on a gimbal attitude."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"--frames {p}: file not found")
    try:
        lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise UserError(f"--frames {p}: cannot read: {exc.strerror}") from None
    header = [c.strip() for c in lines[0].split(",")] if lines else []
    if header[:2] != ["seq", "time_us"]:
        head = lines[0][:40] if lines else ""
        raise UserError(f"--frames {p}: line 1: expected the header 'seq,time_us', got {head!r}")
    angle_cols = [header.index(c) for c in GIMBAL_COLUMNS if c in header]
    seqs, times, bad, angles = [], [], [], []
    for n, line in enumerate(lines[1:], start=2):
        parts = line.split(",")
        try:
            seq, t_us = int(parts[0]), int(parts[1])
        except (ValueError, IndexError):
            bad.append(n)
            continue
        seqs.append(seq)
        times.append(t_us * 1e-6)
        if len(angle_cols) == len(GIMBAL_COLUMNS):
            angles.append([angle_field(parts, c) for c in angle_cols])
    if not times:
        raise UserError(f"--frames {p}: no frame rows")
    warnings = []
    if bad == [len(lines)]:
        warnings.append(f"frames {p}: last line {bad[0]} is incomplete (truncated file), ignored")
    elif bad:
        warnings.append(
            f"frames {p}: {len(bad)} unreadable row(s) skipped (first at line {bad[0]}); "
            "later frames may be misaligned with the video"
        )
    for w in warnings:
        log.warning("%s", w)
    return FrameTimes(
        f"frames file {p}",
        np.asarray(times, float),
        np.asarray(seqs, int),
        None,
        None,
        float(offset_s),
        tuple(warnings),
        np.asarray(angles, float).reshape(-1, 2) if angles else None,
    )


def start_rate_times(start_s: float, fps: float, offset_s: float = 0.0) -> FrameTimes:
    """Frame ``i`` at ``start_s + i / fps + offset_s``."""
    if not (math.isfinite(start_s)):
        raise UserError(f"--video-start {start_s}: must be a finite time in seconds")
    if not (math.isfinite(fps) and fps > 0):
        raise UserError(f"frame rate {fps}: must be > 0 (give --fps)")
    return FrameTimes(
        f"start {start_s:g} s + {fps:g} fps", None, None, float(start_s), float(fps), offset_s
    )
