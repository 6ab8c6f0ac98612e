"""The planner's candidates: held turn-rate sequences and the camera poses along their rollouts.

``candidate_controls`` enumerates the ``N_u ** ceil(T / N_c)`` sequences of the receding-horizon
search (``planning.rhc``); the platform's ``Rollout`` (``planning.platform``) flies them, and
``poses_of`` turns a rollout into the camera poses the scoring (``planning.scoring``) observes
from. Kept apart so both the planner and the scoring share one definition. Pure array code.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from camera.geometry import GimbalAttitude, Pose
from companion.planning.platform import Rollout


def candidate_controls(u_max: float, n_u: int, n_c: int, horizon_steps: int) -> np.ndarray:
    """All control sequences (C, T): ``n_u`` rates over [-u_max, u_max], each held ``n_c`` steps."""
    rates = np.linspace(-u_max, u_max, n_u) if n_u > 1 else np.zeros(1)
    blocks = math.ceil(horizon_steps / n_c)
    seqs = np.array(list(itertools.product(rates, repeat=blocks)), float).reshape(-1, blocks)
    return np.repeat(seqs, n_c, axis=1)[:, :horizon_steps]


def pose_at(rollout: Rollout, i: int, k: int) -> Pose:
    """Camera pose of candidate ``i`` after step ``k`` of ``rollout``: level pitch, the bank of
    the step's turn rate, and the gimbal's attitude there when the rollout has one."""
    gimbal = None
    if rollout.gimbal_pitch is not None and rollout.gimbal_yaw is not None:
        gimbal = GimbalAttitude(rollout.gimbal_pitch[i, k], rollout.gimbal_yaw[i, k])
    return Pose(
        np.array([rollout.north[i, k], rollout.east[i, k], -rollout.altitude_m]),
        rollout.roll[i, k],
        0.0,
        rollout.yaw[i, k],
        gimbal,
    )


def poses_of(rollout: Rollout) -> list[list[Pose]]:
    """Camera poses (C x T) along a rollout (``pose_at`` of every candidate and step)."""
    c, t = rollout.north.shape
    return [[pose_at(rollout, i, k) for k in range(t)] for i in range(c)]
