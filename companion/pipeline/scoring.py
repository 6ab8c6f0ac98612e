"""Score a tracking run's estimates against the simulator's truth (truth.jsonl).

Used by `make demo` and `companion replay --truth`. Acquisition is the first frame whose update
used a detection; the error of every processed frame after it is the distance from the estimate
mean to the target truth at the frame's time; the footprint fraction is the share of truth
samples after acquisition in which the target lay inside the camera footprint at the true pose.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from camera.geometry import CameraModel, Pose
from camera.gimbal import GimbalAttitude


def read_jsonl(path: str | Path) -> list[dict]:
    """Every complete line of a JSONL file (a truncated last line is ignored)."""
    rows = []
    with Path(path).open() as fh:
        for line in fh:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def score_run(steps: list[dict], truth: list[dict], camera: CameraModel) -> dict:
    t_truth = np.array([r["time_s"] for r in truth])
    target = np.array([r["target"]["position_ne"] for r in truth], float)
    frames = [s for s in steps if s.get("kind") == "frame"]
    used = [i for i, s in enumerate(frames) if s.get("used") is not None]
    out: dict = {
        "frames_scored": len(frames),
        "acquired": bool(used),
        "acquisition_time_s": frames[used[0]]["time_s"] if used else None,
    }
    if not frames or len(t_truth) == 0:
        return out | {
            "rms_position_error_m_after_acquisition": None,
            "fraction_time_target_in_footprint": None,
        }

    def truth_at(t: float) -> np.ndarray:
        j = int(np.clip(np.searchsorted(t_truth, t), 1, len(t_truth) - 1))
        a = (t - t_truth[j - 1]) / max(t_truth[j] - t_truth[j - 1], 1e-9)
        return target[j - 1] + np.clip(a, 0.0, 1.0) * (target[j] - target[j - 1])

    err_all = np.array(
        [
            np.linalg.norm(np.asarray(s["estimate"]["mean_ne"]) - truth_at(s["time_s"]))
            for s in frames
        ]
    )
    out["rms_position_error_m_all"] = float(np.sqrt(np.mean(err_all**2)))
    if not used:
        return out | {
            "rms_position_error_m_after_acquisition": None,
            "fraction_time_target_in_footprint": None,
        }
    after = err_all[used[0] :]
    out["rms_position_error_m_after_acquisition"] = float(np.sqrt(np.mean(after**2)))
    out["median_position_error_m_after_acquisition"] = float(np.median(after))
    t_acq = out["acquisition_time_s"]
    inside = []
    for r in truth:
        if r["time_s"] < t_acq:
            continue
        a, g = r["aircraft"], r.get("gimbal")
        pose = Pose(np.asarray(a["position_ned"], float), a["roll"], a["pitch"], a["yaw"])
        if camera.gimbal is not None and g is not None:  # the simulator's gimbal at that time
            pose = pose.with_gimbal(GimbalAttitude(g["pitch"], g["yaw"]))
        inside.append(
            bool(camera.in_footprint(pose, np.asarray(r["target"]["position_ne"])[None])[0])
        )
    out["fraction_time_target_in_footprint"] = float(np.mean(inside)) if inside else None
    return out
