"""Scenario files: bundled ones load with the paper's parameters; mistakes give one clear line."""

import math
import tomllib
from pathlib import Path

import pytest

from flightsim import scenario as sc_mod
from flightsim.autopilot import LOITER
from flightsim.cli import main as flightsim_main
from flightsim.scenario import SCENARIOS_DIR, load_scenario
from infotrack.config import ConfigError

BUNDLED = ["paper-sim2", "paper-sim3", "paper-sim4", "demo"]


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_scenarios_load(name):
    sc = load_scenario(name)
    assert sc.path == SCENARIOS_DIR / f"{name}.toml"
    assert sc.initial_mode == LOITER
    assert sc.rates.jsbsim_hz == 120.0 and sc.rates.autopilot_hz == 50.0
    assert sc.rates.camera_hz == 10.0


def test_paper_sim2_has_table_2_values():
    sc = load_scenario("paper-sim2")
    assert sc.initial.altitude_m == 150.0 and sc.initial.airspeed_mps == 20.0
    assert math.degrees(sc.camera.hfov_rad) == pytest.approx(24.0)
    assert sc.sensor.p_miss == 0.1
    assert math.degrees(sc.sensor.bearing_sigma_rad) == pytest.approx(2.5)
    assert sc.target.motion == "road" and sc.target.v_nom_mps == 15.0
    assert sc.target.dt_s == 1.0 and sc.rates.control_dt_s == 1.0
    assert len(sc.roads) == 1
    sim3 = load_scenario("paper-sim3")
    assert sim3.target.motion == "random_walk" and sim3.target.dt_s == 0.5
    assert sim3.rates.ticks_per_step == 25


def test_companion_sections_pass_through(tmp_path):
    text = (SCENARIOS_DIR / "paper-sim2.toml").read_text()
    text += "\n[planner]\nhorizon_steps = 6\nanything = 'goes'\n[prior]\nkind = 'uniform'\n"
    p = tmp_path / "s.toml"
    p.write_text(text)
    sc = load_scenario(p)
    assert sc.raw["planner"] == {"horizon_steps": 6, "anything": "goes"}
    assert sc.raw["prior"] == {"kind": "uniform"}


BASE = (SCENARIOS_DIR / "paper-sim2.toml").read_text()


def variant(tmp_path: Path, old: str, new: str) -> Path:
    assert old in BASE
    p = tmp_path / "bad.toml"
    p.write_text(BASE.replace(old, new, 1))
    return p


@pytest.mark.parametrize(
    "old, new, fragment",
    [
        ("[wind]\n", "[wind]\ngust_mps = 3.0\n", "unknown key 'wind.gust_mps'"),
        ("altitude_m = 150.0", "altitude_m = -3.0", "key 'initial.altitude_m': must be >= 5.0"),
        ('mode = "LOITER"', 'mode = "ACRO"', "key 'initial.mode': must be one of"),
        ("p_miss = 0.1", "p_miss = 1.5", "key 'sensor.p_miss': must be <= 1.0"),
        ("control_dt_s = 1.0", "control_dt_s = 0.33", "key 'rates.control_dt_s'"),
        ('model = "infotrack_uav"', 'model = "c172"', "key 'aircraft.model': no aircraft 'c172'"),
        ('motion = "road"', 'motion = "scripted"', "key 'world.target.script_m': required"),
        ("start_ne_m = [-150.0, -120.0]", "start_ne_m = [1.0]", "key 'world.target.start_ne_m'"),
        ("hfov_deg = 24.0", "hfov_deg = 'wide'", "key 'camera.hfov_deg': expected a number"),
        ("lat_deg = 37.4125", "lat_deg = 95.0", "key 'home.lat_deg': must be <= 89.0"),
        ("duration_s = 120.0", "duration_s = 120.0\nextra = 1", "unknown key 'extra'"),
        ('direction = "both"', 'direction = "sideways"', "key 'world.roads[0].direction'"),
        ("[render]\nseed = 2", "[render]\nseed = -2", "key 'render.seed'"),
        ("[render]\nseed = 2", "[classifier]\nbogus = 1\n[render]\nseed = 2", "'classifier.bogus'"),
    ],
)
def test_scenario_errors_name_file_and_key(tmp_path, old, new, fragment):
    p = variant(tmp_path, old, new)
    with pytest.raises(ConfigError) as err:
        load_scenario(p)
    msg = str(err.value)
    assert msg.startswith(f"{p}: ")
    assert fragment in msg
    assert "\n" not in msg


def test_missing_home_and_missing_file_and_syntax(tmp_path):
    p = tmp_path / "nohome.toml"
    p.write_text("seed = 1\n")
    with pytest.raises(ConfigError, match=r"nohome.toml: missing required table '\[home\]'"):
        load_scenario(p)
    with pytest.raises(ConfigError, match="file not found"):
        load_scenario(tmp_path / "absent.toml")
    q = tmp_path / "syntax.toml"
    q.write_text("[home\n")
    with pytest.raises(ConfigError, match="TOML syntax error"):
        load_scenario(q)


def test_check_cli_reports_one_line_and_exit_2(tmp_path, capsys):
    assert flightsim_main(["check", "paper-sim2"]) == 0
    assert capsys.readouterr().out.startswith("ok: ")
    p = variant(tmp_path, "p_miss = 0.1", "p_miss = 1.5")
    assert flightsim_main(["check", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "sensor.p_miss" in err and "Traceback" not in err


def test_every_scenario_key_is_documented():
    readme = (SCENARIOS_DIR.parent / "README.md").read_text()
    tables = {
        "top level": sc_mod.TOP_FIELDS,
        "[home]": sc_mod.HOME_FIELDS,
        "[rates]": sc_mod.RATES_FIELDS,
        "[aircraft]": sc_mod.AIRCRAFT_FIELDS,
        "[initial]": sc_mod.INITIAL_FIELDS,
        "[autopilot]": sc_mod.AUTOPILOT_FIELDS,
        "[wind]": sc_mod.WIND_FIELDS,
        "[sensor]": sc_mod.SENSOR_FIELDS,
        "[world]": sc_mod.WORLD_FIELDS,
        "[world.target]": sc_mod.TARGET_FIELDS,
    }
    for title, fields in tables.items():
        start = readme.index(f"## `{title}`" if title != "top level" else "## Top level")
        end = readme.find("\n## ", start + 1)
        section = readme[start : end if end > 0 else None]
        for f in fields:
            assert f"| `{f.name}` |" in section, (title, f.name)
    for name in BUNDLED:
        tomllib.loads((SCENARIOS_DIR / f"{name}.toml").read_text())
