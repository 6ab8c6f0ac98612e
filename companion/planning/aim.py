"""Where a look-at gimbal aims: the densest part of the particle mass within the camera's reach.

During a search the mean of a spread cloud is often empty ground (the middle of a ring of
roads), and so is the mean of the mass within reach once "looked, saw nothing" has hollowed out
the middle of it: a camera aimed there stares at ground already searched. So the aim is the
heaviest cell (``CELL_OF_REACH`` of the reach on a side) of the mass within reach, refined to
the weighted mean of the particles within a cell of that cell's centroid: the looks go where
the target most probably is and move on as they empty it. Once the target is tracked (a cloud
smaller than a cell) it is the estimate's mean. The reach is where the slant range is the middle
of the tracker's detection range (``[tracker] detection_full_range_m`` ..
``detection_zero_range_m``), or ``REACH_ALT`` altitudes without one. Pure: the live companion,
the planner's model of the gimbal and the experiments aim with it.
"""

from __future__ import annotations

import math

import numpy as np

REACH_ALT = 2.0  # without a detection range: particles within this many altitudes count
MIN_MASS = 0.01  # ... when they hold at least this share of the weight, else the whole cloud
CELL_OF_REACH = 0.25  # the side of the density grid's cells, as a share of the reach


def reach_m(altitude_m: float, detection_range_m: tuple[float, float] | None) -> float:
    """How far from the point below the aircraft look-at considers the particles (m)."""
    alt = max(altitude_m, 1.0)
    if detection_range_m is None:
        return REACH_ALT * alt
    slant = 0.5 * (detection_range_m[0] + detection_range_m[1])
    return math.sqrt(max(slant * slant - alt * alt, 0.0))


def aim_point(
    positions: np.ndarray, weights: np.ndarray, uav_ne: np.ndarray, reach_m: float
) -> np.ndarray:
    """Where look-at points (north, east): the densest part of the particles within ``reach_m``
    of ``uav_ne`` (the module docstring), or the whole cloud's mean when those hold under
    ``MIN_MASS`` of the weight. ``uav_ne`` (2,) gives (2,); many positions (..., 2) give an aim
    point for each (..., 2)."""
    x = np.asarray(positions, float)
    w = np.asarray(weights, float)
    uav = np.asarray(uav_ne, float)
    batch = uav.shape[:-1]
    rows = uav.reshape(-1, 2)
    near = np.sum((x[None] - rows[:, None, :]) ** 2, axis=-1) <= reach_m * reach_m  # (B, N)
    w_near = w * near
    cell = max(CELL_OF_REACH * reach_m, 1.0)
    _, cell_of = np.unique(np.floor(x / cell).astype(np.int64), axis=0, return_inverse=True)
    cell_of = cell_of.ravel()
    n_cells = int(cell_of.max()) + 1 if len(cell_of) else 1
    flat = (cell_of[None, :] + n_cells * np.arange(len(rows))[:, None]).ravel()
    size = len(rows) * n_cells
    mass = np.bincount(flat, w_near.ravel(), size).reshape(len(rows), n_cells)
    best = mass.argmax(axis=1)
    sums = [
        np.bincount(flat, (w_near * x[None, :, i]).ravel(), size).reshape(len(rows), n_cells)
        for i in range(2)
    ]
    heaviest = np.arange(len(rows))
    m_best = np.maximum(mass[heaviest, best], 1e-300)
    centre = np.stack([s[heaviest, best] / m_best for s in sums], axis=-1)  # (B, 2)
    window = np.sum((x[None] - centre[:, None, :]) ** 2, axis=-1) <= cell * cell
    w_win = w_near * window
    total = w_win.sum(axis=1)
    aim = np.where((total > 0.0)[:, None], (w_win @ x) / np.maximum(total, 1e-300)[:, None], centre)
    spread = w_near.sum(axis=1) < MIN_MASS * w.sum()
    aim = np.where(spread[:, None], (w @ x) / w.sum(), aim)
    return aim.reshape(*batch, 2)
