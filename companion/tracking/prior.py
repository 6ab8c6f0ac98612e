"""Initial particle clouds: uniform over a box, optionally only where a road vehicle can be."""

from __future__ import annotations

from typing import Any

import numpy as np

MAX_DRAWS = 1000  # rejection rounds of 4 n candidates each before the box is declared road-free


def uniform_prior(
    centre: np.ndarray,
    half: np.ndarray,
    n: int,
    rng: np.random.Generator,
    roads: Any = None,
) -> np.ndarray:
    """``n`` points (n, 2) uniform in the box ``centre +/- half``; with a road network, only those
    within its capture distance of a road (a road vehicle's prior: eq. 16 holds a target off the
    road almost still, so off-road particles would keep a search where no car can be).
    ValueError if too few of its points lie near a road."""
    centre = np.asarray(centre, float)
    half = np.asarray(half, float)
    if roads is None or len(roads) == 0:
        return rng.uniform(centre - half, centre + half, (n, 2))
    out: list[np.ndarray] = []
    got = 0
    for _ in range(MAX_DRAWS):
        p = rng.uniform(centre - half, centre + half, (4 * n, 2))
        p = p[roads.nearest(p)[0] <= roads.capture_m]
        out.append(p)
        got += len(p)
        if got >= n:
            return np.vstack(out)[:n]
    raise ValueError("the prior box holds too little road (within the capture distance)")
