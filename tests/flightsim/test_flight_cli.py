"""`flightsim fly`: trajectory JSONL, plot and summary; user errors exit 2 with one line."""

import json

import pytest

from flightsim.cli import main


def test_fly_writes_trajectory_plot_and_summary(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["fly", "paper-sim3", "--duration", "8", "--pattern", "timeout", "--out", str(out)])
    assert rc == 0
    assert "flew 8.0 s" in capsys.readouterr().out
    lines = (out / "trajectory.jsonl").read_text().splitlines()
    assert len(lines) == 80  # 10 records per second
    recs = [json.loads(x) for x in lines]
    assert recs[-1]["state"]["time_s"] == pytest.approx(8.0)
    assert recs[0]["mode"] == 15 and recs[0]["roll_target"] == pytest.approx(0.349, abs=1e-3)
    assert {"position_ned", "roll", "airspeed_mps"} <= set(recs[0]["state"])
    assert "position_ne" in recs[0]["truth"]
    assert (out / "trajectory.png").stat().st_size > 1000
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 3 and not summary["stalled"] and not summary["crashed"]
    assert summary["altitude_band_m"] < 3.0


def test_fly_kinematic_with_model_camera(tmp_path):
    out = tmp_path / "k"
    args = ["fly", "demo", "--duration", "4", "--pattern", "steps", "--vehicle", "kinematic"]
    assert main([*args, "--camera", "model", "--no-plot", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["vehicle"] == "kinematic" and summary["frames"] == 40
    assert not (out / "trajectory.png").exists()


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["fly", "paper-sim2", "--pattern", "zigzag"], "invalid choice"),
        (["fly", "paper-sim2", "--duration", "-1"], "--duration"),
        (["fly", "nonexistent-scenario"], "file not found"),
    ],
)
def test_fly_user_errors(tmp_path, capsys, argv, fragment):
    with pytest.raises(SystemExit) if "--pattern" in argv else _noop():
        rc = main([*argv, "--out", str(tmp_path / "x")])
        assert rc == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1 and "Traceback" not in err


class _noop:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False
