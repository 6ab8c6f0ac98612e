"""`companion run`'s in-memory flight records (``companion.live.history``): compact, and read by
the plots and the calibration exactly as the plain dicts were."""

import math

import numpy as np

from companion.live.history import PlanLog, TrackLog
from companion.pipeline.calibration_plot import live_calibration, live_series
from tests.test_live_calibration import PLANNER, plan_row


def frames(n: int = 40) -> list[dict]:
    rng = np.random.default_rng(3)
    return [
        {
            "t": 100.0 + 0.25 * i,
            "uav": rng.normal(0, 100, 2).tolist(),
            "est": rng.normal(0, 100, 2).tolist(),
            "h": None if i == 7 else float(20.0 - 0.1 * i),
            "det": bool(i % 3 == 0),
        }
        for i in range(n)
    ]


def test_the_track_log_gives_back_what_it_took() -> None:
    rows = frames(3000)  # past the first capacity: it grows
    log = TrackLog(capacity=16)
    for r in rows:
        log.append(r)
    assert len(log) == len(rows) and bool(log)
    for got, want in zip(log, rows, strict=True):
        assert got["t"] == want["t"] and got["uav"] == want["uav"] and got["est"] == want["est"]
        assert got["det"] == want["det"]
        assert math.isnan(got["h"]) if want["h"] is None else got["h"] == want["h"]
    assert log[-1] == log[len(rows) - 1]
    assert not TrackLog()


def test_older_plans_are_cut_and_the_calibration_is_the_same() -> None:
    track = frames()
    plans = [
        plan_row(100.0, [36.0, 37.0, 38.0]),
        plan_row(101.2, [30.0, 31.0, 40.0], best=2),
        {"kind": "plan", "time_s": 102.0, "sequence": [0.1]},  # no prediction
        plan_row(104.0, [20.0, 21.0, 22.0], best=0),
        plan_row(106.0, [10.0, 11.0, 12.0]),
    ]
    plans[-1]["planned_path_ne"] = [[0.0, 0.0], [10.0, 5.0]]
    plans[1]["evaluated"] = {"horizon_steps_skipped": 1, "deadline_hit": True}
    log, tlog = PlanLog(), TrackLog()
    for p in plans:
        log.append(dict(p))
    for r in track:
        tlog.append(r)
    assert log[-1] == plans[-1]  # the newest whole: the track plot's planned path
    assert all("p_detect" not in p and "kind" not in p for p in log[:-1])
    want = live_series(track, plans, PLANNER["dt_s"], PLANNER["horizon_steps"])
    got = live_series(list(tlog), log, PLANNER["dt_s"], PLANNER["horizon_steps"])
    for field in ("time_s", "predicted", "bound", "sampled", "realised"):
        assert np.array_equal(getattr(got, field), getattr(want, field), equal_nan=True)
    assert live_calibration(tlog, log, PLANNER) == live_calibration(track, plans, PLANNER)
