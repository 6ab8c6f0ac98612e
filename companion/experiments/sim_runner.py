"""The lockstep runs of Simulations 2-4: one seeded run of one controller against
``flightsim.Simulation`` (``run_one``), and every controller over paired seeds
(``run_experiment``).

Simulation 3's sensor is bearing-only by default (``measurement="azimuth"``, one ground-plane
angle, see ``tracking.camera_sensor``): the simulator's eq. (18) model decides whether the target
is seen (footprint, P_miss) and the azimuth of a detection is the true one plus the sensor's
Gaussian noise, drawn from the run's own seeded stream (``model_azimuth``). With
``fidelity="full"`` the observations come from rendered frames (``FullFidelityDetector``).

flightsim is imported lazily inside the runners (companion never depends on it otherwise).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import numpy as np

from companion.experiments.camera_modes import CameraSetup, LookAtMount
from companion.experiments.sim import ControllerSpec, ExperimentSpec
from companion.experiments.stats import (
    APPROACH_METRICS,
    METRICS,
    RunLog,
    approach_metrics,
    paired_difference,
    pooled_calibration,
    run_metrics,
)
from companion.planning.aim import aim_point, reach_m
from companion.planning.platform import CoordinatedTurn, PlatformState, bank_angle
from companion.planning.proportional import ProportionalController
from companion.planning.rhc import RecedingHorizonPlanner, RhcConfig
from companion.planning.rollout import RolloutPlanner
from companion.tracking.camera_sensor import CameraSensor, ground_azimuth, wrap_angle
from companion.tracking.filter import ParticleFilter
from companion.tracking.motion import RandomWalk, RoadMotion
from companion.tracking.prior import uniform_prior
from infotrack.config import UserError

GUIDED = 15
U_MAX = 0.2  # Table 2
SNAPSHOTS = {"sim2": (6, 18, 34), "sim3": (), "sim4": (4, 20, 40)}
FIXED = CameraSetup()  # the paper's camera


def scenario_for(
    name: str,
    fidelity: str,
    duration_s: float | None,
    overrides: dict[str, dict[str, Any]] | None = None,
    camera: CameraSetup = FIXED,
) -> Any:
    """The bundled scenario set up for a lockstep run; ``overrides``: section -> keys replaced
    (for example ``{"initial": {"east_m": 20.0}}``), validated as the scenario file's own;
    ``camera``: the ``--camera`` mode's ``[camera]`` keys, set after the overrides."""
    from flightsim.scenario import load_scenario, scenario_from_dict

    base = load_scenario(name)
    raw = copy.deepcopy(base.raw)
    for section, keys in (overrides or {}).items():
        raw.setdefault(section, {}).update(keys)
    cam = raw.setdefault("camera", {})
    cam.update(camera.camera_keys(cam))
    if fidelity != "full":  # the paper's sensor: one look per control step
        raw.setdefault("camera", {})["rate_hz"] = 1.0 / float(raw["rates"]["control_dt_s"])
    raw.setdefault("aircraft", {})["vehicle"] = "jsbsim" if fidelity == "full" else "kinematic"
    if duration_s is not None:
        raw["duration_s"] = float(duration_s)
    return scenario_from_dict(raw, base.path)


def _motion_for(scenario: Any, sim: Any) -> Any:
    """The companion's eq. (16) model. The paper's road target has a known nominal velocity, so a
    "both"-way road gets the travel direction the truth drew for this seed (a position-only state
    cannot carry a direction: with "both" every step would re-draw it, a diffusion along the road).
    """
    t = scenario.target
    if t.motion == "road":
        from infotrack.roads import Road, RoadNetwork

        net = scenario.roads
        roads = [
            Road(
                r.points,
                r.closed,
                "forward" if sim.target.road_sign(i) > 0 else "backward",
                r.width_m,
            )
            for i, r in enumerate(net.roads)
        ]
        return RoadMotion(RoadNetwork(roads, net.capture_m), t.v_nom_mps, t.random_var_m2_per_s)
    return RandomWalk(var_per_s=t.random_var_m2_per_s)


class FullFidelityDetector:
    """Rendered frames -> colour classifier -> the highest-scoring bearing (or None); with
    ``measurement="azimuth"`` the ground-plane azimuth (1,) of that blob's centroid, its pixel
    ray meeting the flat ground."""

    def __init__(self, sim: Any, measurement: str = "bearing2") -> None:
        self.measurement = measurement
        from camera.classify import ColourClassifier

        target = getattr(sim.renderer, "target", None)
        self.classifier = ColourClassifier.from_config(
            sim.scenario.raw.get("classifier"), "classifier", target
        )
        self.camera = sim.scenario.camera

    def __call__(self, frame: Any) -> np.ndarray | None:
        dets = self.classifier.detect(
            frame.image, self.camera, self.camera.viewing_range(frame.pose)
        )
        if not dets:
            return None
        best = max(dets, key=lambda d: d.score)
        if self.measurement != "azimuth":
            return np.asarray(best.bearing, float)
        ground, ok = self.camera.back_project(frame.pose, np.asarray(best.centroid_px)[None, :])
        if not ok[0]:
            return None
        return ground_azimuth(frame.pose.position_ned, ground[:1, :2])


def model_azimuth(
    sensor: CameraSensor, pose: Any, target_ne: np.ndarray, normal: float
) -> np.ndarray:
    """The azimuth observation (1,) of a detection the simulator's eq. (18) model made (its
    footprint test and P_miss draw decided that the target was seen): the true ground-plane
    azimuth from the camera pose to the target plus ``sigma * normal`` (a standard normal draw),
    wrapped into (-pi, pi], i.e. the azimuth sensor model's own draw given a detection."""
    az = ground_azimuth(pose.position_ned, target_ne)
    return wrap_angle(az + sensor.sigma * normal)


def in_detection_range(sensor: CameraSensor, pose: Any, target_ne: np.ndarray, u: float) -> bool:
    """Whether a detection the simulator's eq. (18) draw made (with 1 - P_miss in the footprint)
    survives the sensor's detection range at the target's slant range: kept with probability
    (1 - P_miss(r)) / (1 - P_miss) for the uniform draw ``u``, so the truth detects with the
    tracker's own ramp."""
    p_miss = float(np.asarray(sensor.at(pose).miss_probability(target_ne[None, :])).reshape(-1)[0])
    return u < (1.0 - p_miss) / (1.0 - sensor.p_miss)


def run_one(
    spec: ExperimentSpec,
    controller: ControllerSpec,
    seed: int,
    *,
    n_particles: int = 500,
    fidelity: str = "paper",
    duration_s: float | None = None,
    snapshot_steps: tuple[int, ...] = (),
    road_prior: bool = False,
    scenario_overrides: dict[str, dict[str, Any]] | None = None,
    camera: CameraSetup = FIXED,
) -> tuple[RunLog, dict[str, Any]]:
    """One seeded run of one controller; returns the step log and its metrics. ``road_prior``:
    the prior box restricted to the road corridor (the scenario's target is a road vehicle);
    ``scenario_overrides``: see ``scenario_for``; ``camera``: the ``--camera`` mode (the gimbal:
    pointed by a ``LookAtMount`` at the filter's aim point, the planner modelling it with
    ``camera.pointing``, detections limited by the camera's detection range)."""
    from flightsim.sim import Simulation

    scenario = scenario_for(spec.scenario, fidelity, duration_s, scenario_overrides, camera)
    dt = float(scenario.rates.control_dt_s)
    camera_kind = "rendered" if fidelity == "full" else "model"
    vehicle_kind = "jsbsim" if fidelity == "full" else "kinematic"
    sim = Simulation(scenario, vehicle=vehicle_kind, camera=camera_kind)
    mount = None
    if camera.gimbal:  # the frames' poses carry the attitude the mount has at their exposure
        mount = sim.gimbal = LookAtMount(sim.gimbal, camera.rate_dps)
    sim.reset(seed)
    if not sim.autopilot.set_mode(GUIDED):
        raise UserError("the simulator refused GUIDED mode")
    detector = FullFidelityDetector(sim, spec.measurement) if fidelity == "full" else None
    ss = np.random.SeedSequence([seed, 7919])
    # spawning a 4th child leaves the first three as they were with spawn(3)
    pf_ss, plan_ss, prior_ss, obs_ss = ss.spawn(4)
    obs_rng = np.random.default_rng(obs_ss)  # azimuth noise of the truth's detections
    detection_range = camera.range_for(scenario.raw["camera"])
    # the truth's detection ramp with slant range (a 5th child: the first four unchanged)
    range_rng = None if detection_range is None else np.random.default_rng(ss.spawn(1)[0])
    motion = _motion_for(scenario, sim)
    sensor = CameraSensor(
        scenario.camera,
        scenario.sensor.p_miss,
        scenario.sensor.bearing_sigma_rad,
        detection_range_m=detection_range,
        measurement=spec.measurement,
    )
    half = np.asarray(spec.prior_half_extent_m, float)
    prior_rng = np.random.default_rng(prior_ss)
    if spec.prior_centre == "target":
        # a correct prior: the box is placed so that the truth start is uniform inside it
        centre = np.asarray(scenario.target.start_ne, float) + prior_rng.uniform(-half, half)
    else:
        centre = np.zeros(2)
    try:
        prior = uniform_prior(
            centre, half, n_particles, prior_rng, scenario.roads if road_prior else None
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    pf = ParticleFilter.from_prior(
        motion, prior, np.random.default_rng(pf_ss), reference_arithmetic=True
    )  # seeded runs bit for bit as published
    plan_rng = np.random.default_rng(plan_ss)
    platform = CoordinatedTurn(U_MAX)
    planner = None
    # the planner's looks per step: the frames the filter gets (1 in the paper's setting)
    looks = max(1, round(float(scenario.rates.camera_hz) * dt))
    if controller.kind == "rhc":
        rhc = controller.rhc
        if looks != rhc.frames_per_step and fidelity == "full":
            rhc = dataclasses.replace(rhc, frames_per_step=looks)
        if camera.gimbal:
            rhc = dataclasses.replace(
                rhc, pointing=camera.pointing, gimbal_rate_dps=camera.rate_dps
            )
        if controller.rollout_steps:
            planner = RolloutPlanner(platform, motion, sensor, rhc, controller.rollout_steps)
        else:
            planner = RecedingHorizonPlanner(platform, motion, sensor, rhc)
    prop = ProportionalController(controller.gain_per_s, U_MAX)
    predictor = None
    if spec.predict_proportional:
        predictor = RecedingHorizonPlanner(
            platform,
            motion,
            sensor,
            RhcConfig(
                n_u=1,
                n_c=1,
                horizon_steps=spec.cost_horizon_steps,
                estimator=spec.estimator,
                predictive_runs=spec.predictive_runs,
            ),
        )
    log = RunLog()
    if planner is not None and math.isclose(controller.rhc.dt_s, dt):
        log.predicted_horizon_steps = controller.rhc.horizon_steps
    elif predictor is not None and math.isclose(predictor.config.dt_s, dt):
        log.predicted_horizon_steps = predictor.config.horizon_steps
    done = False
    k = 0
    filter_time_s = float(sim.time_s)
    while not done:
        vs = sim.vehicle_state()
        state = PlatformState(
            float(vs.position_ned[0]),
            float(vs.position_ned[1]),
            float(vs.yaw),
            float(vs.airspeed_mps),
            float(vs.altitude_m),
            None if mount is None else mount.angles,
        )
        log.state_before.append([state.north_m, state.east_m, state.yaw])
        ps = pf.particles
        if mount is not None:  # where the gimbal looks during this step
            reach = reach_m(state.altitude_m, detection_range)
            uav_ne = np.array([state.north_m, state.east_m])
            mount.aim_ne = aim_point(ps.positions, ps.weights(), uav_ne, reach)
        pred_cost, pred_bound = math.nan, math.nan
        pred_samples = None
        plan = None
        if planner is not None:
            plan = planner.plan(state, ps.positions, ps.log_weights, plan_rng)
            u = plan.u
            if mount is not None and plan.pointing is not None:  # "planned": its first offset
                mount.aim_ne = mount.aim_ne + np.asarray(plan.pointing[plan.best, 0], float)
            pred_cost, pred_bound = (
                float(plan.cost_mean[plan.best]),
                float(plan.cost_bound[plan.best]),
            )
            pred_samples = plan.best_costs.tolist()
        elif controller.kind == "straight":  # wings level: the reference passes of sim3-passes
            u = 0.0
        else:
            u = prop.control_from_particles(state, ps.positions, ps.log_weights)
            if predictor is not None:
                seq = _proportional_sequence(state, prop, platform, pf.estimate()[0], predictor)
                ev = predictor.evaluate(
                    state, ps.positions, ps.log_weights, seq[None, :], plan_rng, 20
                )
                pred_cost = float(ev.costs.mean())
                pred_bound = float(3.0 * ev.costs.std() / math.sqrt(ev.costs.shape[1] - 1))
                pred_samples = ev.costs[0].tolist()
                if predictor.config.predictive_runs:  # the predictive spread, as the RHC's
                    pred_samples = predictor.predictive_costs(
                        state, ps.positions, ps.log_weights, seq, plan_rng
                    ).tolist()
        if k in snapshot_steps:
            snap: dict[str, Any] = {
                "step": k,
                "uav_ne": [state.north_m, state.east_m],
                "footprint": scenario.camera.footprint(sim.camera_pose()).polygon.tolist(),
                "target_ne": sim.target_truth().position_ne.tolist(),
                "particles": ps.positions.tolist(),
                "weights": ps.weights().tolist(),
            }
            if plan is not None:
                snap["plan"] = plan.summary()
                snap["planned_path"] = np.stack(
                    [plan.rollout.north[plan.best], plan.rollout.east[plan.best]], axis=1
                ).tolist()
            log.snapshots.append(snap)
        res = sim.step(float(bank_angle(state.speed_mps, u)))
        done = bool(res.terminated)
        z = None
        pose = res.state.pose()
        if detector is not None and res.frames:  # every frame, as `companion run` takes them
            seen = False
            for frame in res.frames:
                pf.predict(frame.time_s - filter_time_s)
                filter_time_s = frame.time_s
                z = detector(frame)
                seen |= z is not None
                pf.update(sensor.at(frame.pose), z)
            pose = frame.pose
            z = () if seen else None
        else:
            pf.predict(dt)
            filter_time_s += dt
        if detector is None and res.frames:
            frame = res.frames[-1]
            pose = frame.pose
            detections = frame.detections
            if range_rng is not None and not in_detection_range(
                sensor, pose, sim.target_truth(frame.time_s).position_ne, range_rng.random()
            ):
                detections = []
            if spec.measurement == "azimuth":
                # detected or not from the simulator's eq. (18) draw (footprint, P_miss); the
                # azimuth noise from the run's own seeded stream, one draw per frame, seen or not
                normal = float(obs_rng.standard_normal())
                if detections:
                    target_ne = sim.target_truth(frame.time_s).position_ne
                    z = model_azimuth(sensor, pose, target_ne, normal)
            elif detections:
                z = np.asarray(detections[0], float)
            pf.update(sensor.at(pose), z)
        if pose.gimbal is not None:
            log.gimbal.append([pose.gimbal.pitch, pose.gimbal.yaw_vehicle(pose.yaw)])
        truth = res.truth.position_ne
        log.time_s.append(float(res.time_s))
        log.uav_ne.append([float(pose.position_ned[0]), float(pose.position_ned[1])])
        log.target_ne.append([float(truth[0]), float(truth[1])])
        log.estimate_ne.append(pf.estimate()[0].tolist())
        log.entropy.append(float(pf.entropy(spec.entropy)))
        log.detected.append(z is not None)
        log.in_footprint.append(bool(scenario.camera.in_footprint(pose, truth[None, :])[0]))
        log.u.append(float(u))
        log.predicted_cost.append(pred_cost)
        log.predicted_bound.append(pred_bound)
        log.predicted_samples.append(pred_samples)
        k += 1
    metrics = run_metrics(log, spec.cost_horizon_steps, dt)
    if spec.approach_metrics:
        metrics.update(approach_metrics(log, dt))
    return log, metrics


def _proportional_sequence(
    state: PlatformState,
    prop: ProportionalController,
    platform: CoordinatedTurn,
    aim: np.ndarray,
    predictor: RecedingHorizonPlanner,
) -> np.ndarray:
    """The turn rates the proportional law would command over the horizon toward a fixed aim
    point (the current estimate), for the predicted-cost curve of Figure 6."""
    cfg = predictor.config
    s, seq = state, []
    for _ in range(cfg.horizon_steps):
        u = prop.control(s, aim)
        seq.append(u)
        s = platform.step(s, u, cfg.dt_s)
    return np.asarray(seq)


def _mean_or_none(values: list[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def _paired(controllers: dict[str, Any], metric: str, a: str, b: str) -> dict[str, Any]:
    """a - b on ``metric`` over the seeds, with its 95 % interval and the ratio of the means."""
    va = [r[metric] for r in controllers[a]["per_seed"]]
    vb = [r[metric] for r in controllers[b]["per_seed"]]
    paired = {"metric": metric, "a": a, "b": b, **paired_difference(va, vb)}
    mb = float(np.mean(vb))
    paired["ratio_a_over_b"] = float(np.mean(va)) / mb if mb else None
    return paired


def run_experiment(
    spec: ExperimentSpec,
    seeds: list[int],
    *,
    n_particles: int = 500,
    fidelity: str = "paper",
    duration_s: float | None = None,
    on_step: Any = None,
    road_prior: bool = False,
    camera: CameraSetup = FIXED,
) -> tuple[dict[str, Any], dict[str, list[RunLog]]]:
    """Every controller on every seed (paired: same seeds); the issue's JSON and the logs. A
    camera other than the paper's fixed one is recorded as the JSON's ``camera``."""
    logs: dict[str, list[RunLog]] = {}
    controllers: dict[str, Any] = {}
    for ctrl in spec.controllers:
        per_seed, runs = [], []
        for i, seed in enumerate(seeds):
            log, metrics = run_one(
                spec,
                ctrl,
                seed,
                n_particles=n_particles,
                fidelity=fidelity,
                duration_s=duration_s,
                snapshot_steps=SNAPSHOTS.get(spec.name, ()) if i == 0 else (),
                road_prior=road_prior,
                camera=camera,
            )
            if on_step is not None:
                for k in range(len(log.time_s)):
                    on_step({"controller": ctrl.name, "seed": seed, "step": k, **log.step_dict(k)})
            per_seed.append({"seed": seed, **metrics})
            runs.append(log)
        names = METRICS + (APPROACH_METRICS if spec.approach_metrics else ())
        summary = {m: _mean_or_none([r[m] for r in per_seed]) for m in names}
        summary["seeds_without_detection"] = sum(
            r["time_to_first_detection_s"] is None for r in per_seed
        )
        summary["per_seed"] = per_seed
        # every plan of every seed pooled (None: the controller predicts nothing)
        summary["calibration"] = pooled_calibration(runs)
        controllers[ctrl.name] = summary
        logs[ctrl.name] = runs
    # the first controller against each of the others, seed by seed; "paired" keeps the first
    # pair (sim4: rhc - proportional, sim3: long - short)
    paired_vs: dict[str, dict[str, Any]] = {}
    if spec.paired_metric is not None:
        a = spec.controllers[0].name
        for other in spec.controllers[1:]:
            paired_vs[other.name] = _paired(controllers, spec.paired_metric, a, other.name)
    paired = next(iter(paired_vs.values()), None)
    out: dict[str, Any] = {"controllers": controllers, "paired": paired, "paired_vs": paired_vs}
    if spec.approach_metrics and paired is not None:
        a, b = paired["a"], paired["b"]
        out["paired_approach"] = {
            m: paired_difference(
                [r[m] for r in controllers[a]["per_seed"]],
                [r[m] for r in controllers[b]["per_seed"]],
            )
            for m in APPROACH_METRICS
        }
    if camera.mode != FIXED.mode:
        out["camera"] = camera_record(spec.scenario, camera)
    return out, logs


def camera_record(
    scenario: str, camera: CameraSetup, overrides: dict[str, dict[str, Any]] | None = None
) -> dict[str, Any]:
    """``CameraSetup.record`` for the bundled ``scenario``'s camera (after ``overrides``)."""
    raw = scenario_for(scenario, "paper", None, overrides, camera).raw
    return camera.record(raw["camera"])
