"""Warm restart of `companion run`: the filter checkpointed into ``--out``, resumed by ``--resume``.

A companion that crashes or is restarted mid-flight would start again from the prior and search
again for a target it had found. Every ``--checkpoint-s`` seconds of autopilot time (and at a
clean exit) the main loop captures what the tracker needs to go on, and a writer thread stores it
atomically as ``OUT/checkpoint.npz`` (written to ``checkpoint.npz.tmp``, fsync'd, renamed over the
old one, the directory fsync'd: a reader sees the previous checkpoint or the new one, never half).
``companion run --resume DIR`` reads it before connecting, puts the particles back, and at the
first telemetry predicts them over the gap in autopilot time (in steps of at most
``MAX_GAP_STEP_S``), so the first frame after the restart is tracked from where the target went,
not searched for. The resumed companion is advisory unless ``--engage`` is given again.

Format (version ``FORMAT_VERSION``): a zip of stored (uncompressed) members, readable with
``numpy.load`` and ``unzip``: ``header.json`` (format name and version, per-table digests of the
config the tracker was built from, seed, the filter's autopilot time, the clock at the
checkpoint, the random generators' states, the engagement state and history, the tracker's
counters, the motion model, versions) and ``positions.npy`` ``(N, 2)`` / ``log_weights.npy``
``(N,)`` as float64 ``.npy`` (exact, no pickle: ``allow_pickle=False``). The zip's CRC-32 of every
member tells a torn or corrupted file; the format name tells a foreign one; the config digests tell
one written with another config (the differing tables are named). Each is refused with one line.

The clock map is rebuilt, not restored: the autopilot's ``time_boot_ms`` goes on across the
restart, and the first telemetry arrival (then TIMESYNC) maps it again before any frame can be
processed (a frame needs a pose, a pose needs telemetry). What the checkpoint keeps of the clock
is what the gap needs: the filter's time on the autopilot clock, and the companion's monotonic and
wall clocks with the machine's boot id, used when the autopilot's clock is found behind the
checkpoint (it rebooted meanwhile) to take the gap from the local clock instead.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import json
import logging
import math
import os
import threading
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.pipeline.config import CompanionConfig
from companion.pipeline.tracker_loop import FrameTracker
from companion.tracking.particles import ParticleSet
from infotrack.config import UserError
from infotrack.runlog import versions

log = logging.getLogger(__name__)

FORMAT = "infotrack-companion-checkpoint"
FORMAT_VERSION = 1
FILENAME = "checkpoint.npz"
MAX_GAP_STEP_S = 1.0  # the gap is predicted in steps no longer than this (the road model's bends)
MAX_GAP_STEPS = 120  # ... and in no more steps than this (a gap of hours must not stall the loop)
RNG_NAMES = ("filter", "snapshot")  # the generators kept: the filter's, the plan snapshot's
WARN_EVERY_S = 30.0  # a failing checkpoint write is warned about at most this often
# what the tracker is built from: the tables whose change makes a checkpoint another config's
CONFIG_TABLES = ("home", "camera", "world", "render", "classifier", "prior", "tracker", "planner")


def config_digests(cfg: CompanionConfig) -> dict[str, str]:
    """A sha256 per table the tracker is built from (``world``: roads and capture distance only,
    ``render``: the target's appearance only: the simulator's truth is not the companion's)."""
    raw = cfg.raw
    out = {}
    for name in CONFIG_TABLES:
        table = raw.get(name)
        if name == "world" and isinstance(table, dict):
            table = {k: v for k, v in table.items() if k in ("roads", "capture_m")}
        if name == "render" and isinstance(table, dict):
            table = {k: v for k, v in table.items() if k == "target"}
        text = json.dumps(table, sort_keys=True, default=str, separators=(",", ":"))
        out[name] = hashlib.sha256(text.encode()).hexdigest()[:16]
    return out


@functools.cache
def run_versions() -> dict[str, str]:
    """``versions()`` once per process: it reads package metadata (about 15 ms), and a capture
    runs on the main loop."""
    return versions()


def machine_boot_id() -> str | None:
    """The kernel's boot id: the monotonic clock of two processes compares only within one boot."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None


@dataclass(frozen=True)
class Checkpoint:
    """One checkpoint in memory: the JSON header and the particle arrays (copies)."""

    header: dict[str, Any]
    positions: np.ndarray
    log_weights: np.ndarray

    @property
    def filter_time_s(self) -> float:
        return float(self.header["filter_time_s"])


def capture(
    tracker: FrameTracker,
    cfg: CompanionConfig,
    seed: int,
    rngs: dict[str, np.random.Generator],
    engagement: dict[str, Any],
    clock_offset_s: float | None,
) -> Checkpoint | None:
    """What the tracker needs to go on, copied now (None before the first processed frame)."""
    if tracker.time_s is None:
        return None
    pf = tracker.pf
    motion = pf.motion
    header = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "config": str(cfg.path) if cfg.path else None,
        "config_digests": config_digests(cfg),
        "seed": int(seed),
        "particles": int(pf.particles.n),
        "filter_time_s": float(tracker.time_s),
        "clock": {
            "offset_s": clock_offset_s,  # autopilot boot time - our monotonic time
            "monotonic_s": time.monotonic(),
            "wall_s": time.time(),
            "boot_id": machine_boot_id(),
        },
        "rng": {k: g.bit_generator.state for k, g in rngs.items()},
        "engagement": engagement,
        "tracker": {
            "counters": dict(tracker.counters),
            "first_detection_s": tracker.first_detection_s,
            "resample_count": int(pf.resample_count),
            "recoveries": dict(pf.recoveries),
        },
        "motion": {
            "kind": type(motion).__name__,
            "v_nom_mps": getattr(motion, "v_nom_mps", None),
            "var_per_s": getattr(motion, "var_per_s", None),
        },
        "versions": run_versions(),
    }
    return Checkpoint(
        header,
        np.array(pf.particles.positions, dtype=np.float64),
        np.array(pf.particles.log_weights, dtype=np.float64),
    )


def encode(ckpt: Checkpoint) -> bytes:
    """The checkpoint file's bytes: a zip of header.json and the two .npy arrays."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        z.writestr("header.json", json.dumps(ckpt.header, indent=1, allow_nan=False))
        for name, arr in (("positions", ckpt.positions), ("log_weights", ckpt.log_weights)):
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            z.writestr(f"{name}.npy", member.getvalue())
    return buf.getvalue()


def write_atomic(path: Path, data: bytes) -> None:
    """``data`` into ``path`` so a reader sees the old file or the new one, never a torn one:
    a temporary beside it, fsync, rename over, fsync of the directory. Raises OSError."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


# ------------------------------------------------------------------------------------ reading
def checkpoint_path(resume: str | Path) -> Path:
    """``--resume`` names a run directory (its checkpoint.npz) or the file itself."""
    p = Path(resume)
    return p / FILENAME if p.is_dir() else p


def read_checkpoint(path: Path, cfg: CompanionConfig, seed: int) -> Checkpoint:
    """The checkpoint at ``path``, checked against this run's config and seed; a missing, torn,
    foreign or mismatched one is a UserError of one line naming the file and what is wrong."""
    if not path.is_file():
        raise UserError(f"--resume {path}: no checkpoint there (a run's --out holds {FILENAME})")
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
            if bad is not None:
                raise UserError(f"{path}: torn or corrupt checkpoint (CRC mismatch in {bad})")
            names = set(z.namelist())
            if "header.json" not in names:
                raise UserError(f"{path}: not a companion checkpoint (no header.json)")
            header = json.loads(z.read("header.json"))
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                got = header.get("format") if isinstance(header, dict) else None
                raise UserError(f"{path}: not a companion checkpoint (format {got!r})")
            if header.get("version") != FORMAT_VERSION:
                raise UserError(
                    f"{path}: checkpoint format version {header.get('version')!r}, this "
                    f"companion reads version {FORMAT_VERSION}"
                )
            arrays = {}
            for name in ("positions", "log_weights"):
                with z.open(f"{name}.npy") as fh:
                    arrays[name] = np.lib.format.read_array(fh, allow_pickle=False)
    except UserError:
        raise
    except zipfile.BadZipFile as exc:
        raise UserError(f"{path}: torn or corrupt checkpoint (not a whole zip: {exc})") from None
    except KeyError as exc:
        raise UserError(f"{path}: torn or corrupt checkpoint (missing {exc})") from None
    except (ValueError, TypeError, EOFError, zipfile.LargeZipFile) as exc:
        raise UserError(f"{path}: torn or corrupt checkpoint ({one_line(exc)})") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror or exc}") from None
    ckpt = Checkpoint(header, arrays["positions"], arrays["log_weights"])
    check_against(path, ckpt, cfg, seed)
    return ckpt


def check_against(path: Path, ckpt: Checkpoint, cfg: CompanionConfig, seed: int) -> None:
    """Refuse a checkpoint of another config or seed, or whose contents do not hold together."""
    h = ckpt.header
    theirs = h.get("config_digests")
    if not isinstance(theirs, dict):
        raise UserError(f"{path}: torn or corrupt checkpoint (no config digests)")
    ours = config_digests(cfg)
    differ = [f"[{k}]" for k in CONFIG_TABLES if theirs.get(k) != ours[k]]
    if differ:
        raise UserError(
            f"{path}: written with another config ({', '.join(differ)} differ from "
            f"{cfg.path or 'the defaults'}; checkpoint of {h.get('config')})"
        )
    if h.get("seed") != seed:
        raise UserError(
            f"{path}: written by a run with --seed {h.get('seed')}, this one has --seed {seed}"
        )
    pos, lw = ckpt.positions, ckpt.log_weights
    n = cfg.tracker["particles"]
    shapes_ok = pos.shape == (n, 2) and lw.shape == (n,) and h.get("particles") == n
    if not shapes_ok or pos.dtype != np.float64 or lw.dtype != np.float64:
        raise UserError(
            f"{path}: torn or corrupt checkpoint (particles {pos.shape} {pos.dtype}, "
            f"weights {lw.shape} {lw.dtype}; [tracker] particles = {n})"
        )
    if not np.all(np.isfinite(pos)) or np.any(np.isnan(lw) | (lw == np.inf)):
        raise UserError(f"{path}: torn or corrupt checkpoint (non-finite particles or weights)")
    if not np.any(np.isfinite(lw)):
        raise UserError(f"{path}: torn or corrupt checkpoint (every weight is zero)")
    clock = h.get("clock")
    for key, value in [("filter_time_s", h.get("filter_time_s"))] + [
        (f"clock.{k}", clock.get(k) if isinstance(clock, dict) else None)
        for k in ("monotonic_s", "wall_s")
    ]:
        if not isinstance(value, int | float) or not math.isfinite(value):
            raise UserError(f"{path}: torn or corrupt checkpoint ({key} {value!r})")
    states = h.get("rng")
    for name in RNG_NAMES:
        try:  # on a throwaway generator: a bad state is refused here, before anything is opened
            np.random.default_rng().bit_generator.state = (states or {})[name]
        except (TypeError, ValueError, KeyError, AttributeError) as exc:
            raise UserError(
                f"{path}: torn or corrupt checkpoint (generator {name!r}: {one_line(exc)})"
            ) from None


def one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


# ------------------------------------------------------------------------------------ resuming
class Resume:
    """A loaded checkpoint applied to a fresh run: the particles and generators at once
    (``restore``), the gap in autopilot time at the first telemetry (``catch_up``)."""

    def __init__(self, path: Path, ckpt: Checkpoint) -> None:
        self.path = path
        self.ckpt = ckpt
        self.done = False
        self.gap_s: float | None = None
        self.gap_clock: str | None = None  # "autopilot", or the local clock after a reboot
        self.catch_up_steps = 0

    def restore(self, tracker: FrameTracker, rngs: dict[str, np.random.Generator]) -> None:
        """Particles and random generators back as they were (before the link is opened)."""
        tracker.pf.reseed(ParticleSet(self.ckpt.positions.copy(), self.ckpt.log_weights.copy()))
        tracker.time_s = self.ckpt.filter_time_s
        for name, g in rngs.items():
            g.bit_generator.state = self.ckpt.header["rng"][name]  # checked when read

    def catch_up(self, tracker: FrameTracker, until_s: float) -> None:
        """Predict the restored filter from its time to ``until_s`` (autopilot clock) in steps of
        at most ``MAX_GAP_STEP_S`` (longer ones past ``MAX_GAP_STEPS`` of them). When the
        autopilot's clock is behind the checkpoint (it rebooted during the gap) the gap is the
        local clock's, and the filter takes the new time base."""
        t0 = self.ckpt.filter_time_s
        gap, self.gap_clock = until_s - t0, "autopilot"
        if gap < 0.0:
            clock = self.ckpt.header["clock"]
            if clock.get("boot_id") is not None and clock.get("boot_id") == machine_boot_id():
                gap, self.gap_clock = time.monotonic() - clock["monotonic_s"], "monotonic"
            else:
                gap, self.gap_clock = time.time() - clock["wall_s"], "wall"
            gap = max(gap, 0.0)
            log.warning(
                "autopilot clock %.1f s is behind the checkpoint's %.1f s (rebooted?): "
                "predicting over the %s clock's gap of %.1f s",
                until_s,
                t0,
                self.gap_clock,
                gap,
            )
        left, longest = gap, max(MAX_GAP_STEP_S, gap / MAX_GAP_STEPS)
        while left > 1e-9:
            step = min(longest, left)
            tracker.pf.predict(step)
            left -= step
            self.catch_up_steps += 1
        tracker.time_s = until_s
        self.gap_s, self.done = float(gap), True
        log.info(
            "resumed from %s: filter at %.2f s predicted over %.2f s to %.2f s (%s clock)",
            self.path,
            t0,
            gap,
            until_s,
            self.gap_clock,
        )

    def record(self) -> dict[str, Any]:
        """The summary's ``resumed_from`` block."""
        h = self.ckpt.header
        return {
            "checkpoint": str(self.path),
            "filter_time_s": self.ckpt.filter_time_s,
            "gap_s": self.gap_s,
            "gap_clock": self.gap_clock,
            "gap_predict_steps": self.catch_up_steps,
            "engagement_at_checkpoint": h.get("engagement"),
            "tracker_at_checkpoint": h.get("tracker"),
            "written_by": h.get("versions", {}).get("infotrack"),
        }


def open_resume(resume: str | Path, cfg: CompanionConfig, seed: int) -> Resume:
    path = checkpoint_path(resume)
    return Resume(path, read_checkpoint(path, cfg, seed))


# ------------------------------------------------------------------------------------ writing
class CheckpointWriter:
    """Writes the newest offered checkpoint on its own thread (the frame path never waits for a
    disk); a failed write is counted and warned about once per ``WARN_EVERY_S``, tracking goes
    on. ``period_s`` 0 writes nothing."""

    def __init__(self, out: Path, period_s: float) -> None:
        self.path = out / FILENAME
        self.period_s = float(period_s)
        self.written = 0
        self.errors = 0
        self.last_error: str | None = None
        self.last_time_s: float | None = None  # filter time of the newest checkpoint on disk
        self._next_due = -math.inf
        self._slot: Checkpoint | None = None
        self._cond = threading.Condition()
        self._closed = False
        self._warned_at = -math.inf
        self._thread: threading.Thread | None = None
        if self.period_s > 0:
            self._thread = threading.Thread(target=self._run, name="checkpoint", daemon=True)
            self._thread.start()

    def due(self, t_ap: float) -> bool:
        """True once per ``period_s`` of autopilot time."""
        if self.period_s <= 0 or t_ap < self._next_due:
            return False
        nxt = self._next_due + self.period_s
        self._next_due = nxt if nxt > t_ap else t_ap + self.period_s
        return True

    def offer(self, ckpt: Checkpoint | None) -> None:
        if ckpt is None or self._thread is None:
            return
        with self._cond:
            self._slot = ckpt  # newest wins: an older one not yet written is superseded
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._slot is None and not self._closed:
                    self._cond.wait()
                ckpt, self._slot = self._slot, None
                if ckpt is None:
                    return
            self._write(ckpt)

    def _write(self, ckpt: Checkpoint) -> None:
        try:
            write_atomic(self.path, encode(ckpt))
        except (OSError, ValueError) as exc:
            self.errors += 1
            self.last_error = str(getattr(exc, "strerror", None) or exc)
            now = time.monotonic()
            if now - self._warned_at >= WARN_EVERY_S:
                self._warned_at = now
                log.warning(
                    "%s: cannot write the checkpoint (%s); tracking goes on (%d failed so far)",
                    self.path,
                    self.last_error,
                    self.errors,
                )
            return
        self.written += 1
        self.last_time_s = ckpt.filter_time_s

    def close(self, final: Checkpoint | None = None) -> None:
        """Write ``final`` (the state at a clean exit) after any pending one, then stop."""
        if self._thread is None:
            return
        self.offer(final)
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout=10.0)
        self._thread = None

    def summary(self) -> dict[str, Any]:
        return {
            "path": str(self.path) if self.period_s > 0 else None,
            "period_s": self.period_s,
            "written": self.written,
            "write_errors": self.errors,
            "last_error": self.last_error,
            "last_filter_time_s": self.last_time_s,
        }


# ------------------------------------------------------------------------------ companion run
def add_checkpoint_arguments(p) -> None:
    """``--resume DIR`` and ``--checkpoint-s S`` of `companion run`."""
    p.add_argument(
        "--resume",
        metavar="DIR",
        help=f"go on from the {FILENAME} of an earlier run's --out (advisory unless --engage)",
    )
    p.add_argument(
        "--checkpoint-s",
        type=float,
        default=2.0,
        metavar="S",
        help=f"write {FILENAME} into --out every S seconds of autopilot time (0: never)",
    )


class LiveCheckpoints:
    """`companion run`'s checkpoints: the resume (checked when the run is made, before anything
    is opened), the catch-up at the first telemetry, a checkpoint when due and one at exit."""

    def __init__(self, args, cfg: CompanionConfig) -> None:
        period = float(args.checkpoint_s)
        if not (math.isfinite(period) and period >= 0.0):
            raise UserError(f"--checkpoint-s {args.checkpoint_s}: must be >= 0")
        self.cfg = cfg
        self.period_s = period
        self.resume: Resume | None = None
        if args.resume is not None:
            path = checkpoint_path(args.resume)
            if Path(args.out).resolve() == path.parent.resolve():
                raise UserError(
                    f"--out {args.out}: is the --resume directory (a resumed run writes a "
                    "directory of its own)"
                )
            self.resume = Resume(path, read_checkpoint(path, cfg, int(args.seed)))
        self.writer: CheckpointWriter | None = None

    @staticmethod
    def _rngs(run) -> dict[str, np.random.Generator]:
        return {"filter": run.tracker.pf.rng, "snapshot": run.snap_rng}

    def _attach(self, run) -> None:
        """At the first loop pass (no frame or plan yet): the checkpoint restored into the
        run's tracker, the writer started."""
        if self.resume is not None:
            self.resume.restore(run.tracker, self._rngs(run))
        self.writer = CheckpointWriter(run.out, self.period_s)

    def _capture(self, run) -> Checkpoint | None:
        eng = run.engagement
        # a copy: the commander thread appends to the history while the writer encodes it
        record = {"state": eng.state, "history": list(eng.history)} if eng is not None else None
        return capture(
            run.tracker, self.cfg, run.seed, self._rngs(run), record, run.link.timesync.offset_s
        )

    def step(self, run, latest: float | None, pending: list) -> None:
        """Each main-loop pass: the gap predicted once telemetry gives the autopilot's time (to
        just before the oldest waiting frame), then a checkpoint when one is due."""
        if self.writer is None:
            self._attach(run)
        if latest is None:
            return
        if self.resume is not None and not self.resume.done:
            first = min([latest, *(fr.time_s for fr, _ in pending)])
            self.resume.catch_up(run.tracker, first - 1e-3)
        if self.writer.due(latest):
            self.writer.offer(self._capture(run))

    def close(self, run) -> None:
        """The state at exit as the last checkpoint, then the writer stopped."""
        if self.writer is not None:
            self.writer.close(self._capture(run) if self.period_s > 0 else None)

    def summary(self) -> dict[str, Any]:
        return {
            "resumed_from": self.resume.record() if self.resume is not None else None,
            "checkpoints": self.writer.summary() if self.writer is not None else None,
        }
