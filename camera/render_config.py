"""The ``[render]`` table's fields and the colour keys shared by it and ``[render.target]``.

Kept apart from the code that reads them: the ground scene (``camera.ground``) and the renderer
(``camera.render``, which imports the scene) both read ``[render]``, and the target
(``camera.target``) reads its colour the same way; ``flightsim.scenario`` checks a scenario's
``[render]`` with these fields.
"""

from __future__ import annotations

from typing import Any

from infotrack.config import ConfigError, Field


def bgr_field(name: str, default: tuple[int, int, int], doc: str) -> Field:
    """A ``[blue, green, red]`` colour key (checked by ``read_bgr`` when read)."""
    return Field(name, list, list(default), doc=doc)


RENDER_FIELDS: tuple[Field, ...] = (
    Field("seed", int, 0, lo=0, doc="texture and distractor seed"),
    Field("texel_m", float, 0.25, lo=0.02, hi=5.0, doc="ground texture resolution"),
    Field("tile_px", int, 256, lo=32, hi=2048, doc="texture tile size in texels"),
    Field("tile_cache_mb", float, 64.0, lo=8.0, hi=4096.0, doc="texture tile cache bound"),
    Field("distractors", bool, True, doc="draw distractor patches"),
    Field("distractor_density_per_ha", float, 6.0, lo=0.0, hi=200.0, doc="distractors/hectare"),
    Field(
        "max_range_m", float, 800.0, lo=10.0, doc="ground drawn up to this distance; haze beyond"
    ),
    bgr_field("sky_bgr", (235, 206, 170), "sky colour"),
    bgr_field("haze_bgr", (170, 180, 170), "colour of ground beyond max_range_m"),
    Field("noise_sigma", float, 2.0, lo=0.0, hi=50.0, doc="sensor noise std (grey levels)"),
    Field("blur_sigma_px", float, 0.0, lo=0.0, hi=10.0, doc="Gaussian blur std"),
    Field("exposure_gain", float, 1.0, lo=0.05, hi=10.0, doc="brightness gain"),
    Field("exposure_jitter", float, 0.0, lo=0.0, hi=1.0, doc="per-frame std of log gain"),
)


def read_bgr(value: Any, key: str) -> tuple[int, int, int]:
    """The colour of key ``key``: three integers 0-255, else a ConfigError."""
    ok = (
        isinstance(value, list)
        and len(value) == 3
        and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255 for v in value)
    )
    if not ok:
        raise ConfigError(f"key '{key}': expected [blue, green, red] integers 0-255, got {value!r}")
    return (int(value[0]), int(value[1]), int(value[2]))
