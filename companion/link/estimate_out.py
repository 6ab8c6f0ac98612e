"""The estimate as the aircraft's network sees it: CAMERA_TRACKING_GEO_STATUS (what a ground
station shows as a tracked point), NAMED_VALUE_FLOAT ENTROPY and PDETECT, and optionally an
ADSB_VEHICLE, so that any ground station draws the target without a plugin."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

ADSB_ICAO = 0x1A7C00  # the made-up ICAO address of the target's ADSB_VEHICLE
ADSB_VALID = 0x1 | 0x2 | 0x4 | 0x10  # coords, altitude, heading, velocity


@dataclass(frozen=True)
class EstimateFix:
    """The estimate to publish: WGS-84 position, horizontal accuracy, velocity and entropy."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    h_acc_m: float
    vel_ne: tuple[float, float]
    entropy: float
    p_detect: float


def send_estimate(
    send: Callable[..., None], mav: Any, boot_ms: int, fix: EstimateFix, adsb: bool = False
) -> None:
    """Send ``fix`` through ``send(fn, *args)`` with the pymavlink ``mav`` of the link."""
    lat_e7, lon_e7 = round(fix.lat_deg * 1e7), round(fix.lon_deg * 1e7)
    vn, ve = (float(v) if math.isfinite(v) else 0.0 for v in fix.vel_ne)
    nan = float("nan")
    send(
        mav.camera_tracking_geo_status_send,
        mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE,
        lat_e7,
        lon_e7,
        float(fix.alt_m),
        float(fix.h_acc_m),
        nan,
        vn,
        ve,
        0.0,
        nan,
        nan,
        nan,
        nan,
    )
    send(mav.named_value_float_send, boot_ms, b"ENTROPY", float(fix.entropy))
    send(mav.named_value_float_send, boot_ms, b"PDETECT", float(fix.p_detect))
    if adsb:
        heading = (math.degrees(math.atan2(ve, vn)) % 360.0) * 100
        speed = math.hypot(vn, ve) * 100
        send(
            mav.adsb_vehicle_send,
            ADSB_ICAO,
            lat_e7,
            lon_e7,
            0,
            int(fix.alt_m * 1000),
            int(heading),
            int(min(speed, 65535)),
            0,
            b"TARGET",
            17,
            1,
            ADSB_VALID,
            0,
        )
