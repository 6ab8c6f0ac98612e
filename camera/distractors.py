"""Distractors: patches that a colour classifier could take for the target.

Cars of ordinary colours, washed-out patches of the target's hue (rust, brick, tan), saturated red
and amber cars, target-coloured litter far too small and red tarps far too large. Each 50 m cell
of the ground draws its own from a generator seeded by the cell (``GroundScene`` caches them), so
the same seed gives the same distractors wherever and whenever a tile is made.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import numpy as np

CELL_M = 50.0  # distractor cells (independent of the tile level)
MAX_DISTRACTOR_M = 16.0


@dataclass(frozen=True)
class Distractor:
    """A patch on the ground that is not the target (a box like the target's)."""

    centre_ne: np.ndarray
    heading_rad: float
    length_m: float
    width_m: float
    colour_bgr: tuple[float, float, float]
    kind: str


def hsv_to_bgr(h_deg: float, s: float, v: float) -> tuple[float, float, float]:
    """BGR 0-255 of a hue in degrees and saturation/value in [0, 1]."""
    r, g, b = colorsys.hsv_to_rgb((h_deg % 360.0) / 360.0, s, v)
    return (255.0 * b, 255.0 * g, 255.0 * r)


def random_distractor(rng: np.random.Generator, ci: int, cj: int) -> Distractor:
    """One distractor in the 50 m cell (ci, cj): its kind, size and colour drawn from ``rng``."""
    centre = (np.array([ci, cj]) + rng.uniform(0.0, 1.0, 2)) * CELL_M
    heading = float(rng.uniform(-math.pi, math.pi))
    u = rng.uniform()
    if u < 0.40:  # ordinary cars: white, silver, dark, blue, green
        kind, length, width = "car", rng.uniform(3.8, 5.2), rng.uniform(1.6, 2.0)
        colour = [
            (235.0, 235.0, 235.0),
            (170.0, 168.0, 165.0),
            (40.0, 40.0, 45.0),
            (150.0, 60.0, 20.0),
            (40.0, 90.0, 30.0),
        ][int(rng.integers(5))]
    elif u < 0.65:  # close to the target colour: same hue, washed out (rust, brick, tan)
        kind, length, width = "near_hue_low_sat", rng.uniform(3.5, 6.0), rng.uniform(1.6, 3.0)
        colour = hsv_to_bgr(rng.uniform(14.0, 30.0), rng.uniform(0.35, 0.55), rng.uniform(0.5, 0.9))
    elif u < 0.85:  # close to the target colour: saturated red or amber
        kind, length, width = "near_hue_sat", rng.uniform(3.8, 5.2), rng.uniform(1.6, 2.0)
        hue = rng.uniform(0.0, 5.0) if rng.uniform() < 0.5 else rng.uniform(46.0, 56.0)
        colour = hsv_to_bgr(hue, rng.uniform(0.85, 1.0), rng.uniform(0.8, 1.0))
    elif u < 0.95:  # target-coloured litter, far too small
        kind, length, width = "litter", rng.uniform(0.2, 0.7), rng.uniform(0.2, 0.7)
        colour = hsv_to_bgr(rng.uniform(18.0, 24.0), 1.0, 1.0)
    else:  # red tarp or roof: a hue below the target's, and far too large
        kind, length, width = "tarp", rng.uniform(11.0, 16.0), rng.uniform(10.0, 14.0)
        colour = hsv_to_bgr(rng.uniform(5.0, 9.0), rng.uniform(0.9, 1.0), rng.uniform(0.85, 1.0))
    return Distractor(centre, heading, float(length), float(width), colour, kind)
