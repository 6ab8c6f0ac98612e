"""Sensor-platform motion: the constant-speed, constant-altitude coordinated turn of eq. (17).

Sign convention (NED world, FRD body): yaw ``psi`` is the heading measured from north toward east,
so a positive turn rate ``u = dpsi/dt`` is a right turn (clockwise seen from above). Positive roll
is right wing down. A coordinated right turn banks right, hence ``phi = atan(V u / g)``.

The paper writes ``phi = -atan(V u / g)`` because its plane frame has ``y`` to the left and its roll
positive left-wing-down; it is the same physics: the aircraft banks into the turn, so a camera
fixed straight down looks toward the *outside* of the turn (``tests/planning`` checks both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G_MPS2 = 9.8  # Table 2


@dataclass(frozen=True)
class PlatformState:
    """Planar aircraft state: position (north, east) in metres, heading in radians; ``gimbal``
    the camera gimbal's (pitch from the horizon, yaw from the heading) in radians at plan time
    (None: not known, a gimbal model starts at its look-at angles)."""

    north_m: float
    east_m: float
    yaw: float
    speed_mps: float = 20.0
    altitude_m: float = 150.0
    gimbal: tuple[float, float] | None = None


def bank_angle(speed_mps: float, turn_rate: np.ndarray | float, g: float = G_MPS2) -> np.ndarray:
    """Coordinated-turn roll (rad, right wing down positive) for turn rate ``u`` (rad/s)."""
    return np.arctan(speed_mps * np.asarray(turn_rate, float) / g)


def turn_rate_for_bank(speed_mps: float, roll: np.ndarray | float, g: float = G_MPS2) -> np.ndarray:
    """Inverse of :func:`bank_angle`: the turn rate of a coordinated turn at ``roll``."""
    return g * np.tan(np.asarray(roll, float)) / speed_mps


def arc_step(
    north: np.ndarray, east: np.ndarray, yaw: np.ndarray, u: np.ndarray, speed: float, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance positions and headings (broadcast arrays) by ``dt`` along eq. (17)'s circular arc.

    The along/cross-track displacement is ``(V/u) sin(u dt)`` and ``(V/u)(1 - cos(u dt))``
    (its ``u -> 0`` limit ``V dt`` straight ahead), rotated from the heading frame into NED.
    """
    u = np.asarray(u, float)
    a = u * dt
    small = np.abs(a) < 1e-9
    safe_u = np.where(small, 1.0, u)
    along = np.where(small, speed * dt * (1.0 - a * a / 6.0), speed / safe_u * np.sin(a))
    cross = np.where(small, speed * dt * a / 2.0, speed / safe_u * (1.0 - np.cos(a)))
    c, s = np.cos(yaw), np.sin(yaw)
    return north + along * c - cross * s, east + along * s + cross * c, yaw + a


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a, float) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class Rollout:
    """Future platform states after each step: arrays (C, T) for C control sequences of T steps.

    ``roll`` is the bank held during the step that ends at that state (the attitude the camera
    has when it looks at the end of the step). ``gimbal_pitch`` and ``gimbal_yaw`` (C, T), when
    set, are the camera gimbal's attitude there (pitch from the horizon, yaw from the heading,
    radians: ``planning.gimbal_model``); None: the camera on its fixed mount.
    """

    north: np.ndarray
    east: np.ndarray
    yaw: np.ndarray
    roll: np.ndarray
    altitude_m: float
    gimbal_pitch: np.ndarray | None = None
    gimbal_yaw: np.ndarray | None = None


class CoordinatedTurn:
    """Eq. (17) platform model with bounded turn rate ``|u| <= u_max``."""

    def __init__(self, u_max: float = 0.2, g: float = G_MPS2) -> None:
        if not u_max > 0.0:
            raise ValueError(f"u_max must be > 0, got {u_max}")
        self.u_max = float(u_max)
        self.g = float(g)

    def clip(self, u: np.ndarray | float) -> np.ndarray:
        """Turn rate limited to [-u_max, u_max]."""
        return np.clip(np.asarray(u, float), -self.u_max, self.u_max)

    def step(self, state: PlatformState, u: float, dt: float) -> PlatformState:
        """One step of eq. (17) with the (clipped) turn rate ``u`` held for ``dt`` seconds."""
        u = float(self.clip(u))
        n, e, y = arc_step(
            np.float64(state.north_m), np.float64(state.east_m), state.yaw, u, state.speed_mps, dt
        )
        return PlatformState(
            float(n), float(e), float(wrap_angle(y)), state.speed_mps, state.altitude_m
        )

    def roll(self, state: PlatformState, u: np.ndarray | float) -> np.ndarray:
        """Bank angle while turning at ``u`` (right wing down positive)."""
        return bank_angle(state.speed_mps, self.clip(u), self.g)

    def rollout(self, state: PlatformState, controls: np.ndarray, dt: float) -> Rollout:
        """States after each of T steps for every row of ``controls`` (C, T), vectorised."""
        u = self.clip(np.atleast_2d(np.asarray(controls, float)))
        c, t = u.shape
        north = np.empty((c, t))
        east = np.empty((c, t))
        yaw = np.empty((c, t))
        n = np.full(c, float(state.north_m))
        e = np.full(c, float(state.east_m))
        y = np.full(c, float(state.yaw))
        for k in range(t):
            n, e, y = arc_step(n, e, y, u[:, k], state.speed_mps, dt)
            north[:, k], east[:, k], yaw[:, k] = n, e, y
        return Rollout(
            north, east, wrap_angle(yaw), bank_angle(state.speed_mps, u, self.g), state.altitude_m
        )
