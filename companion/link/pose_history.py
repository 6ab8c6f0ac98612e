"""Aircraft pose history from telemetry, interpolated at any timestamp on the autopilot clock.

ATTITUDE and GLOBAL_POSITION_INT arrive as separate streams at their own times; each is kept in a
bounded ring and interpolated on its own, so a frame stamped between samples gets the pose at its
own time (docs/architecture.md: "every frame is processed with the pose interpolated at the frame's
own timestamp"). A query outside the covered span or across a gap larger than ``max_gap_s`` returns
None: a stale pose is never used.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from camera.geometry import Pose

MAX_RATE_RAD_S = 50.0  # body rates beyond this (2900 deg/s) are no aircraft's


class JumpRule:
    """The rule for stamps that jump, shared by the live history and the replay's reboot check.

    A stamp more than ``jump_s`` ahead of the last one taken, or more than ``jump_s`` behind it,
    is held, not taken: one forged or corrupt packet stamped far in the future would otherwise
    make every later real sample look out of order, and the pose would be lost for good. The
    jump is taken only when ``confirm`` samples in a row continue from it (each at most
    ``jump_s`` after the one before); a confirmed jump backwards is a clock restart (an
    autopilot reboot). A stamp up to ``jump_s`` behind the last one (or equal to it) is out of
    order and dropped.
    """

    def __init__(self, jump_s: float = 2.0, confirm: int = 3) -> None:
        self.jump_s = float(jump_s)
        self.confirm = int(confirm)
        self.last: float | None = None
        self._pending: list[tuple[float, object]] = []

    def reset(self) -> None:
        self.last = None
        self._pending.clear()

    def offer(self, t: float, item: object) -> tuple[str, list[tuple[float, object]]]:
        """Judge one stamp: (verdict, the (stamp, item) pairs taken now, in order). Verdicts:
        ``append`` (taken), ``out_of_order`` and ``held`` (not taken, yet), ``jump`` and
        ``restart`` (a confirmed jump: the held samples and this one are taken)."""
        last = self.last
        if last is None or last < t <= last + self.jump_s:
            self._pending.clear()
            self.last = t
            return "append", [(t, item)]
        if last - self.jump_s <= t <= last:
            return "out_of_order", []
        pending = self._pending
        if pending and pending[-1][0] < t <= pending[-1][0] + self.jump_s:
            pending.append((t, item))
        else:
            self._pending = pending = [(t, item)]
        if len(pending) < self.confirm:
            return "held", []
        verdict = "restart" if pending[0][0] < last else "jump"
        taken = list(pending)
        pending.clear()
        self.last = taken[-1][0]
        return verdict, taken


class _Ring:
    """Bounded time series of fixed-width float rows, appended in time order under the
    ``JumpRule``; a confirmed jump backwards (a clock restart) clears the history."""

    def __init__(self, width: int, capacity: int, jump_s: float = 2.0, confirm: int = 3) -> None:
        self.t = np.full(capacity, np.nan)
        self.v = np.full((capacity, width), np.nan)
        self.capacity = capacity
        self.rule = JumpRule(jump_s, confirm)
        self.count = 0  # total appended
        self.out_of_order = 0
        self.held = 0  # stamps that jumped and were not (yet) confirmed
        self.jumps = 0  # confirmed forward jumps
        self.restarts = 0  # confirmed backward jumps: the history was cleared

    def _push(self, t: float, row: np.ndarray) -> None:
        i = self.count % self.capacity
        self.t[i] = t
        self.v[i] = row
        self.count += 1

    def append(self, t: float, row: np.ndarray) -> bool:
        """Append a sample; False when it is out of order or held as a jump."""
        verdict, taken = self.rule.offer(t, row)
        if verdict == "out_of_order":
            self.out_of_order += 1
        elif verdict == "held":
            self.held += 1
        elif verdict == "restart":
            self.restarts += 1
            self.count = 0
        elif verdict == "jump":
            self.jumps += 1
        for tp, rp in taken:
            self._push(tp, rp)
        return bool(taken)

    def ordered(self) -> tuple[np.ndarray, np.ndarray]:
        n = min(self.count, self.capacity)
        if self.count <= self.capacity:
            return self.t[:n], self.v[:n]
        start = self.count % self.capacity
        idx = (np.arange(n) + start) % self.capacity
        return self.t[idx], self.v[idx]

    def interp(
        self, t: float, max_gap_s: float, wrap_cols: tuple[int, ...] = ()
    ) -> np.ndarray | None:
        ts, vs = self.ordered()
        if len(ts) == 0 or t < ts[0] or t > ts[-1] + max_gap_s:
            return None
        j = int(np.searchsorted(ts, t, side="right"))
        if j >= len(ts):  # after the last sample, within max_gap_s: hold the last
            return vs[-1].copy()
        if j == 0:
            return vs[0].copy()
        t0, t1 = ts[j - 1], ts[j]
        if t1 - t0 > max_gap_s:
            return None
        a = (t - t0) / (t1 - t0)
        d = vs[j] - vs[j - 1]
        for c in wrap_cols:
            d[c] = (d[c] + np.pi) % (2 * np.pi) - np.pi
        return vs[j - 1] + a * d


@dataclass(frozen=True)
class PoseSample:
    """A pose at a time with the velocity (NED m/s) and whether each part was interpolated."""

    time_s: float
    pose: Pose
    velocity_ned: np.ndarray


class PoseHistory:
    """Thread-safe attitude and position history on the autopilot's boot clock (seconds)."""

    def __init__(self, capacity: int = 4096, max_gap_s: float = 0.5) -> None:
        self._att = _Ring(6, capacity)  # roll, pitch, yaw, p, q, r
        self._pos = _Ring(6, capacity)  # n, e, d, vn, ve, vd
        self._gimbal = _Ring(3, capacity)  # roll, pitch (from the horizon), yaw (from heading)
        self.max_gap_s = float(max_gap_s)
        self._lock = threading.Lock()
        self.rejected = 0

    def add_attitude(
        self,
        t: float,
        roll: float,
        pitch: float,
        yaw: float,
        rates: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> bool:
        row = np.array([roll, pitch, yaw, *rates], float)
        finite = np.isfinite(t) and np.all(np.isfinite(row))
        if (  # an angle or rate no attitude has (forged or corrupt): never an interpolant
            not finite
            or abs(roll) > np.pi
            or abs(pitch) > np.pi / 2
            or abs(yaw) > 2 * np.pi
            or np.any(np.abs(row[3:]) > MAX_RATE_RAD_S)
        ):
            self.rejected += 1
            return False
        with self._lock:
            return self._att.append(float(t), row)

    def add_position(self, t: float, ned: np.ndarray, vel_ned: np.ndarray) -> bool:
        row = np.concatenate([np.asarray(ned, float), np.asarray(vel_ned, float)])
        if not (np.isfinite(t) and np.all(np.isfinite(row))):
            self.rejected += 1
            return False
        with self._lock:
            return self._pos.append(float(t), row)

    def add_gimbal(self, t: float, roll: float, pitch: float, yaw_vehicle: float) -> bool:
        """A gimbal attitude in the vehicle frame (``companion.link.gimbal``) at time ``t``."""
        row = np.array([roll, pitch, yaw_vehicle], float)
        if not (np.isfinite(t) and np.all(np.isfinite(row)) and np.all(np.abs(row) <= np.pi)):
            self.rejected += 1
            return False
        with self._lock:
            return self._gimbal.append(float(t), row)

    def yaw_at(self, t: float) -> float | None:
        """The aircraft's yaw at ``t`` (s, autopilot clock), from the attitude alone."""
        with self._lock:
            att = self._att.interp(t, self.max_gap_s, wrap_cols=(0, 2))
        return None if att is None else float((att[2] + np.pi) % (2 * np.pi) - np.pi)

    def gimbal_at(self, t: float) -> tuple[float, float, float] | None:
        """The gimbal's roll, pitch and vehicle-frame yaw at ``t`` (s, autopilot clock),
        interpolated as the aircraft's attitude is; None when no report covers ``t``."""
        with self._lock:
            g = self._gimbal.interp(t, self.max_gap_s, wrap_cols=(0, 2))
        if g is None:
            return None
        return float(g[0]), float(g[1]), float((g[2] + np.pi) % (2 * np.pi) - np.pi)

    @property
    def clock_restarts(self) -> int:
        """Confirmed backward jumps of the stamps (autopilot reboots), both streams."""
        return self._att.restarts + self._pos.restarts

    def latest_time(self) -> float | None:
        with self._lock:
            ts, _ = self._att.ordered()
            tp, _ = self._pos.ordered()
        if len(ts) == 0 or len(tp) == 0:
            return None
        return float(min(ts[-1], tp[-1]))

    def sample(self, t: float) -> PoseSample | None:
        """The pose at time ``t`` (s, autopilot clock), or None when not covered by telemetry."""
        with self._lock:
            att = self._att.interp(t, self.max_gap_s, wrap_cols=(0, 2))
            pos = self._pos.interp(t, self.max_gap_s)
            if pos is not None:
                # position between samples: extrapolate the held last sample with its velocity
                tp, vp = self._pos.ordered()
                if t > tp[-1]:
                    pos = vp[-1].copy()
                    pos[:3] += vp[-1, 3:] * (t - tp[-1])
        if att is None or pos is None:
            return None
        yaw = (att[2] + np.pi) % (2 * np.pi) - np.pi
        pose = Pose(
            position_ned=pos[:3].copy(), roll=float(att[0]), pitch=float(att[1]), yaw=float(yaw)
        )
        return PoseSample(float(t), pose, pos[3:].copy())
