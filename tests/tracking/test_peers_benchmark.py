"""benchmarks/peers.py on a small run: both filters track the Kalman filter of the same data and
the JSON says what matches and what differs (Stone Soup is the optional `peers` extra)."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _peers():
    if importlib.util.find_spec("stonesoup") is None:
        pytest.skip("Stone Soup is not installed (the optional extra: pip install -e '.[peers]')")
    spec = importlib.util.spec_from_file_location(
        "peers_benchmark", ROOT / "benchmarks" / "peers.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules["peers_benchmark"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_both_filters_follow_the_kalman_filter_of_the_same_data(tmp_path):
    peers = _peers()
    out = tmp_path / "peers.json"
    assert peers.main(["--sizes", "400", "--steps", "40", "--rounds", "1", "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    row = got["per_n"]["400"]
    for name in ("infotrack", "stonesoup"):
        # the Kalman filter's own posterior sd is about 1.2 m here: a filter of the same model
        # is far closer to its mean than that, a broken one is not
        assert 0.0 < row[f"{name}_rms_vs_kalman_m"] < 0.5
        assert row[f"{name}_ms_p50"] > 0.0
    assert row["speed_ratio"] == pytest.approx(
        row["stonesoup_ms_p50"] / row["infotrack_ms_p50"], rel=0.01
    )
    assert got["matches"] and got["differs"]
    assert got["versions"]["stonesoup"] == "1.9.1"
    assert set(got["targets"]) == {"rms_within_20_percent"}  # 500 / 50000 were not run
