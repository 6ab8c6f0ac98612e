"""The target vehicle's appearance from above: an oriented box of a uniform colour.

Its own module because more than the renderer needs it: the renderer draws it, the ground scene
draws its distractors with the same box, and the classifier and the companion take the target's
size from it (``[render.target]``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from camera.render_config import bgr_field, read_bgr
from infotrack.config import Field, read_table

TARGET_FIELDS: tuple[Field, ...] = (
    Field("length_m", float, 4.5, lo=0.2, hi=50.0, doc="target box length (along heading)"),
    Field("width_m", float, 2.0, lo=0.2, hi=20.0, doc="target box width"),
    bgr_field("colour_bgr", (0, 90, 255), "target colour [blue, green, red] 0-255"),
)


@dataclass(frozen=True)
class TargetAppearance:
    """The target vehicle seen from above: an oriented box of a uniform colour."""

    length_m: float = 4.5
    width_m: float = 2.0
    colour_bgr: tuple[int, int, int] = (0, 90, 255)

    @classmethod
    def from_config(
        cls, table: Mapping[str, Any] | None, where: str = "render.target"
    ) -> TargetAppearance:
        cfg = read_table(table, TARGET_FIELDS, where)
        return cls(
            cfg["length_m"], cfg["width_m"], read_bgr(cfg["colour_bgr"], f"{where}.colour_bgr")
        )

    def corners(self, centre_ne: np.ndarray, heading_rad: float) -> np.ndarray:
        """Ground corners (4, 2) north/east of the box centred at ``centre_ne`` with the given
        heading (radians from north toward east)."""
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        fwd, right = np.array([c, s]), np.array([-s, c])
        hl, hw = 0.5 * self.length_m, 0.5 * self.width_m
        return np.asarray(centre_ne, float) + np.array(
            [
                hl * fwd - hw * right,
                hl * fwd + hw * right,
                -hl * fwd + hw * right,
                -hl * fwd - hw * right,
            ]
        )


def box_corners(
    centre_ne: np.ndarray, heading_rad: np.ndarray, length_m: np.ndarray, width_m: np.ndarray
) -> np.ndarray:
    """Ground corners (N, 4, 2) of N boxes at once, equal bit for bit to ``corners`` of each
    (the same operations in the same order; cos and sin from ``math`` as there), so that the
    ground tiles draw their distractors without a Python call per box."""
    centre = np.asarray(centre_ne, float).reshape(-1, 2)
    heading = np.asarray(heading_rad, float).reshape(-1)
    c = np.array([math.cos(h) for h in heading]).reshape(-1, 1)
    s = np.array([math.sin(h) for h in heading]).reshape(-1, 1)
    fwd, right = np.hstack([c, s]), np.hstack([-s, c])
    hl = (0.5 * np.asarray(length_m, float)).reshape(-1, 1)
    hw = (0.5 * np.asarray(width_m, float)).reshape(-1, 1)
    offsets = np.stack(
        [
            hl * fwd - hw * right,
            hl * fwd + hw * right,
            -hl * fwd + hw * right,
            -hl * fwd - hw * right,
        ],
        axis=1,
    )
    return centre[:, None, :] + offsets
