"""`python -m camera example`: writes the frame, the footprint map and a summary; user errors
are one line with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import pytest

from camera.__main__ import main


def test_example_writes_frame_map_and_summary(tmp_path) -> None:
    out = tmp_path / "ex"
    assert main(["example", "none", "--out", str(out), "--roll-deg", "-15"]) == 0
    frame = cv2.imread(str(out / "frame.png"))
    assert frame.shape == (480, 640, 3)
    assert cv2.imread(str(out / "footprint_map.png")) is not None
    summary = json.loads((out / "example.json").read_text())
    assert summary["target_in_footprint"] and len(summary["footprint_ne_m"]) == 4
    (det,) = summary["detections"]
    assert abs(det["centroid_px"][0] - summary["target_px"][0]) < 0.5
    assert abs(det["bearing_deg"][1] - summary["true_bearing_deg"][1]) < 0.05


def test_example_reads_a_scenario_file(tmp_path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text(
        "[camera]\nhfov_deg = 40.0\n[render]\nseed = 3\n"
        "[render.target]\ncolour_bgr = [0, 90, 255]\n"
        "[[world.roads]]\npoints_m = [[0.0, -100.0], [0.0, 100.0]]\nwidth_m = 8.0\n"
    )
    assert main(["example", str(scenario), "--out", str(tmp_path / "o"), "--roll-deg", "0"]) == 0
    summary = json.loads((tmp_path / "o" / "example.json").read_text())
    assert len(summary["detections"]) == 1


@pytest.mark.parametrize(
    "args, message",
    [
        (["example", "missing.toml", "--out", "X"], "missing.toml: file not found"),
        (["example", "none", "--out", "X", "--altitude-m", "0"], "--altitude-m"),
        (["example", "none"], "--out"),
    ],
)
def test_example_user_errors(tmp_path, args, message) -> None:
    args = [str(tmp_path / a) if a == "X" else a for a in args]
    proc = subprocess.run(
        [sys.executable, "-m", "camera", *args], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_example_bad_key_names_file_and_key(tmp_path) -> None:
    scenario = tmp_path / "bad.toml"
    scenario.write_text("[camera]\nhfov = 30\n")
    proc = subprocess.run(
        [sys.executable, "-m", "camera", "example", str(scenario), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert f"{scenario}: unknown key 'camera.hfov'" in proc.stderr
