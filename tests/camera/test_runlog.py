"""The shared run-output helpers: JSON with NaN as null, the benchmarks' write-and-print tail."""

import json
import math

from infotrack.runlog import report_json, write_json


def test_write_json_turns_non_finite_into_null(tmp_path):
    write_json(tmp_path / "a.json", {"x": math.nan, "y": [1.0, math.inf], "z": 2})
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": None, "y": [1.0, None], "z": 2}


def test_report_json_writes_all_and_prints_the_chosen_keys(tmp_path, capsys):
    path = tmp_path / "deep" / "dir" / "r.json"
    report_json({"a": 1, "b": math.nan, "c": "x"}, path, ("a", "b"))
    assert json.loads(path.read_text()) == {"a": 1, "b": None, "c": "x"}
    assert json.loads(capsys.readouterr().out) == {"a": 1, "b": None}
    report_json({"only": 3})  # no path: printed only
    assert json.loads(capsys.readouterr().out) == {"only": 3}
