"""What `companion run` keeps in memory of its whole flight, for the plots and the summary.

The track plot, the calibration block and the mean entropy read every frame and plan of the
flight, so these records grow with it; steps.jsonl has them in full. Kept as Python dicts (a
frame's about 0.6 kB, a plan's several kB with its per-candidate costs and planned path) they
grew the companion by 28 MB per hour of flight (benchmarks/soak.py --live). ``TrackLog`` keeps a
frame as one row of a float64 array (56 bytes); ``PlanLog`` keeps the newest plan whole and cuts
the older ones to what the calibration reads (``calibration_fields``).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterator

import numpy as np

TRACK_COLUMNS = 7  # t, uav north, uav east, estimate north, estimate east, entropy, detection


class TrackLog:
    """The per-frame track: takes and gives back ``{"t", "uav", "est", "h", "det"}`` records."""

    def __init__(self, capacity: int = 1024) -> None:
        self._rows = np.empty((capacity, TRACK_COLUMNS))
        self._n = 0

    def append(self, rec: dict) -> None:
        if self._n == len(self._rows):
            self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
        h = rec["h"]
        self._rows[self._n] = (
            rec["t"],
            *rec["uav"],
            *rec["est"],
            math.nan if h is None else h,
            float(bool(rec["det"])),
        )
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i: int) -> dict:
        if not -self._n <= i < self._n:
            raise IndexError(i)
        r = self._rows[i % self._n]
        return {
            "t": float(r[0]),
            "uav": [float(r[1]), float(r[2])],
            "est": [float(r[3]), float(r[4])],
            "h": float(r[5]),
            "det": bool(r[6]),
        }

    def __iter__(self) -> Iterator[dict]:
        return (self[i] for i in range(self._n))


def calibration_fields(rec: dict) -> dict:
    """A plan record cut to what ``pipeline.calibration_plot.live_series`` reads: its time, the
    chosen candidate's predicted mean, bound and sampled costs, and whether the horizon was cut
    (the chosen candidate becomes index 0: the series is the same)."""
    out: dict = {"time_s": rec["time_s"]}
    best = rec.get("best")
    if rec.get("cost_mean") is not None and best is not None:
        out.update(best=0, cost_mean=[rec["cost_mean"][best]], cost_bound=[rec["cost_bound"][best]])
    if rec.get("best_costs"):
        out["best_costs"] = array("d", rec["best_costs"])
    skipped = rec.get("evaluated", {}).get("horizon_steps_skipped")
    if skipped:
        out["evaluated"] = {"horizon_steps_skipped": skipped}
    return out


class PlanLog(list):
    """The flight's plan records: the newest whole (the track plot draws its planned path), the
    older ones cut by ``calibration_fields``."""

    def append(self, rec: dict) -> None:
        if self:
            self[-1] = calibration_fields(self[-1])
        super().append(rec)
