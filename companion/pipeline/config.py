"""The companion's view of a scenario file: the sections it uses, validated with one-line errors.

The companion reads the shared tables through the camera package's schemas (``[home]``,
``[camera]``, ``[[world.roads]]``, ``[classifier]``, ``[render.target]`` for the target's size)
and owns ``[prior]``, ``[tracker]``, ``[planner]``, ``[speed]`` and ``[companion]``. Other
sections belong to the simulator and are not read here. Without a file every value has its default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from camera.classify import ColourClassifier
from camera.geometry import CameraModel
from camera.target import TargetAppearance
from companion.planning.options import GIMBAL_RATE_DPS, PLANNER_ESTIMATORS, TIE_BREAKS
from infotrack.bundled import SCENARIOS_DIR, resolve_bundled
from infotrack.config import ConfigError, Field, in_file, load_toml, read_table
from infotrack.geodesy import Home
from infotrack.roads import RoadNetwork, roads_from_config

PRIOR_FIELDS = (
    Field("centre_ne_m", list, [0.0, 0.0], doc="centre of the uniform prior [north_m, east_m]"),
    Field("size_m", list, [300.0, 200.0], doc="extent of the uniform prior [north_m, east_m]"),
    Field("on_roads", bool, False, doc="only the box's points near a road (a road vehicle)"),
)
TRACKER_FIELDS = (
    Field("particles", int, 1000, lo=10, hi=200000, doc="particle count"),
    Field("estimator", str, "default", doc="entropy estimator name (see companion.tracking)"),
    Field(
        "motion",
        str,
        "auto",
        choices=("auto", "road", "random_walk"),
        doc="target motion model; auto = road when the world has roads",
    ),
    Field("v_nom_mps", float, 15.0, lo=0.0, hi=60.0, doc="nominal speed along a road (eq. 16)"),
    Field(
        "random_var_m2_per_s",
        float,
        5.0,
        lo=0.0,
        lo_open=True,
        hi=1e4,
        doc="random-motion variance growth per axis (Table 2's V_t Delta)",
    ),
    Field("p_miss", float, 0.1, lo=0.0, hi=1.0, hi_open=True, doc="P_miss of eq. (18)"),
    Field("bearing_sigma_deg", float, 2.5, lo=0.0, lo_open=True, hi=45.0, doc="bearing noise"),
    Field(
        "false_alarm_prob",
        float,
        0.02,
        lo=0.0,
        hi=1.0,
        hi_open=True,
        doc="per-frame probability of a clutter detection",
    ),
    Field(
        "detection_full_range_m",
        float,
        0.0,
        lo=0.0,
        hi=1e5,
        doc="slant range up to which P_detect is 1 - p_miss (0: no range limit, eq. 18)",
    ),
    Field(
        "detection_zero_range_m",
        float,
        0.0,
        lo=0.0,
        hi=1e5,
        doc="slant range where P_detect has fallen linearly to 0 (> detection_full_range_m)",
    ),
    Field(
        "detection_tail_prob",
        float,
        0.0,
        lo=0.0,
        hi=1.0,
        hi_open=True,
        doc="share of the frames in which the target is still caught beyond "
        "detection_zero_range_m, out to detection_tail_range_m (0: none)",
    ),
    Field(
        "detection_tail_range_m",
        float,
        0.0,
        lo=0.0,
        hi=1e5,
        doc="slant range where the detection tail ends (> detection_zero_range_m)",
    ),
    Field(
        "detection_correlation",
        float,
        0.0,
        lo=0.0,
        hi=1.0,
        hi_open=True,
        doc="frame-to-frame correlation of the classifier's detect / miss outcomes "
        "(0: independent frames, eq. 18)",
    ),
    Field(
        "attitude_sigma_deg",
        float,
        1.0,
        lo=0.0,
        hi=45.0,
        doc="attitude uncertainty inflating the bearing sigma",
    ),
    Field("plan_particles", int, 500, lo=10, hi=20000, doc="particles handed to the planner"),
)
PLANNER_FIELDS = (
    Field("controller", str, "rhc", choices=("rhc", "proportional"), doc="control law"),
    Field("n_u", int, 5, lo=1, hi=21, doc="turn rates per decision"),
    Field("n_c", int, 3, lo=1, hi=50, doc="steps each turn rate is held"),
    Field("horizon_steps", int, 6, lo=1, hi=50, doc="horizon T in steps"),
    Field("dt_s", float, 1.0, lo=0.05, hi=10.0, doc="planning step and control period"),
    Field("n_samples", int, 20, lo=2, hi=1000, doc="sampled observation sequences N_s"),
    Field("mode", str, "fast", choices=("fast", "faithful"), doc="planner implementation"),
    Field(
        "frames_per_step",
        int,
        0,
        lo=0,
        hi=100,
        doc="camera looks per horizon step, each at its own pose along the path; 0: the camera "
        "rate times dt_s (the frames the filter will really get)",
    ),
    Field(
        "predictive_runs",
        int,
        0,
        lo=0,
        hi=100,
        doc="independent re-evaluations of the chosen sequence (each its own particle "
        "propagation) whose costs give the calibration's predictive spread",
    ),
    Field(
        "worker_nice",
        int,
        5,
        lo=0,
        hi=19,
        doc="CPU priority the planner process lowers itself by (Unix nice): under contention "
        "the frame path goes first and the plan, due once a control period, takes the rest",
    ),
    Field(
        "deadline_ms",
        float,
        0.0,
        lo=0.0,
        hi=600000.0,
        doc="each plan's deadline from its start: the best candidate found by then is used and "
        "what it had no time for is in the plan record (a slow machine gets a worse plan, not a "
        "late one); 0: half the control period dt_s",
    ),
    Field(
        "estimator",
        str,
        "boers",
        choices=PLANNER_ESTIMATORS,
        doc="the step entropy the planner scores candidates with",
    ),
    Field(
        "tie_break",
        str,
        "mass",
        choices=TIE_BREAKS,
        doc="among candidates tied within their 3-sigma bounds, take the one ending nearest the "
        "predicted target (distance), the one from whose end a base policy sees it soonest "
        "(intercept), or the one with the most predicted mass soon in reach (mass); none: the "
        "paper's plain argmin",
    ),
    Field("u_max_rad_s", float, 0.2, lo=0.01, hi=1.0, doc="turn-rate limit"),
    Field("gain_per_s", float, 0.5, lo=0.0, lo_open=True, hi=10.0, doc="proportional gain"),
    Field("max_roll_deg", float, 35.0, lo=1.0, hi=60.0, doc="roll setpoint limit"),
)
SPEED_FIELDS = (
    Field("control", bool, False, doc="command the airspeed (ArduPilot, engaged only)"),
    Field("cruise_mps", float, 20.0, lo=5.0, hi=100.0, doc="airspeed while searching"),
    Field("min_mps", float, 14.0, lo=5.0, hi=100.0, doc="lowest airspeed commanded"),
    Field("max_mps", float, 25.0, lo=5.0, hi=100.0, doc="highest airspeed commanded"),
    Field("gain_per_s", float, 0.1, lo=0.0, hi=10.0, doc="(m/s) per metre the target is ahead"),
    Field(
        "track_sigma_m",
        float,
        30.0,
        lo=0.0,
        lo_open=True,
        hi=1e4,
        doc="estimate spread (sqrt trace of covariance) above which it flies cruise",
    ),
)
COMPANION_FIELDS = (
    Field("telemetry_hz", float, 50.0, lo=25.0, hi=200.0, doc="ATTITUDE/GLOBAL_POSITION_INT rate"),
    Field("setpoint_hz", float, 10.0, lo=2.0, hi=50.0, doc="SET_ATTITUDE_TARGET stream rate"),
    Field("publish_hz", float, 2.0, lo=0.1, hi=20.0, doc="estimate publication rate"),
    Field("adsb", bool, False, doc="also publish the estimate as ADSB_VEHICLE"),
    Field(
        "video_latency_s",
        float,
        0.0,
        lo=0.0,
        hi=2.0,
        doc="capture-to-arrival delay of frames stamped on arrival (OpenCV, non-flightsim RTP)",
    ),
    Field(
        "max_pose_gap_s",
        float,
        0.5,
        lo=0.02,
        hi=5.0,
        doc="largest telemetry gap bridged (live: at least 2.5 periods of the rate obtained)",
    ),
    Field(
        "pose_wait_s",
        float,
        0.3,
        lo=0.0,
        hi=5.0,
        doc="how long a frame waits for its pose (live: at least 2 periods of the rate obtained)",
    ),
    Field("heartbeat_wait_s", float, 15.0, lo=1.0, hi=600.0, doc="wait for the autopilot"),
    Field(
        "link_resume_s",
        float,
        3.0,
        lo=0.0,
        hi=60.0,
        doc="an engaged link lost for at most this long, the autopilot still in the engage mode, "
        "resumes by itself (0: always wait for a new engage)",
    ),
    Field(
        "gimbal_policy",
        str,
        "look-at",
        choices=("look-at", "planned", "none"),
        doc="with [camera.gimbal], engaged: point it at the estimate's mean (look-at), where the "
        "planner chose (planned) or leave it; look-at and planned are the planner's camera model",
    ),
    Field("gimbal_rate_dps", float, GIMBAL_RATE_DPS, lo=1.0, hi=500.0, doc="look-at slew limit"),
    Field("gimbal_hz", float, 5.0, lo=0.5, hi=50.0, doc="gimbal pointing command rate"),
)
HOME_FIELDS = (
    Field("lat_deg", float, lo=-90.0, hi=90.0),
    Field("lon_deg", float, lo=-180.0, hi=180.0),
    Field("alt_m", float, lo=-500.0, hi=10000.0),
)
WORLD_FIELDS = (Field("capture_m", float, 10.0, lo=0.1, hi=1000.0),)


def _pair(value: Any, key: str, positive: bool = False) -> np.ndarray:
    try:
        arr = np.asarray(value, float)
    except (TypeError, ValueError):
        raise ConfigError(f"key '{key}': expected [north_m, east_m]") from None
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or (positive and np.any(arr <= 0)):
        raise ConfigError(
            f"key '{key}': expected [north_m, east_m]"
            + (" with both > 0" if positive else "")
            + f", got {value!r}"
        )
    return arr


@dataclass(frozen=True)
class CompanionConfig:
    path: Path | None
    raw: dict
    home: Home | None
    camera: CameraModel
    roads: RoadNetwork
    classifier: ColourClassifier
    prior_centre_ne: np.ndarray
    prior_size_ne: np.ndarray
    prior_on_roads: bool
    tracker: dict
    planner: dict
    speed: dict
    link: dict

    @property
    def detection_range_m(self) -> tuple[float, float] | None:
        """(full, zero) slant ranges of the detection probability, or None (eq. 18)."""
        r = (self.tracker["detection_full_range_m"], self.tracker["detection_zero_range_m"])
        return None if r[1] <= 0.0 else r

    @property
    def detection_tail(self) -> tuple[float, float] | None:
        """(share, range) of the far detections beyond the zero range, or None."""
        p = self.tracker["detection_tail_prob"]
        return None if p <= 0.0 else (p, self.tracker["detection_tail_range_m"])

    @property
    def bearing_sigma_rad(self) -> float:
        return math.radians(self.tracker["bearing_sigma_deg"])

    @property
    def camera_rate_hz(self) -> float:
        """The camera's frame rate (``[camera] rate_hz``, 10 when unset)."""
        return float(self.raw.get("camera", {}).get("rate_hz", 10.0) or 10.0)

    @property
    def frames_per_step(self) -> int:
        """Looks per planner step: ``[planner] frames_per_step``, or (0) the camera rate times
        ``dt_s``, at least 1."""
        k = self.planner["frames_per_step"]
        return k if k > 0 else max(1, round(self.camera_rate_hz * self.planner["dt_s"]))

    @property
    def plan_deadline_s(self) -> float:
        """Each plan's deadline (s): ``[planner] deadline_ms``, or (0) half the control period,
        which leaves the other half for the last unit of work to finish, the hand-off and a
        planner process at a lower priority on a busy machine."""
        ms = self.planner["deadline_ms"]
        return ms / 1e3 if ms > 0 else 0.5 * self.planner["dt_s"]


def companion_config(raw: dict, path: Path | None = None) -> CompanionConfig:
    """Validate the sections the companion uses (errors name the dotted key)."""
    home = None
    if "home" in raw:
        h = read_table(raw["home"], HOME_FIELDS, "home")
        home = Home(h["lat_deg"], h["lon_deg"], h["alt_m"])
    camera = CameraModel.from_config(raw.get("camera"), "camera")
    world = raw.get("world") or {}
    if not isinstance(world, dict):
        raise ConfigError(f"key 'world': expected a table, got {world!r}")
    w = read_table({k: v for k, v in world.items() if k == "capture_m"}, WORLD_FIELDS, "world")
    roads = roads_from_config(world.get("roads"), "world.roads", w["capture_m"])
    render = raw.get("render") or {}
    appearance = TargetAppearance.from_config(
        render.get("target") if isinstance(render, dict) else None, "render.target"
    )
    classifier = ColourClassifier.from_config(raw.get("classifier"), "classifier", appearance)
    prior = read_table(raw.get("prior"), PRIOR_FIELDS, "prior")
    tracker = read_table(raw.get("tracker"), TRACKER_FIELDS, "tracker")
    from companion.tracking.entropy import ESTIMATORS

    if tracker["estimator"] != "default" and tracker["estimator"] not in ESTIMATORS:
        raise ConfigError(
            f"key 'tracker.estimator': must be one of 'default', "
            f"{', '.join(repr(k) for k in ESTIMATORS)}, got {tracker['estimator']!r}"
        )
    r_full, r_zero = tracker["detection_full_range_m"], tracker["detection_zero_range_m"]
    if (r_full > 0.0 or r_zero > 0.0) and not r_zero > r_full:
        raise ConfigError(
            f"key 'tracker.detection_zero_range_m': must be > detection_full_range_m "
            f"({r_full:g}), got {r_zero:g}"
        )
    if tracker["detection_tail_prob"] > 0.0:
        if not r_zero > 0.0:
            raise ConfigError(
                "key 'tracker.detection_tail_prob': needs a detection range "
                "(detection_zero_range_m > 0)"
            )
        if not tracker["detection_tail_range_m"] > r_zero:
            raise ConfigError(
                f"key 'tracker.detection_tail_range_m': must be > detection_zero_range_m "
                f"({r_zero:g}), got {tracker['detection_tail_range_m']:g}"
            )
    planner = read_table(raw.get("planner"), PLANNER_FIELDS, "planner")
    speed = read_table(raw.get("speed"), SPEED_FIELDS, "speed")
    if not speed["min_mps"] <= speed["cruise_mps"] <= speed["max_mps"]:
        raise ConfigError(
            f"key 'speed.cruise_mps': must lie in [min_mps, max_mps] = "
            f"[{speed['min_mps']:g}, {speed['max_mps']:g}], got {speed['cruise_mps']:g}"
        )
    link = read_table(raw.get("companion"), COMPANION_FIELDS, "companion")
    centre = _pair(prior["centre_ne_m"], "prior.centre_ne_m")
    size = _pair(prior["size_m"], "prior.size_m", positive=True)
    if prior["on_roads"]:
        from companion.tracking.prior import uniform_prior

        if len(roads) == 0:
            raise ConfigError("key 'prior.on_roads': the scenario has no [[world.roads]]")
        try:
            uniform_prior(centre, 0.5 * size, 1, np.random.default_rng(0), roads)
        except ValueError as exc:
            raise ConfigError(f"key 'prior.on_roads': {exc}") from None
    return CompanionConfig(
        path,
        raw,
        home,
        camera,
        roads,
        classifier,
        centre,
        size,
        bool(prior["on_roads"]),
        tracker,
        planner,
        speed,
        link,
    )


def load_companion_config(path: str | Path | None) -> CompanionConfig:
    """Read and validate a scenario file or bundled scenario name (None: all defaults)."""
    if path is None:
        return companion_config({}, None)
    path = resolve_bundled(path, SCENARIOS_DIR)
    raw = load_toml(path)
    return in_file(path, lambda: companion_config(raw, Path(path)))
