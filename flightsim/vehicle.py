"""The vehicle interface shared by every flight-dynamics backend, and the kinematic backend.

As in ArduPilot SITL (``libraries/SITL/SIM_*.cpp``), the autopilot talks to a vehicle only through
``Controls`` in and ``VehicleState`` out, so it flies the JSBSim aircraft and the paper's kinematic
coordinated-turn vehicle (eq. 17) the same way and never knows which one runs.

Conventions: NED world about home with flat ground at z = 0, FRD body, ZYX Euler angles in radians.
Normalised surface commands: aileron + rolls right, elevator + is trailing edge down (nose down),
rudder + yaws the nose left; throttle 0..1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from camera.geometry import Pose

G_MPS2 = 9.80665


@dataclass(frozen=True)
class Controls:
    """Actuator commands from the autopilot: surfaces normalised to -1..1, throttle 0..1."""

    aileron: float = 0.0
    elevator: float = 0.0
    rudder: float = 0.0
    throttle: float = 0.0


@dataclass(frozen=True, eq=False)
class VehicleState:
    """What the vehicle's sensors (an ideal AHRS + GPS + airspeed sensor) report at ``time_s``.

    time_s: sim time (== autopilot boot time) in seconds.
    position_ned: (3,) metres about home; altitude above the flat ground is -position_ned[2].
    velocity_ned: (3,) ground velocity in m/s (down positive).
    roll, pitch, yaw: attitude of body FRD relative to NED, radians (yaw 0 = north, + toward east).
    p, q, r: body angular rates in rad/s.
    airspeed_mps: true airspeed; groundspeed_mps: horizontal ground speed;
    climb_rate_mps: -velocity_ned[2] (up positive); throttle: applied throttle 0..1.
    alpha_rad, beta_rad: angle of attack and sideslip (0 for the kinematic vehicle).
    lateral_accel_mps2: body-y specific force (the turn coordinator's "ball"; 0 when coordinated).
    """

    time_s: float
    position_ned: np.ndarray
    velocity_ned: np.ndarray
    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float
    airspeed_mps: float
    groundspeed_mps: float
    climb_rate_mps: float
    throttle: float
    alpha_rad: float = 0.0
    beta_rad: float = 0.0
    lateral_accel_mps2: float = 0.0

    @property
    def altitude_m(self) -> float:
        """Height above the flat ground."""
        return -float(self.position_ned[2])

    @property
    def course_rad(self) -> float:
        """Ground-track direction (rad from north toward east); the heading when not moving."""
        vn, ve = float(self.velocity_ned[0]), float(self.velocity_ned[1])
        if vn * vn + ve * ve < 0.25:
            return self.yaw
        return math.atan2(ve, vn)

    def pose(self) -> Pose:
        """The camera-geometry pose of this state."""
        return Pose(self.position_ned, self.roll, self.pitch, self.yaw)

    def to_dict(self) -> dict[str, float | list[float]]:
        """JSON-ready record (SI units, radians)."""
        return {
            "time_s": self.time_s,
            "position_ned": [float(x) for x in self.position_ned],
            "velocity_ned": [float(x) for x in self.velocity_ned],
            "roll": self.roll,
            "pitch": self.pitch,
            "yaw": self.yaw,
            "p": self.p,
            "q": self.q,
            "r": self.r,
            "airspeed_mps": self.airspeed_mps,
            "groundspeed_mps": self.groundspeed_mps,
            "climb_rate_mps": self.climb_rate_mps,
            "throttle": self.throttle,
            "alpha_rad": self.alpha_rad,
            "beta_rad": self.beta_rad,
            "lateral_accel_mps2": self.lateral_accel_mps2,
        }


@dataclass(frozen=True)
class InitialState:
    """Where a vehicle starts: airborne, wings level, at ``airspeed_mps`` along ``heading_rad``."""

    north_m: float = 0.0
    east_m: float = 0.0
    altitude_m: float = 150.0
    heading_rad: float = 0.0
    airspeed_mps: float = 20.0


@dataclass(frozen=True)
class Wind:
    """Steady wind (the velocity of the air, NED m/s) plus optional turbulence (JSBSim only)."""

    velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence: str = "none"  # none | light | moderate | severe


class Vehicle(Protocol):
    """A flight-dynamics backend: reset to an initial state, advance under controls, report."""

    def reset(self, initial: InitialState, wind: Wind, seed: int) -> VehicleState:
        """Start over at ``initial`` (time 0) and return the first state."""
        ...

    def advance(self, controls: Controls, dt: float) -> VehicleState:
        """Hold ``controls`` for ``dt`` seconds (physics substeps inside) and return the state."""
        ...

    def state(self) -> VehicleState:
        """The current state."""
        ...

    def trim_controls(self) -> Controls:
        """Controls that hold the initial straight and level flight (autopilot integrator seeds)."""
        ...


@dataclass
class KinematicParams:
    """Kinematic vehicle constants: eq. (17) speed, and the roll response to aileron.

    The roll rate follows ``tau * dp/dt = roll_rate_max * aileron - p`` (first-order, like the
    roll-subsidence mode of a real airframe), heading follows the coordinated turn
    ``dpsi/dt = g tan(phi) / V``; altitude and airspeed stay constant (elevator, rudder and
    throttle are accepted and ignored, as in the paper's model).
    """

    roll_rate_max_rps: float = 1.5
    roll_tau_s: float = 0.07
    substep_hz: float = 120.0


@dataclass
class KinematicVehicle:
    """The paper's constant-speed, constant-altitude coordinated-turn vehicle (eq. 17)."""

    params: KinematicParams = field(default_factory=KinematicParams)

    def __post_init__(self) -> None:
        self._t = 0.0
        self._ne = np.zeros(2)
        self._alt = 150.0
        self._psi = 0.0
        self._phi = 0.0
        self._p = 0.0
        self._v = 20.0
        self._wind = np.zeros(3)
        self._throttle = 0.0

    def reset(self, initial: InitialState, wind: Wind, seed: int = 0) -> VehicleState:
        self._t = 0.0
        self._ne = np.array([initial.north_m, initial.east_m], float)
        self._alt = float(initial.altitude_m)
        self._psi = float(initial.heading_rad)
        self._phi = 0.0
        self._p = 0.0
        self._v = float(initial.airspeed_mps)
        self._wind = np.asarray(wind.velocity_ned, float)
        self._throttle = 0.5
        return self.state()

    def trim_controls(self) -> Controls:
        return Controls(0.0, 0.0, 0.0, 0.5)

    def advance(self, controls: Controls, dt: float) -> VehicleState:
        pr = self.params
        n = max(1, round(dt * pr.substep_hz))
        h = dt / n
        a = float(np.clip(controls.aileron, -1.0, 1.0))
        self._throttle = float(np.clip(controls.throttle, 0.0, 1.0))
        decay = math.exp(-h / pr.roll_tau_s)
        n_pos, e_pos = float(self._ne[0]), float(self._ne[1])
        wn, we = float(self._wind[0]), float(self._wind[1])
        for _ in range(n):
            p_ss = pr.roll_rate_max_rps * a
            p_new = p_ss + (self._p - p_ss) * decay
            # exact integral of the first-order roll rate over the substep
            self._phi += p_ss * h + (self._p - p_ss) * pr.roll_tau_s * (1.0 - decay)
            self._phi = min(max(self._phi, -1.4), 1.4)
            self._p = p_new
            u = G_MPS2 * math.tan(self._phi) / self._v
            # eq. (17): circular arc at constant airspeed, then drift with the wind
            ang = u * h
            if abs(ang) < 1e-9:
                along, cross = self._v * h, self._v * h * ang / 2.0
            else:
                along = self._v / u * math.sin(ang)
                cross = self._v / u * (1.0 - math.cos(ang))
            c, s = math.cos(self._psi), math.sin(self._psi)
            n_pos += along * c - cross * s + wn * h
            e_pos += along * s + cross * c + we * h
            self._psi = (self._psi + ang + math.pi) % (2.0 * math.pi) - math.pi
            self._t += h
        self._ne = np.array([n_pos, e_pos])
        return self.state()

    def state(self) -> VehicleState:
        air = self._v * np.array([math.cos(self._psi), math.sin(self._psi), 0.0])
        vel = air + np.array([self._wind[0], self._wind[1], 0.0])
        u = G_MPS2 * math.tan(self._phi) / self._v
        return VehicleState(
            time_s=self._t,
            position_ned=np.array([self._ne[0], self._ne[1], -self._alt]),
            velocity_ned=vel,
            roll=self._phi,
            pitch=0.0,
            yaw=self._psi,
            p=self._p,
            q=u * math.sin(self._phi),
            r=u * math.cos(self._phi),
            airspeed_mps=self._v,
            groundspeed_mps=float(math.hypot(vel[0], vel[1])),
            climb_rate_mps=0.0,
            throttle=self._throttle,
        )
