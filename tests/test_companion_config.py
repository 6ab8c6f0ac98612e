"""The companion's scenario sections: defaults, one-line errors naming the key, documentation."""

from pathlib import Path

import pytest

from companion.pipeline.config import (
    COMPANION_FIELDS,
    PLANNER_FIELDS,
    PRIOR_FIELDS,
    SPEED_FIELDS,
    TRACKER_FIELDS,
    companion_config,
    load_companion_config,
)
from infotrack.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_every_companion_key_is_documented():
    doc = (ROOT / "configs" / "README.md").read_text()
    for section, fields in (
        ("prior", PRIOR_FIELDS),
        ("tracker", TRACKER_FIELDS),
        ("planner", PLANNER_FIELDS),
        ("speed", SPEED_FIELDS),
        ("companion", COMPANION_FIELDS),
    ):
        part = doc.split(f"### `[{section}]`", 1)
        assert len(part) == 2, section
        table = part[1].split("###", 1)[0]
        for f in fields:
            assert f"`{f.name}`" in table, f"{section}.{f.name}"


def test_bundled_scenarios_load():
    for path in sorted((ROOT / "configs" / "scenarios").glob("*.toml")):
        cfg = load_companion_config(path)
        assert cfg.camera.width > 0


def test_a_bundled_name_loads_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = load_companion_config("demo")
    assert cfg.path == ROOT / "configs" / "scenarios" / "demo.toml"
    with pytest.raises(ConfigError, match="no-such-scenario"):
        load_companion_config("no-such-scenario")


@pytest.mark.parametrize(
    "raw, fragment",
    [
        ({"tracker": {"particles": 5}}, "key 'tracker.particles': must be >= 10"),
        ({"speed": {"cruise_mps": 30.0}}, "key 'speed.cruise_mps': must lie in [min_mps, max_mps]"),
        ({"speed": {"control": "yes"}}, "key 'speed.control'"),
        ({"speed": {"gain_per_s": -0.1}}, "key 'speed.gain_per_s'"),
        ({"tracker": {"estimator": "magic"}}, "key 'tracker.estimator'"),
        (
            {"tracker": {"detection_tail_prob": 0.02, "detection_tail_range_m": 250.0}},
            "key 'tracker.detection_tail_prob': needs a detection range",
        ),
        (
            {
                "tracker": {
                    "detection_full_range_m": 160.0,
                    "detection_zero_range_m": 205.0,
                    "detection_tail_prob": 0.02,
                    "detection_tail_range_m": 200.0,
                }
            },
            "key 'tracker.detection_tail_range_m': must be > detection_zero_range_m (205)",
        ),
        ({"tracker": {"motoin": "road"}}, "unknown key 'tracker.motoin'"),
        ({"prior": {"size_m": [300.0, -1.0]}}, "key 'prior.size_m'"),
        ({"prior": {"centre_ne_m": [1.0]}}, "key 'prior.centre_ne_m'"),
        ({"prior": {"on_roads": True}}, "key 'prior.on_roads': the scenario has no"),
        (
            {
                "prior": {"on_roads": True, "centre_ne_m": [5000.0, 0.0]},
                "world": {"roads": [{"points_m": [[0, 0], [0, 400]]}]},
            },
            "key 'prior.on_roads': the prior box holds too little road",
        ),
        ({"planner": {"controller": "pid"}}, "key 'planner.controller'"),
        ({"planner": {"n_samples": 1}}, "key 'planner.n_samples'"),
        ({"planner": {"estimator": "kde"}}, "key 'planner.estimator'"),
        ({"planner": {"tie_break": "nearest"}}, "key 'planner.tie_break'"),
        ({"planner": {"frames_per_step": -1}}, "key 'planner.frames_per_step'"),
        ({"planner": {"predictive_runs": -2}}, "key 'planner.predictive_runs'"),
        ({"companion": {"telemetry_hz": 5.0}}, "key 'companion.telemetry_hz'"),
        ({"home": {"lat_deg": 95.0, "lon_deg": 0.0, "alt_m": 0.0}}, "key 'home.lat_deg'"),
        ({"world": {"roads": [{"points_m": [[0, 0]]}]}}, "world.roads[0].points_m"),
        ({"camera": {"hfov_deg": 500.0}}, "camera.hfov_deg"),
        (
            {"tracker": {"detection_full_range_m": 300.0, "detection_zero_range_m": 200.0}},
            "key 'tracker.detection_zero_range_m': must be > detection_full_range_m",
        ),
    ],
)
def test_bad_companion_values_name_the_key(raw, fragment):
    with pytest.raises(ConfigError) as exc:
        companion_config(raw)
    assert fragment in str(exc.value) and "\n" not in str(exc.value)


def test_file_name_prefixes_the_error(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[tracker]\nparticles = 1\n")
    with pytest.raises(ConfigError, match=r"bad.toml: key 'tracker.particles'"):
        load_companion_config(p)


@pytest.mark.parametrize(
    ("raw", "looks"),
    [
        ({}, 10),  # the camera's default 10 Hz x the 1 s step: the frames the filter will get
        ({"camera": {"rate_hz": 5.0}, "planner": {"dt_s": 0.5}}, 2),  # 2.5 rounds to 2
        ({"camera": {"rate_hz": 1.0}, "planner": {"dt_s": 0.5}}, 1),  # at least one look
        ({"planner": {"frames_per_step": 3}}, 3),  # said outright
    ],
)
def test_planner_looks_per_step_follow_the_camera(raw, looks):
    assert companion_config(raw).frames_per_step == looks
