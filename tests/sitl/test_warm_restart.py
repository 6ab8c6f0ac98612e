"""Warm restart end to end: `flightsim run` and `companion run --engage` as real processes, the
companion killed by PID with SIGKILL after it found the car, restarted with ``--resume``: the
track comes back from the checkpoint (no new search), advisory, over the gap in autopilot time.

The flight is ``benchmarks/warm_restart.py``'s on the demo scenario (which measures the figures):
killed 60 s of sim time after the first detection and resumed advisory, as the issue asks, and
killed after 10 s and resumed with ``--engage`` again.
"""

from __future__ import annotations

import importlib.util
import json

import pytest

from tests.sitl.conftest import ROOT

_PATH = ROOT / "benchmarks" / "warm_restart.py"
_spec = importlib.util.spec_from_file_location("warm_restart_bench", _PATH)
warm_restart = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(warm_restart)


@pytest.mark.slow
@pytest.mark.e2e
@pytest.mark.parametrize(
    ("engage_again", "after_acquisition_s"),
    [(False, 60.0), (True, 10.0)],
    ids=["advisory-after-60s", "engage-again-after-10s"],
)
def test_killed_companion_resumes_the_track_without_a_search(
    tmp_path, engage_again, after_acquisition_s
):
    r = warm_restart.kill_and_resume(
        tmp_path,
        after_acquisition_s=after_acquisition_s,
        restart_delay_s=1.0,
        resumed_duration_s=10.0,
        seed=7,
        speedup=1.0,
        engage_again=engage_again,
        acquisition_timeout_s=150.0,
    )
    info = json.dumps(r, indent=1)
    # the checkpoint on disk at the kill was a recent one, written while the track was held
    assert r["checkpoint_filter_time_s"] is not None, info
    assert r["acquisition_s"] < r["checkpoint_filter_time_s"] <= r["killed_at_s"], info
    assert r["engagement_at_checkpoint"] == "engaged", info
    # the filter was predicted over the whole gap, on the autopilot's clock (it went on)
    assert r["gap_clock"] == "autopilot", info
    assert r["gap_s"] >= r["restarted_at_s"] - r["checkpoint_filter_time_s"], info
    # the target is in the estimate from the first frame after the restart: no new search
    assert r["error_at_first_resumed_frame_m"] <= 15.0, info
    assert r["max_error_first_3s_after_first_frame_m"] <= 15.0, info
    assert not r["search_happened"], info
    # ... where a start from the prior would have been far off
    assert r["fresh_start_error_m"] > 50.0, info
    summary = json.loads((tmp_path / "resumed" / "summary.json").read_text())
    assert summary["checkpoints"]["written"] >= 1
    assert summary["resumed_from"]["checkpoint"] == str(tmp_path / "first" / "checkpoint.npz")
    states = [s for _, s in r["resumed_engagement_history"]]
    assert r["resumed_frames"] > 0, info  # frames go on updating the restored filter
    if engage_again:  # --engage given again: it commands again
        assert "engaged" in states and r["resumed_setpoints"] > 0, info
    else:  # without it: advisory, nothing that moves the aircraft
        assert states == [] and r["resumed_mode_requests"] == 0, info
        assert r["resumed_setpoints"] == 0, info
