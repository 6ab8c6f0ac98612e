"""The in-process lockstep simulation: vehicle + autopilot + world + camera on one sim clock.

Gymnasium style without the dependency: ``reset(seed)`` then ``step(action)`` advances one control
period (``rates.control_dt_s``) and returns what the companion would see (telemetry, every camera
frame of the period with its own timestamp and pose) with the target truth kept apart for scoring.
``tick()`` advances exactly one autopilot period (physics substeps inside) for callers that pace
the clock themselves (the MAVLink endpoint).

Fidelity: ``vehicle`` "jsbsim" | "kinematic" (same autopilot, same interface); ``camera``
"rendered" (camera.render frames at the camera rate), "model" (no image: detections sampled from
the eq. (18) sensor model: inside the footprint detected with probability 1 - P_miss and measured
as a bearing with sigma noise) or "none" (no frames).

Random streams (all from the seed, independent): vehicle (JSBSim turbulence), target motion,
sensor-model draws, rendering noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from camera.geometry import Pose
from flightsim.autopilot import AttitudeTarget, Autopilot
from flightsim.gimbal import SimGimbal
from flightsim.jsbsim_vehicle import JSBSimVehicle
from flightsim.scenario import Scenario
from flightsim.vehicle import KinematicVehicle, Vehicle, VehicleState
from flightsim.world import TargetMotion, TargetTruth
from infotrack.config import UserError, in_file

VEHICLES = ("jsbsim", "kinematic")
CAMERAS = ("rendered", "model", "none")


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera frame: ``seq`` from 0, ``time_s`` (sim clock), the ``pose`` at that time (with
    the gimbal's attitude when the camera has one);
    ``image`` (H, W, 3) BGR uint8 for camera="rendered" (None otherwise); ``detections`` for
    camera="model": a list of bearings (2,) radians (atan2(x_c, z_c), atan2(y_c, z_c)) in the
    camera frame, empty when the target was missed or outside the footprint (None otherwise)."""

    seq: int
    time_s: float
    pose: Pose
    image: np.ndarray | None = None
    detections: list[np.ndarray] | None = None


@dataclass(frozen=True, eq=False)
class StepResult:
    """What one lockstep step returns: telemetry ``state``, the period's ``frames``, ``truth``
    (for scoring only), ``terminated`` (duration reached or crashed), ``info`` (mode, counters)."""

    time_s: float
    state: VehicleState
    frames: list[Frame]
    truth: TargetTruth
    terminated: bool = False
    truncated: bool = False
    info: dict[str, Any] = field(default_factory=dict)


class Simulation:
    """Lockstep simulation of one scenario."""

    def __init__(self, scenario: Scenario, vehicle: str = "jsbsim", camera: str = "model") -> None:
        if vehicle not in VEHICLES:
            raise UserError(f"vehicle must be one of {', '.join(VEHICLES)}, got {vehicle!r}")
        if camera not in CAMERAS:
            raise UserError(f"camera must be one of {', '.join(CAMERAS)}, got {camera!r}")
        self.scenario = scenario
        self.vehicle_kind = vehicle
        self.camera_kind = camera
        r = scenario.rates
        self.dt = 1.0 / r.autopilot_hz
        self.vehicle: Vehicle
        if vehicle == "jsbsim":
            self.vehicle = JSBSimVehicle(scenario.aircraft.model, scenario.home, r.jsbsim_hz)
        else:
            self.vehicle = KinematicVehicle(scenario.aircraft.kinematic)
        self.autopilot = Autopilot(scenario.autopilot)
        self.camera = scenario.camera
        self.gimbal = None if self.camera.gimbal is None else SimGimbal(self.camera.gimbal)
        self.target = TargetMotion(scenario.roads, scenario.target)
        self.renderer = None
        if camera == "rendered":
            try:
                from camera.render import renderer_from_config
            except ImportError as exc:
                raise UserError(f"camera='rendered' needs camera.render: {exc}") from None
            self.renderer = renderer_from_config(
                scenario.camera, scenario.roads, scenario.render_table, "render"
            )
        self.seed = scenario.seed
        self._ticks = 0
        self._seq = 0
        self._next_frame = 0
        self._state: VehicleState | None = None
        self.crashed = False
        if scenario.path is not None:
            in_file(scenario.path, self.reset)
        else:
            self.reset()

    # ---- Gymnasium-style API ------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> StepResult:
        """Start the scenario over (airborne, in the scenario's initial mode) at time 0."""
        sc = self.scenario
        self.seed = sc.seed if seed is None else int(seed)
        ss = np.random.SeedSequence(self.seed)
        vehicle_ss, target_ss, sensor_ss, render_ss = ss.spawn(4)
        self.sensor_rng = np.random.default_rng(sensor_ss)
        self.render_rng = np.random.default_rng(render_ss)
        vseed = int(vehicle_ss.generate_state(1)[0])
        self._state = self.vehicle.reset(sc.initial, sc.wind, vseed)
        self.autopilot.reset(self._state, self.vehicle.trim_controls(), sc.initial_mode)
        self.target.reset(np.random.default_rng(target_ss))
        if self.gimbal is not None:
            self.gimbal.reset(self._state.yaw)
        self._ticks = 0
        self._seq = 0
        self._next_frame = 1
        self.crashed = False
        return self._result([])

    def step(self, action: Any = None) -> StepResult:
        """One control period. ``action``: None (no command), a roll in radians, an
        ``AttitudeTarget``/mapping with roll_rad (pitch_rad, throttle optional) or a tuple
        (roll, pitch, throttle). It is sent as a GUIDED attitude target at the start of the
        period (obeyed only in GUIDED, like a SET_ATTITUDE_TARGET)."""
        if action is not None:
            roll, pitch, throttle = _parse_action(action)
            self.autopilot.set_attitude_target(self.time_s, roll, pitch, throttle)
        frames: list[Frame] = []
        for _ in range(self.scenario.rates.ticks_per_step):
            frames.extend(self.tick())
            if self.crashed:
                break
        return self._result(frames)

    def tick(self) -> list[Frame]:
        """Exactly one autopilot period: controls, physics substeps, frames due in the period."""
        state = self.vehicle_state()
        controls = self.autopilot.update(self.time_s, state, self.dt)
        self._state = self.vehicle.advance(controls, self.dt)
        self._ticks += 1
        if self.gimbal is not None:
            self.gimbal.advance(self.dt, self._state)
        if self._state.altitude_m <= 0.0:
            self.crashed = True
        frames = []
        period = 1.0 / self.camera.rate_hz
        while self.camera_kind != "none" and self._next_frame * period <= self.time_s + 1e-9:
            frames.append(self._capture())
            self._next_frame += 1
        return frames

    # ---- observers ----------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Sim time (== autopilot boot time) in seconds."""
        return self._ticks * self.dt

    def vehicle_state(self) -> VehicleState:
        """The latest vehicle state (time within one physics step of ``time_s``)."""
        assert self._state is not None
        return self._state

    def target_truth(self, time_s: float | None = None) -> TargetTruth:
        """The target truth at ``time_s`` (default now)."""
        return self.target.at(self.time_s if time_s is None else time_s)

    def wind_ned(self) -> np.ndarray:
        """The steady wind (air velocity, NED m/s) of the scenario."""
        return np.asarray(self.scenario.wind.velocity_ned, float)

    # ---- internals ----------------------------------------------------------------------------
    def _result(self, frames: list[Frame]) -> StepResult:
        state = self.vehicle_state()
        done = self.crashed or self.time_s >= self.scenario.duration_s - 1e-9
        ap = self.autopilot
        info = {
            "mode": ap.mode,
            "crashed": self.crashed,
            "targets_accepted": ap.targets_accepted,
            "targets_ignored": ap.targets_ignored,
            "targets_rejected": ap.targets_rejected,
        }
        return StepResult(self.time_s, state, frames, self.target_truth(), done, False, info)

    def camera_pose(self) -> Pose:
        """The pose frames are taken with now: the aircraft's, with the gimbal's attitude."""
        pose = self.vehicle_state().pose()
        return pose if self.gimbal is None else pose.with_gimbal(self.gimbal.attitude())

    def _capture(self) -> Frame:
        state = self.vehicle_state()
        pose = self.camera_pose()
        truth = self.target.at(state.time_s)
        seq = self._seq
        self._seq += 1
        if self.camera_kind == "model":
            return Frame(seq, state.time_s, pose, None, self.sample_detections(pose, truth))
        assert self.renderer is not None
        image = self.renderer.render(pose, truth.position_ne, truth.heading_rad, self.render_rng)
        return Frame(seq, state.time_s, pose, image, None)

    def sample_detections(self, pose: Pose, truth: TargetTruth) -> list[np.ndarray]:
        """Eq. (18): in the footprint, detected with 1 - P_miss, bearing + N(0, sigma^2)."""
        s = self.scenario.sensor
        target = truth.position_ne[None, :]
        u = self.sensor_rng.random()
        noise = self.sensor_rng.standard_normal(2)
        if not bool(self.camera.in_footprint(pose, target)[0]) or u < s.p_miss:
            return []
        angles, _ = self.camera.predicted_bearing(pose, target)
        return [angles[0] + s.bearing_sigma_rad * noise]


def _parse_action(action: Any) -> tuple[float, float | None, float | None]:
    if isinstance(action, AttitudeTarget):
        return action.roll_rad, action.pitch_rad, action.throttle
    if isinstance(action, dict):
        return float(action["roll_rad"]), action.get("pitch_rad"), action.get("throttle")
    if isinstance(action, tuple | list):
        vals = list(action) + [None] * (3 - len(action))
        return float(vals[0]), vals[1], vals[2]
    return float(action), None, None
