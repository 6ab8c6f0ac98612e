"""Shared base modules in camera/: config validation, geodesy, road network."""

import numpy as np
import pytest

from infotrack.config import ConfigError, Field, load_toml, read_table, subcommand_cli
from infotrack.geodesy import Home, geodetic_to_ned, ned_to_geodetic
from infotrack.roads import roads_from_config

FIELDS = (
    Field("altitude_m", float, 150.0, lo=0.0, lo_open=True),
    Field("mode", str, "a", choices=("a", "b")),
    Field("count", int),
)


def test_read_table_defaults_and_promotion():
    out = read_table({"count": 3, "altitude_m": 100}, FIELDS, "uav")
    assert out == {"altitude_m": 100.0, "mode": "a", "count": 3}
    assert isinstance(out["altitude_m"], float)


@pytest.mark.parametrize(
    "table, fragment",
    [
        ({"count": 1, "bogus": 2}, "unknown key 'uav.bogus'"),
        ({}, "missing required key 'uav.count'"),
        ({"count": 1.5}, "key 'uav.count': expected an integer"),
        ({"count": True}, "key 'uav.count': expected an integer"),
        ({"count": 1, "altitude_m": 0.0}, "key 'uav.altitude_m': must be > 0.0"),
        ({"count": 1, "altitude_m": float("nan")}, "must be finite"),
        ({"count": 1, "mode": "c"}, "key 'uav.mode': must be one of 'a', 'b'"),
    ],
)
def test_read_table_errors_name_the_key(table, fragment):
    with pytest.raises(ConfigError, match=None) as exc:
        read_table(table, FIELDS, "uav")
    assert fragment in str(exc.value)
    assert "\n" not in str(exc.value)


def test_load_toml_errors(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = [1,\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: TOML syntax error"):
        load_toml(bad)


def test_cli_bad_flag_is_one_line_exit_2(capsys):
    main = subcommand_cli("prog", "d", ())
    with pytest.raises(SystemExit) as exc:
        main(["--nope"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: prog:")


def test_geodesy_round_trip_and_scale():
    home = Home(47.397742, 8.545594, 488.0)
    ned = np.array([[1000.0, -500.0, -150.0], [0.0, 0.0, 0.0], [-2000.0, 3000.0, 10.0]])
    lat, lon, alt = ned_to_geodetic(ned, home)
    back = geodetic_to_ned(lat, lon, alt, home)
    np.testing.assert_allclose(back, ned, atol=1e-6)
    # one arc-minute of latitude is about 1852 m
    n = geodetic_to_ned(home.lat_deg + 1 / 60, home.lon_deg, home.alt_m, home)
    assert abs(n[0] - 1852) < 5 and abs(n[1]) < 1e-6
    assert abs(alt[0] - (home.alt_m + 150.0)) < 1e-6


def test_roads_nearest_and_advance_follow_the_polyline():
    net = roads_from_config([{"points_m": [[0, 0], [100, 0], [100, 100]], "closed": True}])
    dist, foot, _, tangent = net.nearest(np.array([[50.0, 3.0], [101.0, 50.0]]))
    np.testing.assert_allclose(dist, [3.0, 1.0])
    np.testing.assert_allclose(foot, [[50, 0], [100, 50]])
    np.testing.assert_allclose(tangent, [[1, 0], [0, 1]])
    pts, on = net.advance(np.array([[50.0, 3.0], [500.0, 500.0]]), 60.0, 1.0)
    np.testing.assert_allclose(pts[0], [100.0, 10.0])
    assert on.tolist() == [True, False]
    np.testing.assert_allclose(pts[1], [500.0, 500.0])
    # backwards past the start wraps around the closed loop onto the diagonal closing segment
    pts, _ = net.advance(np.array([[50.0, 0.0]]), 60.0, -1.0)
    np.testing.assert_allclose(pts[0], [10 / np.sqrt(2), 10 / np.sqrt(2)], atol=1e-9)


def test_open_road_clamps_at_its_end():
    net = roads_from_config([{"points_m": [[0, 0], [100, 0]]}])
    pts, _ = net.advance(np.array([[90.0, 0.0]]), 50.0, 1.0)
    np.testing.assert_allclose(pts[0], [100.0, 0.0])


@pytest.mark.parametrize(
    "road, fragment",
    [
        ({"points_m": [[0, 0]]}, "world.roads[0].points_m"),
        ({"points_m": [[0, 0], [0, 0]]}, "repeated consecutive vertex"),
        ({"points_m": "x"}, "expected an array"),
        ({"points_m": [[0, 0], [1, 1]], "direction": "up"}, "world.roads[0].direction"),
    ],
)
def test_bad_roads(road, fragment):
    with pytest.raises(ConfigError) as exc:
        roads_from_config([road])
    assert fragment in str(exc.value)
