"""Autopilot reboots in a recorded log: one continuous replay clock across boot-clock restarts.

An autopilot that reboots in flight starts its ``time_boot_ms`` again from about zero; the log
(and a frames file stamped on the autopilot's clock, as `flightsim run --record` writes) then
holds stamps that go back. A restart is told from a glitch by the pose history's ``JumpRule``
(a stamp more than 2 s behind the last one, confirmed by 3 samples in a row continuing from it)
seen in *both* pose streams at the same place of their clocks (before and after within 2 s of
each other): a glitch in one stream is left to ``clean_series``, which drops it and reports it.

Each boot is an epoch; the replay clock is the first boot's clock, and epoch k > 0 is shifted to
start after the end of epoch k - 1 by the time the logger saw pass between the two (the tlog's
own timestamps), at least ``2 max_gap_s`` so that no pose is ever interpolated across a reboot;
a log without a logger clock (DataFlash) takes that least gap. Frame times map the same way:
their epoch is counted by the backward jumps of the frames file (frame epoch j is telemetry
epoch j); frames without any (``--video-start``) are on the replay clock already.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.link.pose_history import JumpRule

FRAME_RESTART_S = 1.0  # a frames-file stamp this far behind the one before starts a new epoch


def restart_points(
    t: np.ndarray, jump_s: float = 2.0, confirm: int = 3
) -> list[tuple[int, float, float]]:
    """Where a series' clock restarts under the ``JumpRule``: (index of the first sample of the
    new epoch, the stamp before, the stamp after)."""
    rule = JumpRule(jump_s, confirm)
    out: list[tuple[int, float, float]] = []
    for i, ti in enumerate(np.asarray(t, float)):
        if not math.isfinite(ti):
            continue
        before = rule.last
        verdict, taken = rule.offer(float(ti), i)
        if verdict == "restart":
            first_t, first_i = taken[0]
            out.append((int(first_i), float(before), float(first_t)))
    return out


def paired_reboots(
    att: list[tuple[int, float, float]], pos: list[tuple[int, float, float]], jump_s: float = 2.0
) -> list[tuple[int, int, float, float]]:
    """Restarts seen in both streams at the same place of their clocks: (attitude index,
    position index, stamp before, stamp after)."""
    out, used = [], set()
    for ia, before_a, after_a in att:
        for k, (ip, before_p, after_p) in enumerate(pos):
            if k in used:
                continue
            if abs(before_a - before_p) <= jump_s and abs(after_a - after_p) <= jump_s:
                used.add(k)
                out.append((ia, ip, max(before_a, before_p), min(after_a, after_p)))
                break
    return out


def epochs_of(n: int, starts: list[int]) -> np.ndarray:
    """Epoch number of each of ``n`` samples given the first index of every later epoch."""
    epoch = np.zeros(n, int)
    for s in sorted(starts):
        epoch[s:] += 1
    return epoch


@dataclass
class BootMap:
    """The epochs of a log and the shift of each onto the replay clock."""

    offsets_s: list[float] = field(default_factory=lambda: [0.0])
    reboots: list[dict] = field(default_factory=list)  # one per reboot, for the summary
    frame_epochs: np.ndarray | None = None  # epoch of each frames-file row (None: all 0)
    frame_restarts: int = 0
    span_s: tuple[float, float] | None = None  # what the telemetry covers on the replay clock

    @property
    def count(self) -> int:
        return len(self.offsets_s) - 1

    def line_time(self, epoch: int, t: float) -> float:
        return t + self.offsets_s[min(epoch, len(self.offsets_s) - 1)]

    def frame_time(self, i: int, t: float) -> float:
        """Replay-clock time of video frame ``i`` stamped ``t`` (telemetry clock of its boot)."""
        if self.frame_epochs is None or i >= len(self.frame_epochs):
            return t
        return self.line_time(int(self.frame_epochs[i]), t)

    def frame_epoch(self, i: int) -> int:
        if self.frame_epochs is None or i >= len(self.frame_epochs):
            return 0
        return min(int(self.frame_epochs[i]), self.count)


def boot_offsets(
    epochs: list[tuple[np.ndarray, np.ndarray, np.ndarray]], n_epochs: int, max_gap_s: float
) -> tuple[list[float], list[str]]:
    """The shift of each epoch onto the replay clock from the streams' (boot stamps, logger
    stamps, epoch) arrays, and how each was found."""
    offsets, how = [0.0], []
    least = 2.0 * max_gap_s
    for k in range(1, n_epochs):
        prev_end, prev_log, first, first_log = -math.inf, math.nan, math.inf, math.nan
        for t, log_t, ep in epochs:
            before, after = ep == k - 1, ep == k
            if before.any():
                j = int(np.flatnonzero(before)[np.argmax(t[before])])
                if t[j] + offsets[k - 1] > prev_end:
                    prev_end, prev_log = t[j] + offsets[k - 1], log_t[j]
            if after.any():
                j = int(np.flatnonzero(after)[np.argmin(t[after])])
                if t[j] < first:
                    first, first_log = t[j], log_t[j]
        gap = first_log - prev_log
        if math.isfinite(gap) and gap >= least:
            how.append(f"{gap:.2f} s by the logger's clock")
        elif math.isfinite(gap):  # a quick restart: still no pose interpolated across it
            how.append(f"the least gap {least:.2f} s (the logger's clock saw {gap:.2f} s)")
            gap = least
        else:
            gap = least
            how.append(f"the least gap {least:.2f} s (no logger clock)")
        offsets.append(prev_end + gap - first)
    return offsets, how


def frame_epochs(times_s: np.ndarray) -> np.ndarray:
    """Epoch of each frames-file row: one more after every stamp ``FRAME_RESTART_S`` behind the
    one before (the frame clock restarted with the autopilot's)."""
    t = np.asarray(times_s, float)
    back = np.zeros(len(t), int)
    if len(t) > 1:
        back[1:] = (np.diff(t) < -FRAME_RESTART_S).astype(int)
    return np.cumsum(back)
