"""Scenario files (TOML in ``configs/scenarios/``): validated into one ``Scenario`` object.

Every key is declared as a ``infotrack.config.Field`` row and documented in ``configs/README.md``;
unknown keys, missing required keys, wrong types and out-of-range values raise ``ConfigError``
with one line naming the file and the dotted key. Sections the companion owns (``prior``,
``tracker``, ``planner``, ``companion``) are passed through untouched in ``raw`` for it to
validate; ``[camera]`` is read by ``camera.geometry.CameraModel``, ``[render]`` by
``camera.render`` and ``[classifier]`` by ``camera.classify`` (validated here with their fields).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from camera.geometry import CameraModel
from flightsim.autopilot import SUPPORTED_MODES, AutopilotParams, mode_number
from flightsim.vehicle import InitialState, KinematicParams, Wind
from infotrack.bundled import SCENARIOS_DIR, resolve_bundled
from infotrack.config import ConfigError, Field, in_file, load_toml, read_table
from infotrack.geodesy import Home
from infotrack.roads import RoadNetwork, roads_from_config

COMPANION_SECTIONS = ("prior", "tracker", "planner", "speed", "companion")

TOP_FIELDS = (
    Field("name", str, "", doc="free-text scenario name"),
    Field("description", str, "", doc="free text"),
    Field("seed", int, 0, lo=0, hi=2**63 - 1, doc="master seed of every random stream"),
    Field("duration_s", float, 120.0, lo=0.0, hi=86400.0, lo_open=True, doc="run length"),
)
HOME_FIELDS = (
    Field("lat_deg", float, lo=-89.0, hi=89.0, doc="home latitude (WGS-84)"),
    Field("lon_deg", float, lo=-180.0, hi=180.0, doc="home longitude"),
    Field("alt_m", float, 0.0, lo=-400.0, hi=8000.0, doc="home (ground) altitude above MSL"),
)
RATES_FIELDS = (
    Field("jsbsim_hz", float, 120.0, lo=20.0, hi=2000.0, doc="JSBSim integration rate"),
    Field("autopilot_hz", float, 50.0, lo=5.0, hi=500.0, doc="autopilot loop rate"),
    Field("control_dt_s", float, 1.0, lo=0.0, hi=60.0, lo_open=True, doc="lockstep step"),
)
AIRCRAFT_FIELDS = (
    Field("model", str, "infotrack_uav", doc="directory in configs/aircraft/"),
    Field("vehicle", str, "jsbsim", choices=("jsbsim", "kinematic"), doc="default backend"),
    Field(
        "kinematic_roll_rate_max_dps", float, 86.0, lo=5.0, hi=720.0, doc="kinematic p per aileron"
    ),
    Field("kinematic_roll_tau_s", float, 0.07, lo=0.005, hi=2.0, doc="kinematic roll lag"),
)
INITIAL_FIELDS = (
    Field("north_m", float, 0.0, doc="start position north of home"),
    Field("east_m", float, 0.0, doc="start position east of home"),
    Field("altitude_m", float, 150.0, lo=5.0, hi=5000.0, doc="start height above ground"),
    Field("heading_deg", float, 0.0, lo=-360.0, hi=360.0, doc="start heading"),
    Field("airspeed_mps", float, 20.0, lo=8.0, hi=60.0, doc="start true airspeed"),
    Field(
        "mode",
        str,
        "LOITER",
        choices=tuple(n for n in ("CIRCLE", "STABILIZE", "FBWA", "RTL", "LOITER", "GUIDED")),
        doc="start mode (airborne)",
    ),
)
AUTOPILOT_FIELDS = (
    Field("cruise_airspeed_mps", float, 20.0, lo=8.0, hi=60.0, doc="airspeed hold target"),
    Field("airspeed_min_mps", float, 14.0, lo=8.0, hi=60.0, doc="lowest DO_CHANGE_SPEED airspeed"),
    Field("airspeed_max_mps", float, 25.0, lo=8.0, hi=60.0, doc="highest DO_CHANGE_SPEED airspeed"),
    Field("roll_limit_deg", float, 45.0, lo=5.0, hi=80.0, doc="bank limit"),
    Field("roll_rate_limit_dps", float, 120.0, lo=5.0, hi=720.0, doc="roll target slew limit"),
    Field("pitch_limit_deg", float, 20.0, lo=2.0, hi=45.0, doc="pitch limit (up and down)"),
    Field("climb_rate_max_mps", float, 3.0, lo=0.1, hi=20.0, doc="altitude-hold climb limit"),
    Field("loiter_radius_m", float, 100.0, lo=10.0, hi=5000.0, doc="LOITER/CIRCLE/RTL radius"),
    Field("loiter_direction", str, "cw", choices=("cw", "ccw"), doc="orbit direction"),
    Field("guided_timeout_s", float, 3.0, lo=0.1, hi=60.0, doc="GUIDED target lifetime"),
    Field("rtl_altitude_m", float, None, lo=5.0, hi=5000.0, doc="RTL altitude (default initial)"),
)
WIND_FIELDS = (
    Field("north_mps", float, 0.0, lo=-40.0, hi=40.0, doc="air velocity toward north"),
    Field("east_mps", float, 0.0, lo=-40.0, hi=40.0, doc="air velocity toward east"),
    Field("down_mps", float, 0.0, lo=-10.0, hi=10.0, doc="air velocity downward"),
    Field(
        "turbulence",
        str,
        "none",
        choices=("none", "light", "moderate", "severe"),
        doc="MIL-F-8785C turbulence in JSBSim",
    ),
)
SENSOR_FIELDS = (
    Field("p_miss", float, 0.1, lo=0.0, hi=1.0, doc="P_miss of eq. (18) for camera='model'"),
    Field("bearing_sigma_deg", float, 2.5, lo=0.0, hi=45.0, doc="bearing noise std (model)"),
)
WORLD_FIELDS = (
    Field("capture_m", float, 10.0, lo=0.1, hi=1000.0, doc="on-road distance (eq. 16)"),
)
TARGET_FIELDS = (
    Field("start_ne_m", list, [0.0, 0.0], doc="target start [north_m, east_m]"),
    Field(
        "motion",
        str,
        "road",
        choices=("road", "random_walk", "scripted", "static"),
        doc="truth motion model",
    ),
    Field("v_nom_mps", float, 15.0, lo=0.0, hi=60.0, doc="nominal speed along a road"),
    Field("random_var_m2_per_s", float, 5.0, lo=0.0, hi=1.0e4, doc="random-walk variance rate q"),
    Field("dt_s", float, None, lo=0.01, hi=60.0, doc="truth step (default rates.control_dt_s)"),
    Field("script_m", list, None, doc="[[time_s, north_m, east_m], ...] for motion='scripted'"),
)


@dataclass(frozen=True)
class Rates:
    """Loop rates; ``camera_hz`` comes from ``[camera].rate_hz``."""

    jsbsim_hz: float = 120.0
    autopilot_hz: float = 50.0
    camera_hz: float = 10.0
    control_dt_s: float = 1.0

    @property
    def ticks_per_step(self) -> int:
        """Autopilot periods in one lockstep control period."""
        return round(self.control_dt_s * self.autopilot_hz)


@dataclass(frozen=True)
class AircraftConfig:
    model: str
    vehicle: str
    kinematic: KinematicParams


@dataclass(frozen=True)
class SensorTruth:
    """Parameters of the eq. (18) detection sampler used for camera='model'."""

    p_miss: float = 0.1
    bearing_sigma_rad: float = math.radians(2.5)


@dataclass(frozen=True)
class TargetConfig:
    """Truth target motion (eq. 16) settings."""

    start_ne: tuple[float, float]
    motion: str
    v_nom_mps: float
    random_var_m2_per_s: float
    dt_s: float
    script: np.ndarray | None  # (K, 3) time_s, north_m, east_m


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``raw`` is the parsed TOML (companion sections untouched)."""

    path: Path | None
    raw: dict[str, Any]
    name: str
    seed: int
    duration_s: float
    home: Home
    rates: Rates
    aircraft: AircraftConfig
    initial: InitialState
    initial_mode: int
    autopilot: AutopilotParams
    wind: Wind
    camera: CameraModel
    sensor: SensorTruth
    roads: RoadNetwork
    target: TargetConfig

    @property
    def render_table(self) -> dict[str, Any] | None:
        """The ``[render]`` table for ``camera.render`` (None when absent)."""
        return self.raw.get("render")


def _pair(value: Any, key: str) -> tuple[float, float]:
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        and all(math.isfinite(float(v)) for v in value)
    )
    if not ok:
        raise ConfigError(f"key '{key}': expected [north_m, east_m], got {value!r}")
    return float(value[0]), float(value[1])


def _script(value: Any, key: str) -> np.ndarray:
    try:
        arr = np.asarray(value, float)
    except (TypeError, ValueError):
        raise ConfigError(f"key '{key}': expected [[time_s, north_m, east_m], ...]") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) < 1 or not np.all(np.isfinite(arr)):
        raise ConfigError(f"key '{key}': expected at least one finite [time_s, north_m, east_m]")
    if np.any(np.diff(arr[:, 0]) <= 0.0):
        raise ConfigError(f"key '{key}': times must increase strictly")
    return arr


def scenario_from_dict(raw: dict[str, Any], path: Path | None = None) -> Scenario:
    """Validate a parsed scenario (keys named as dotted paths in errors)."""
    sections = (
        "home",
        "rates",
        "aircraft",
        "initial",
        "autopilot",
        "wind",
        "camera",
        "render",
        "classifier",
        "sensor",
        "world",
        *COMPANION_SECTIONS,
    )
    top = read_table(raw, TOP_FIELDS, "", allow_extra=sections)
    if "home" not in raw:
        raise ConfigError("missing required table '[home]'")
    home_cfg = read_table(raw.get("home"), HOME_FIELDS, "home")
    home = Home(home_cfg["lat_deg"], home_cfg["lon_deg"], home_cfg["alt_m"])

    camera = CameraModel.from_config(raw.get("camera"), "camera")
    r = read_table(raw.get("rates"), RATES_FIELDS, "rates")
    rates = Rates(r["jsbsim_hz"], r["autopilot_hz"], camera.rate_hz, r["control_dt_s"])
    ticks = rates.control_dt_s * rates.autopilot_hz
    if abs(ticks - round(ticks)) > 1e-6 or round(ticks) < 1:
        raise ConfigError(
            f"key 'rates.control_dt_s': {rates.control_dt_s} s is not a whole number of "
            f"autopilot periods (1/{rates.autopilot_hz:g} s)"
        )
    if rates.jsbsim_hz < rates.autopilot_hz:
        raise ConfigError("key 'rates.jsbsim_hz': must be >= rates.autopilot_hz")
    if camera.rate_hz > rates.autopilot_hz:
        raise ConfigError(
            f"key 'camera.rate_hz': {camera.rate_hz:g} Hz is above rates.autopilot_hz "
            f"({rates.autopilot_hz:g} Hz); frames are captured at autopilot ticks"
        )

    a = read_table(raw.get("aircraft"), AIRCRAFT_FIELDS, "aircraft")
    from flightsim.jsbsim_vehicle import aircraft_names

    if a["model"] not in aircraft_names():
        raise ConfigError(
            f"key 'aircraft.model': no aircraft {a['model']!r} in configs/aircraft "
            f"(available: {', '.join(aircraft_names()) or 'none'})"
        )
    aircraft = AircraftConfig(
        a["model"],
        a["vehicle"],
        KinematicParams(
            math.radians(a["kinematic_roll_rate_max_dps"]),
            a["kinematic_roll_tau_s"],
            rates.jsbsim_hz,
        ),
    )

    i = read_table(raw.get("initial"), INITIAL_FIELDS, "initial")
    initial = InitialState(
        i["north_m"],
        i["east_m"],
        i["altitude_m"],
        math.radians(i["heading_deg"]),
        i["airspeed_mps"],
    )
    initial_mode = mode_number(i["mode"])
    assert initial_mode in SUPPORTED_MODES

    ap = read_table(raw.get("autopilot"), AUTOPILOT_FIELDS, "autopilot")
    if not ap["airspeed_min_mps"] <= ap["cruise_airspeed_mps"] <= ap["airspeed_max_mps"]:
        raise ConfigError(
            f"key 'autopilot.cruise_airspeed_mps': must lie in [airspeed_min_mps, "
            f"airspeed_max_mps] = [{ap['airspeed_min_mps']:g}, {ap['airspeed_max_mps']:g}], "
            f"got {ap['cruise_airspeed_mps']:g}"
        )
    autopilot = AutopilotParams(
        cruise_airspeed_mps=ap["cruise_airspeed_mps"],
        airspeed_min_mps=ap["airspeed_min_mps"],
        airspeed_max_mps=ap["airspeed_max_mps"],
        roll_limit_rad=math.radians(ap["roll_limit_deg"]),
        roll_rate_limit_rps=math.radians(ap["roll_rate_limit_dps"]),
        pitch_limit_rad=math.radians(ap["pitch_limit_deg"]),
        climb_rate_max_mps=ap["climb_rate_max_mps"],
        loiter_radius_m=ap["loiter_radius_m"],
        loiter_direction=1 if ap["loiter_direction"] == "cw" else -1,
        guided_timeout_s=ap["guided_timeout_s"],
        rtl_altitude_m=ap["rtl_altitude_m"]
        if ap["rtl_altitude_m"] is not None
        else initial.altitude_m,
    )

    w = read_table(raw.get("wind"), WIND_FIELDS, "wind")
    wind = Wind((w["north_mps"], w["east_mps"], w["down_mps"]), w["turbulence"])

    s = read_table(raw.get("sensor"), SENSOR_FIELDS, "sensor")
    sensor = SensorTruth(s["p_miss"], math.radians(s["bearing_sigma_deg"]))

    world = read_table(raw.get("world"), WORLD_FIELDS, "world", allow_extra=("roads", "target"))
    roads_raw = world.get("roads")
    if roads_raw is not None and not isinstance(roads_raw, list):
        raise ConfigError("key 'world.roads': expected an array of tables ([[world.roads]])")
    roads = roads_from_config(roads_raw, "world.roads", world["capture_m"])
    t = read_table(world.get("target"), TARGET_FIELDS, "world.target")
    script = None
    if t["script_m"] is not None:
        script = _script(t["script_m"], "world.target.script_m")
    if t["motion"] == "scripted" and script is None:
        raise ConfigError("key 'world.target.script_m': required when motion = 'scripted'")
    if t["motion"] == "road" and len(roads) == 0:
        raise ConfigError("key 'world.target.motion': 'road' needs at least one [[world.roads]]")
    target = TargetConfig(
        _pair(t["start_ne_m"], "world.target.start_ne_m"),
        t["motion"],
        t["v_nom_mps"],
        t["random_var_m2_per_s"],
        t["dt_s"] if t["dt_s"] is not None else rates.control_dt_s,
        script,
    )
    _check_render(raw.get("render"))
    _check_classifier(raw.get("classifier"))
    return Scenario(
        path=path,
        raw=raw,
        name=top["name"] or (path.stem if path else ""),
        seed=top["seed"],
        duration_s=top["duration_s"],
        home=home,
        rates=rates,
        aircraft=aircraft,
        initial=initial,
        initial_mode=initial_mode,
        autopilot=autopilot,
        wind=wind,
        camera=camera,
        sensor=sensor,
        roads=roads,
        target=target,
    )


def _check_render(table: Any) -> None:
    """Validate ``[render]`` with the camera's own fields (when the camera package is present)."""
    try:
        from camera.render_config import RENDER_FIELDS
        from camera.target import TargetAppearance
    except ImportError:
        return
    cfg = read_table(table, RENDER_FIELDS, "render", allow_extra=("target",))
    TargetAppearance.from_config(cfg.get("target"), "render.target")


def _check_classifier(table: Any) -> None:
    """Validate ``[classifier]`` with camera.classify's fields (when that module is present)."""
    try:
        from camera.classify import CLASSIFIER_FIELDS
    except ImportError:
        return
    read_table(table, CLASSIFIER_FIELDS, "classifier")


def resolve_scenario_path(path: str | Path) -> Path:
    """A path as given, or a bundled scenario name (``paper-sim2``) in configs/scenarios/."""
    return resolve_bundled(path, SCENARIOS_DIR)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; errors are one line naming the file and the key."""
    p = resolve_scenario_path(path)
    raw = load_toml(p)
    return in_file(p, lambda: scenario_from_dict(raw, p))
