"""The bundled inner-loop autopilot: ArduPlane-like modes over roll, yaw, pitch and speed loops.

Loops (run at ``autopilot_hz``, 50 Hz by default; gains scaled by (V_cruise / V)^2 for the dynamic
pressure):
- roll hold: aileron = PID on the roll error, the roll target slewed at ``roll_rate_limit``;
- turn coordination and yaw damping: rudder on the yaw-rate error against the coordinated-turn
  rate g sin(phi) cos(theta) / V, on sideslip, and integral of the lateral specific force (the
  "ball": zero in a coordinated turn, where the heading rate is g tan(phi) / V);
- altitude hold: altitude error -> climb-rate demand (limited) -> pitch target (PI on the climb
  error + path-angle feedforward + turn feedforward) -> elevator (PI on pitch, pitch-rate damping);
- airspeed hold: throttle = trim + PI on the airspeed error + climb-demand feedforward (TECS-like
  energy split: pitch for height, throttle for total energy).

Modes use ArduPlane's numbers. LOITER / CIRCLE / RTL orbit a centre at a radius (vector-field
course guidance with a bank feedforward); GUIDED flies the companion's attitude target (roll;
pitch and throttle optional) and, ``guided_timeout_s`` after the last target, loiters where it is,
as ArduPlane does (it stays in GUIDED and obeys new targets again). The autopilot sees the vehicle
only through ``VehicleState`` and commands it only through ``Controls``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightsim.vehicle import G_MPS2, Controls, VehicleState

MANUAL = 0
CIRCLE = 1
STABILIZE = 2
FBWA = 5
AUTO = 10
RTL = 11
LOITER = 12
GUIDED = 15
MODE_NAMES = {
    MANUAL: "MANUAL",
    CIRCLE: "CIRCLE",
    STABILIZE: "STABILIZE",
    FBWA: "FBWA",
    AUTO: "AUTO",
    RTL: "RTL",
    LOITER: "LOITER",
    GUIDED: "GUIDED",
}
SUPPORTED_MODES = (CIRCLE, STABILIZE, FBWA, RTL, LOITER, GUIDED)  # MANUAL/AUTO: no RC, no mission


def mode_number(name_or_number: str | int) -> int:
    """ArduPlane mode number of a name (``"LOITER"``) or number; ValueError if unknown."""
    if isinstance(name_or_number, int):
        if name_or_number in MODE_NAMES:
            return name_or_number
    else:
        for number, name in MODE_NAMES.items():
            if name == str(name_or_number).upper():
                return number
    raise ValueError(f"unknown mode {name_or_number!r}")


@dataclass(frozen=True)
class AutopilotParams:
    """Limits and mode settings (the scenario's ``[autopilot]`` table; degrees converted)."""

    cruise_airspeed_mps: float = 20.0
    airspeed_min_mps: float = 14.0  # ArduPlane AIRSPEED_MIN: the range DO_CHANGE_SPEED accepts
    airspeed_max_mps: float = 25.0  # ArduPlane AIRSPEED_MAX
    roll_limit_rad: float = math.radians(45.0)
    roll_rate_limit_rps: float = math.radians(120.0)
    pitch_limit_rad: float = math.radians(20.0)
    climb_rate_max_mps: float = 3.0
    loiter_radius_m: float = 100.0
    loiter_direction: int = 1  # +1 clockwise seen from above (ArduPlane's default), -1 counter
    guided_timeout_s: float = 3.0
    rtl_altitude_m: float = 150.0


@dataclass(frozen=True)
class Loiter:
    """An orbit: centre (north, east) m, radius m, altitude m above ground, direction +1 cw."""

    center_ne: tuple[float, float]
    radius_m: float
    altitude_m: float
    direction: int = 1


@dataclass(frozen=True)
class AttitudeTarget:
    """A GUIDED attitude target as the companion sends it (SET_ATTITUDE_TARGET)."""

    time_s: float
    roll_rad: float
    pitch_rad: float | None = None
    throttle: float | None = None


@dataclass(frozen=True)
class Demands:
    """What the navigation layer asks of the inner loops for one period (for logs and tests)."""

    roll_rad: float
    altitude_m: float
    airspeed_mps: float
    pitch_rad: float | None = None
    throttle: float | None = None


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def wrap(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Autopilot:
    """ArduPlane-like autopilot: modes -> demands -> surface and throttle commands."""

    # inner-loop gains in normalised surface units per SI unit at the cruise airspeed
    K_ROLL_P = 3.5
    K_ROLL_I = 1.5
    K_ROLL_D = 0.4
    ROLL_I_BAND_RAD = math.radians(5.0)
    K_YAW_R = 0.6
    K_YAW_BETA = 1.0
    K_YAW_AY_I = 0.2  # lateral-acceleration integrator: a coordinated turn has the ball centred
    K_PITCH_P = 1.6
    K_PITCH_I = 0.8
    K_PITCH_Q = 0.35
    K_ALT = 0.3  # 1/s: altitude error -> climb demand
    K_CLIMB_P = 0.05  # rad per m/s of climb error
    K_CLIMB_I = 0.03
    K_TURN_FF = 0.12  # rad of extra pitch per unit of (1/cos(phi) - 1)
    K_SPEED_P = 0.15  # throttle per m/s
    K_SPEED_I = 0.02
    K_THR_CLIMB = 0.06  # throttle per m/s of climb demand
    SPEED_ACCEL_MPS2 = 1.0  # airspeed demand slew rate
    K_SPEED_FF = 0.03  # throttle per m/s of demand above cruise (the trim throttle's slope)
    K_COURSE = 1.4  # rad of roll per rad of course error
    K_ORBIT = 1.5  # vector-field gain (dimensionless)

    def __init__(self, params: AutopilotParams | None = None) -> None:
        self.params = params or AutopilotParams()
        self.mode = LOITER
        self.armed = True
        self.targets_accepted = 0
        self.targets_ignored = 0
        self.targets_rejected = 0
        self.mode_changes_rejected = 0
        self.loiter = Loiter((0.0, 0.0), self.params.loiter_radius_m, 150.0)
        self.last_demands: Demands | None = None
        self._target: AttitudeTarget | None = None
        self._guided_loiter = False
        self._airspeed_override: float | None = None
        self._state: VehicleState | None = None
        self._hold_alt = 150.0
        self._trim = Controls()
        self._reset_loops(None)

    # ---- commands (the MAVLink endpoint and the lockstep Simulation call these) ----------------
    def reset(self, state: VehicleState, trim: Controls, mode: int = LOITER) -> None:
        """Start over at ``state`` with the vehicle's trim; LOITER starts on the orbit, tangent to
        the current heading (centre one radius to the side of the turn)."""
        self._trim = trim
        self._state = state
        self.armed = True
        self._target = None
        self._guided_loiter = False
        self._airspeed_override = None
        self.targets_accepted = self.targets_ignored = self.targets_rejected = 0
        self.mode_changes_rejected = 0
        self._hold_alt = state.altitude_m
        self._reset_loops(state)
        p = self.params
        lam = p.loiter_direction
        right = np.array([-math.sin(state.yaw), math.cos(state.yaw)])
        c = state.position_ned[:2] + lam * p.loiter_radius_m * right
        self.loiter = Loiter((float(c[0]), float(c[1])), p.loiter_radius_m, state.altitude_m, lam)
        self.mode = mode if mode in SUPPORTED_MODES else LOITER
        if self.mode != LOITER:
            self._enter(self.mode, state)

    def set_mode(self, mode: int) -> bool:
        """Switch mode (ArduPlane numbers); False, and no change, for unknown/unsupported ones."""
        if mode not in SUPPORTED_MODES:
            self.mode_changes_rejected += 1
            return False
        if mode != self.mode:
            self.mode = mode
            self._airspeed_override = None  # as ArduPlane's Mode::enter
            if self._state is not None:
                self._enter(mode, self._state)
        return True

    @property
    def airspeed_target_mps(self) -> float:
        """The airspeed the navigation modes hold: cruise, or GUIDED's DO_CHANGE_SPEED value."""
        if self.mode == GUIDED and self._airspeed_override is not None:
            return self._airspeed_override
        return self.params.cruise_airspeed_mps

    def set_airspeed(self, airspeed_mps: float | None) -> bool:
        """MAV_CMD_DO_CHANGE_SPEED (airspeed): hold ``airspeed_mps`` in GUIDED until the next
        mode change (ArduPlane clears it on every mode entry); None goes back to cruise. False,
        and no change, outside [airspeed_min_mps, airspeed_max_mps] (ArduPlane refuses those)."""
        if airspeed_mps is None:
            self._airspeed_override = None
            return True
        p = self.params
        v = float(airspeed_mps)
        if not (math.isfinite(v) and p.airspeed_min_mps <= v <= p.airspeed_max_mps):
            return False
        self._airspeed_override = v
        return True

    def arm(self, armed: bool) -> bool:
        """Arm or disarm (disarmed: throttle 0, the surfaces keep flying the demands)."""
        self.armed = bool(armed)
        return True

    def set_attitude_target(
        self,
        time_s: float,
        roll_rad: float,
        pitch_rad: float | None = None,
        throttle: float | None = None,
    ) -> bool:
        """Accept a GUIDED attitude target at sim time ``time_s``; True if it will be flown.

        Ignored (False) outside GUIDED; rejected (False) when a value is non-finite or absurd
        (|roll| or |pitch| > 90 deg, throttle outside 0..1). Roll and pitch beyond the limits
        are clipped to them.
        """
        values = [time_s, roll_rad] + [v for v in (pitch_rad, throttle) if v is not None]
        try:
            finite = all(math.isfinite(float(v)) for v in values)
        except (TypeError, ValueError):
            finite = False
        if (
            not finite
            or abs(roll_rad) > math.pi / 2
            or (pitch_rad is not None and abs(pitch_rad) > math.pi / 2)
            or (throttle is not None and not 0.0 <= throttle <= 1.0)
        ):
            self.targets_rejected += 1
            return False
        if self.mode != GUIDED:
            self.targets_ignored += 1
            return False
        self._target = AttitudeTarget(
            float(time_s),
            float(roll_rad),
            None if pitch_rad is None else float(pitch_rad),
            None if throttle is None else float(throttle),
        )
        self._guided_loiter = False
        self.targets_accepted += 1
        return True

    def set_loiter(
        self,
        center_ne: tuple[float, float] | np.ndarray,
        radius_m: float | None = None,
        altitude_m: float | None = None,
    ) -> None:
        """Set the orbit flown by LOITER (and by GUIDED once its target has timed out)."""
        c = np.asarray(center_ne, float).reshape(2)
        if not np.all(np.isfinite(c)):
            raise ValueError(f"loiter centre must be finite, got {c.tolist()}")
        radius = self.loiter.radius_m if radius_m is None else abs(float(radius_m))
        alt = self.loiter.altitude_m if altitude_m is None else float(altitude_m)
        self.loiter = Loiter((float(c[0]), float(c[1])), radius, alt, self.loiter.direction)

    def guided_target_active(self, time_s: float) -> bool:
        """True while the last GUIDED target is younger than ``guided_timeout_s``."""
        return (
            self.mode == GUIDED
            and self._target is not None
            and time_s - self._target.time_s < self.params.guided_timeout_s
        )

    # ---- the control loop ---------------------------------------------------------------------
    def update(self, time_s: float, state: VehicleState, dt: float) -> Controls:
        """One autopilot period at sim time ``time_s``: navigation demands, then inner loops."""
        self._state = state
        d = self._navigate(time_s, state)
        self.last_demands = d
        return self._inner(state, d, dt)

    # ---- internals ----------------------------------------------------------------------------
    def _reset_loops(self, state: VehicleState | None) -> None:
        self._roll_sp = 0.0 if state is None else state.roll
        self._i_roll = 0.0
        self._i_pitch = 0.0
        self._i_climb = 0.0 if state is None else state.pitch
        self._i_speed = 0.0
        self._speed_sp = None if state is None else state.airspeed_mps
        self._i_ay = 0.0

    def _enter(self, mode: int, state: VehicleState) -> None:
        p = self.params
        here = (float(state.position_ned[0]), float(state.position_ned[1]))
        if mode in (LOITER, CIRCLE):
            self.loiter = Loiter(here, p.loiter_radius_m, state.altitude_m, p.loiter_direction)
        elif mode == RTL:
            self.loiter = Loiter(
                (0.0, 0.0), p.loiter_radius_m, p.rtl_altitude_m, p.loiter_direction
            )
        elif mode == GUIDED:
            self._target = None
            self._guided_loiter = True
            self.loiter = Loiter(here, p.loiter_radius_m, state.altitude_m, p.loiter_direction)
        self._hold_alt = state.altitude_m

    def _navigate(self, time_s: float, s: VehicleState) -> Demands:
        p = self.params
        if self.mode == GUIDED:
            if self.guided_target_active(time_s):
                t = self._target
                assert t is not None
                return Demands(
                    t.roll_rad,
                    self.loiter.altitude_m,
                    self.airspeed_target_mps,
                    t.pitch_rad,
                    t.throttle,
                )
            if not self._guided_loiter:
                # timed out: loiter where it is, as ArduPlane does
                here = (float(s.position_ned[0]), float(s.position_ned[1]))
                lo = self.loiter
                self.loiter = Loiter(here, lo.radius_m, lo.altitude_m, lo.direction)
                self._guided_loiter = True
            return self._orbit(s)
        if self.mode in (LOITER, CIRCLE, RTL):
            return self._orbit(s)
        return Demands(0.0, self._hold_alt, p.cruise_airspeed_mps)  # STABILIZE, FBWA

    def _orbit(self, s: VehicleState) -> Demands:
        lo = self.loiter
        rel = s.position_ned[:2] - np.asarray(lo.center_ne)
        dist = float(math.hypot(rel[0], rel[1]))
        lam = lo.direction
        radius = max(lo.radius_m, 1.0)
        gamma = math.atan2(rel[1], rel[0])
        chi_d = gamma + lam * (math.pi / 2 + math.atan(self.K_ORBIT * (dist - radius) / radius))
        err = wrap(chi_d - s.course_rad)
        vg = max(s.groundspeed_mps, 1.0)
        ff = lam * math.atan(vg * vg / (G_MPS2 * radius)) if abs(dist - radius) < radius else 0.0
        roll = ff + self.K_COURSE * err
        return Demands(roll, lo.altitude_m, self.airspeed_target_mps)

    def _inner(self, s: VehicleState, d: Demands, dt: float) -> Controls:
        p = self.params
        v = max(s.airspeed_mps, 5.0)
        scale = float(_clip((p.cruise_airspeed_mps / v) ** 2, 0.5, 2.0))

        # roll: slewed target, PID with rate damping
        target = float(_clip(d.roll_rad, -p.roll_limit_rad, p.roll_limit_rad))
        step = p.roll_rate_limit_rps * dt
        self._roll_sp += float(_clip(target - self._roll_sp, -step, step))
        e_roll = self._roll_sp - s.roll
        if abs(e_roll) < self.ROLL_I_BAND_RAD:  # integrate near the target only (no windup)
            self._i_roll = _clip(self._i_roll + self.K_ROLL_I * e_roll * dt, -0.3, 0.3)
        aileron = scale * (self.K_ROLL_P * e_roll - self.K_ROLL_D * s.p) + self._i_roll

        # yaw: coordinated-turn yaw rate and sideslip (rudder + yaws the nose left)
        r_ref = G_MPS2 * math.sin(s.roll) * math.cos(s.pitch) / v
        self._i_ay = _clip(self._i_ay + self.K_YAW_AY_I * s.lateral_accel_mps2 * dt, -0.3, 0.3)
        rudder = scale * (self.K_YAW_R * (s.r - r_ref) - self.K_YAW_BETA * s.beta_rad) + self._i_ay

        # pitch: from altitude (climb demand) unless GUIDED gives a pitch
        cos_roll = max(math.cos(s.roll), 0.3)
        if d.pitch_rad is not None:
            climb_demand = 0.0
            pitch_sp = d.pitch_rad
        else:
            climb_demand = float(
                _clip(
                    self.K_ALT * (d.altitude_m - s.altitude_m),
                    -p.climb_rate_max_mps,
                    p.climb_rate_max_mps,
                )
            )
            e_climb = climb_demand - s.climb_rate_mps
            self._i_climb = float(
                _clip(
                    self._i_climb + self.K_CLIMB_I * e_climb * dt,
                    -p.pitch_limit_rad,
                    p.pitch_limit_rad,
                )
            )
            pitch_sp = (
                self._i_climb
                + self.K_CLIMB_P * e_climb
                + math.atan(climb_demand / v)
                + self.K_TURN_FF * (1.0 / cos_roll - 1.0)
            )
        pitch_sp = float(_clip(pitch_sp, -p.pitch_limit_rad, p.pitch_limit_rad))
        e_pitch = pitch_sp - s.pitch
        self._i_pitch = float(_clip(self._i_pitch + self.K_PITCH_I * e_pitch * dt, -0.5, 0.5))
        q_ref = G_MPS2 * math.sin(s.roll) * math.tan(s.roll) / v
        elevator = self._trim.elevator - (
            scale * (self.K_PITCH_P * e_pitch - self.K_PITCH_Q * (s.q - q_ref)) + self._i_pitch
        )

        # throttle: airspeed PI + climb feedforward, or the GUIDED throttle
        if d.throttle is not None:
            throttle = d.throttle
        else:
            # the demand slews at SPEED_ACCEL (TECS limits its rate too), and the integrator
            # holds while the throttle is saturated toward the error (no windup, no overshoot)
            sp = s.airspeed_mps if self._speed_sp is None else self._speed_sp
            step = self.SPEED_ACCEL_MPS2 * dt
            self._speed_sp = sp + float(_clip(d.airspeed_mps - sp, -step, step))
            e_speed = self._speed_sp - s.airspeed_mps
            base = (
                self._trim.throttle
                + self.K_SPEED_FF * (self._speed_sp - p.cruise_airspeed_mps)
                + self.K_SPEED_P * e_speed
                + self.K_THR_CLIMB * climb_demand
            )
            unsaturated = 0.0 < base + self._i_speed < 1.0
            if unsaturated or (base + self._i_speed >= 1.0) == (e_speed < 0.0):
                self._i_speed = float(
                    _clip(self._i_speed + self.K_SPEED_I * e_speed * dt, -0.5, 0.5)
                )
            throttle = base + self._i_speed
        if not self.armed:
            throttle = 0.0
        return Controls(
            float(_clip(aileron, -1.0, 1.0)),
            float(_clip(elevator, -1.0, 1.0)),
            float(_clip(rudder, -1.0, 1.0)),
            float(_clip(throttle, 0.0, 1.0)),
        )
