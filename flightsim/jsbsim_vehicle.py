"""The JSBSim flight-dynamics backend: our own aircraft from ``configs/aircraft/<name>/``.

JSBSim is loaded with ``root_dir`` = the repository's ``configs`` directory and the aircraft path
``aircraft``, so JSBSim's bundled aircraft are never used. It runs at ``jsbsim_hz`` (120 Hz by
default) with output and console chatter off. The backend applies first-order servo (0.05 s) and
motor (0.2 s) lags to the commands at every JSBSim step, and starts each flight trimmed straight and
level (a Newton search on angle of attack, elevator and throttle that zeroes JSBSim's body
accelerations), so a scenario starts airborne without a transient.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from flightsim.vehicle import G_MPS2, Controls, InitialState, VehicleState, Wind
from infotrack.bundled import CONFIGS_DIR
from infotrack.config import ConfigError
from infotrack.geodesy import Home, geodetic_to_ned, ned_to_geodetic

FT = 0.3048
SERVO_TAU_S = 0.05
MOTOR_TAU_S = 0.2
# stall margins of infotrack_uav (its lift peaks at alpha 0.42 rad; CL_max 1.63 -> 12 m/s at 8 kg)
STALL_ALPHA_RAD = 0.38
STALL_SPEED_MPS = 12.0
# MIL-F-8785C (JSBSim turb-type 3): wind speed at 20 ft (m/s) and probability-of-exceedance index
TURBULENCE = {"light": (7.7, 3), "moderate": (15.4, 4), "severe": (23.1, 6)}


def aircraft_names(root: Path = CONFIGS_DIR) -> list[str]:
    """Aircraft available under ``root/aircraft`` (directories holding ``<name>/<name>.xml``)."""
    base = root / "aircraft"
    if not base.is_dir():
        return []
    return sorted(p.name for p in base.iterdir() if (p / f"{p.name}.xml").is_file())


class JSBSimVehicle:
    """A JSBSim aircraft behind the ``flightsim.vehicle.Vehicle`` interface."""

    def __init__(
        self,
        aircraft: str,
        home: Home,
        jsbsim_hz: float = 120.0,
        root: Path = CONFIGS_DIR,
    ) -> None:
        import jsbsim

        if aircraft not in aircraft_names(root):
            raise ConfigError(
                f"key 'aircraft.model': no aircraft {aircraft!r} in {root / 'aircraft'} "
                f"(available: {', '.join(aircraft_names(root)) or 'none'})"
            )
        jsbsim.FGJSBBase().debug_lvl = 0
        fdm = jsbsim.FGFDMExec(root_dir=str(root), pm_root=None)
        fdm.set_debug_level(0)
        fdm.set_aircraft_path("aircraft")
        fdm.set_engine_path(f"aircraft/{aircraft}")
        fdm.set_systems_path(f"aircraft/{aircraft}")
        fdm.disable_output()
        if not fdm.load_model(aircraft):
            raise ConfigError(f"key 'aircraft.model': JSBSim could not load {aircraft!r}")
        self.fdm = fdm
        self.aircraft = aircraft
        self.home = home
        self.dt = 1.0 / float(jsbsim_hz)
        fdm.set_dt(self.dt)
        pm = fdm.get_property_manager()
        names = [
            "fcs/aileron-cmd-norm",
            "fcs/elevator-cmd-norm",
            "fcs/rudder-cmd-norm",
            "fcs/throttle-pos-norm",
            "position/lat-geod-deg",
            "position/long-gc-deg",
            "position/h-sl-meters",
            "velocities/v-north-fps",
            "velocities/v-east-fps",
            "velocities/v-down-fps",
            "attitude/phi-rad",
            "attitude/theta-rad",
            "attitude/psi-rad",
            "velocities/p-rad_sec",
            "velocities/q-rad_sec",
            "velocities/r-rad_sec",
            "velocities/vt-fps",
            "aero/alpha-rad",
            "aero/beta-rad",
            "accelerations/Ny",
        ]
        self._n = {name: pm.get_node(name, False) for name in names}
        missing = [k for k, v in self._n.items() if v is None]
        if missing:
            raise ConfigError(f"aircraft {aircraft!r}: JSBSim property missing: {missing[0]}")
        self._steps = 0
        self._t_target = 0.0
        self._cmd_nodes = [
            self._n[k]
            for k in (
                "fcs/aileron-cmd-norm",
                "fcs/elevator-cmd-norm",
                "fcs/rudder-cmd-norm",
                "fcs/throttle-pos-norm",
            )
        ]
        taus = (SERVO_TAU_S, SERVO_TAU_S, SERVO_TAU_S, MOTOR_TAU_S)
        self._decay = tuple(math.exp(-self.dt / tau) for tau in taus)
        self._wind_fps = (0.0, 0.0, 0.0)
        self._act = np.zeros(4)  # lagged aileron, elevator, rudder, throttle
        self._trim = Controls()

    # ---- Vehicle interface --------------------------------------------------------------------
    def reset(self, initial: InitialState, wind: Wind, seed: int = 0) -> VehicleState:
        fdm = self.fdm
        lat, lon, alt = ned_to_geodetic(
            np.array([initial.north_m, initial.east_m, -initial.altitude_m]), self.home
        )
        fdm["simulation/randomseed"] = float(seed % 2**31)
        fdm["ic/terrain-elevation-ft"] = self.home.alt_m / FT
        fdm["ic/lat-geod-deg"] = float(lat)
        fdm["ic/long-gc-deg"] = float(lon)
        fdm["ic/h-sl-ft"] = float(alt) / FT
        fdm["ic/phi-rad"] = 0.0
        fdm["ic/beta-rad"] = 0.0
        fdm["ic/p-rad_sec"] = 0.0
        fdm["ic/q-rad_sec"] = 0.0
        fdm["ic/r-rad_sec"] = 0.0
        fdm["ic/gamma-rad"] = 0.0
        vn, ve, vd = (float(v) / FT for v in wind.velocity_ned)
        self._wind_fps = (0.0, 0.0, 0.0)
        self._set_wind()  # trim in still air (a steady wind does not change the air-relative trim)
        fdm["ic/vt-fps"] = float(initial.airspeed_mps) / FT
        fdm["ic/psi-true-rad"] = float(initial.heading_rad)  # last: beta/gamma setters move psi
        if wind.turbulence in TURBULENCE:
            speed, severity = TURBULENCE[wind.turbulence]
            fdm["atmosphere/turb-type"] = 3
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = speed / FT
            fdm["atmosphere/turbulence/milspec/severity"] = severity
        else:
            fdm["atmosphere/turb-type"] = 0
            fdm["atmosphere/turbulence/milspec/severity"] = 0
        self._trim = self._trim_level(initial)
        t = self._trim
        self._act = np.array([t.aileron, t.elevator, t.rudder, t.throttle])
        self._write(self._act)
        # start with the ground velocity = trimmed air velocity + wind, then turn the wind on
        alpha = fdm["ic/alpha-rad"]
        v_air = float(initial.airspeed_mps) / FT
        c, s = math.cos(initial.heading_rad), math.sin(initial.heading_rad)
        ca, sa = math.cos(alpha), math.sin(alpha)
        # NED -> body for (roll 0, pitch alpha, yaw heading)
        w_fwd = c * vn + s * ve
        w_right = -s * vn + c * ve
        fdm["ic/u-fps"] = v_air * ca + ca * w_fwd - sa * vd
        fdm["ic/v-fps"] = w_right
        fdm["ic/w-fps"] = v_air * sa + sa * w_fwd + ca * vd
        fdm.run_ic()
        self._wind_fps = (vn, ve, vd)
        self._set_wind()
        self._steps = 0
        self._t_target = 0.0
        # JSBSim's air data refresh at the first step; report the trimmed values at time 0
        return dataclasses.replace(
            self.state(), airspeed_mps=float(initial.airspeed_mps), alpha_rad=alpha, beta_rad=0.0
        )

    def trim_controls(self) -> Controls:
        return self._trim

    def advance(self, controls: Controls, dt: float) -> VehicleState:
        cmd = (
            min(max(float(controls.aileron), -1.0), 1.0),
            min(max(float(controls.elevator), -1.0), 1.0),
            min(max(float(controls.rudder), -1.0), 1.0),
            min(max(float(controls.throttle), 0.0), 1.0),
        )
        # 120 Hz physics under a 50 Hz autopilot: 2 or 3 JSBSim steps per call, so that the
        # physics time never lags the requested time by more than one JSBSim step
        self._t_target += float(dt)
        n = max(0, math.floor((self._t_target - self._steps * self.dt) / self.dt + 1e-6))
        act = [float(a) for a in self._act]
        decay = self._decay
        nodes = self._cmd_nodes
        run = self.fdm.run
        for _ in range(n):
            for i in range(4):  # first-order servo / motor lag, exact for a held command
                act[i] = cmd[i] + (act[i] - cmd[i]) * decay[i]
                nodes[i].set_double_value(act[i])
            run()
        self._act = np.array(act)
        self._steps += n
        return self.state()

    def state(self) -> VehicleState:
        """The state at the physics time (within one JSBSim step of the requested time)."""
        g = {k: v.get_double_value() for k, v in self._n.items()}
        pos = geodetic_to_ned(
            g["position/lat-geod-deg"],
            g["position/long-gc-deg"],
            g["position/h-sl-meters"],
            self.home,
        )
        vel = FT * np.array(
            [g["velocities/v-north-fps"], g["velocities/v-east-fps"], g["velocities/v-down-fps"]]
        )
        return VehicleState(
            time_s=self._steps * self.dt,
            position_ned=pos,
            velocity_ned=vel,
            roll=g["attitude/phi-rad"],
            pitch=g["attitude/theta-rad"],
            yaw=(g["attitude/psi-rad"] + math.pi) % (2.0 * math.pi) - math.pi,
            p=g["velocities/p-rad_sec"],
            q=g["velocities/q-rad_sec"],
            r=g["velocities/r-rad_sec"],
            airspeed_mps=FT * g["velocities/vt-fps"],
            groundspeed_mps=float(math.hypot(vel[0], vel[1])),
            climb_rate_mps=-float(vel[2]),
            throttle=float(self._act[3]),
            alpha_rad=g["aero/alpha-rad"],
            beta_rad=g["aero/beta-rad"],
            lateral_accel_mps2=G_MPS2 * g["accelerations/Ny"],
        )

    # ---- internals ----------------------------------------------------------------------------
    def _write(self, act: np.ndarray) -> None:
        n = self._n
        n["fcs/aileron-cmd-norm"].set_double_value(float(act[0]))
        n["fcs/elevator-cmd-norm"].set_double_value(float(act[1]))
        n["fcs/rudder-cmd-norm"].set_double_value(float(act[2]))
        n["fcs/throttle-pos-norm"].set_double_value(float(act[3]))

    def _set_wind(self) -> None:
        vn, ve, vd = self._wind_fps
        self.fdm["atmosphere/wind-north-fps"] = vn
        self.fdm["atmosphere/wind-east-fps"] = ve
        self.fdm["atmosphere/wind-down-fps"] = vd

    def _residual(self, x: np.ndarray) -> np.ndarray:
        fdm = self.fdm
        alpha, elevator, throttle = (float(v) for v in x)
        fdm["ic/alpha-rad"] = alpha
        self._write(np.array([0.0, elevator, 0.0, throttle]))
        fdm.run_ic()
        return np.array(
            [
                FT * fdm["accelerations/udot-ft_sec2"],
                FT * fdm["accelerations/wdot-ft_sec2"],
                fdm["accelerations/qdot-rad_sec2"],
            ]
        )

    def _trim_level(self, initial: InitialState) -> Controls:
        """Wings-level, zero-climb trim: Newton on (alpha, elevator, throttle)."""
        x = np.array([0.08, 0.0, 0.4])
        for _ in range(12):
            f0 = self._residual(x)
            if np.max(np.abs(f0)) < 1e-4:
                break
            jac = np.empty((3, 3))
            for j, h in enumerate((1e-4, 1e-4, 1e-4)):
                xp = x.copy()
                xp[j] += h
                jac[:, j] = (self._residual(xp) - f0) / h
            try:
                step = np.linalg.solve(jac, -f0)
            except np.linalg.LinAlgError:
                break
            x = x + np.clip(step, -0.2, 0.2)
            x[1] = np.clip(x[1], -1.0, 1.0)
            x[2] = np.clip(x[2], 0.0, 1.0)
        f = self._residual(x)
        if np.max(np.abs(f)) > 0.05 or x[0] > STALL_ALPHA_RAD:
            raise ConfigError(
                f"key 'initial.airspeed_mps': aircraft {self.aircraft!r} cannot fly level at "
                f"{initial.airspeed_mps:g} m/s (trim: alpha {math.degrees(x[0]):.1f} deg, "
                f"elevator {x[1]:.2f}, throttle {x[2]:.2f})"
            )
        self.fdm["ic/alpha-rad"] = float(x[0])
        return Controls(0.0, float(x[1]), 0.0, float(x[2]))
