"""A minimal ArduPilot DataFlash (.bin) writer for the tests: FMT records, then ATT, POS and ORGN
records with ArduPilot's field names, which pymavlink's DFReader_binary reads like a real log."""

from __future__ import annotations

import math
import struct
from pathlib import Path

HEAD = b"\xa3\x95"
FMT_ID = 128
# name: (id, format chars, struct format, columns)
RECORDS = {
    "ATT": (60, "Qfff", "<Qfff", "TimeUS,Roll,Pitch,Yaw"),
    "POS": (61, "QLLff", "<Qiiff", "TimeUS,Lat,Lng,Alt,RelHomeAlt"),
    "AHR2": (62, "QfffLLf", "<Qfffiif", "TimeUS,Roll,Pitch,Yaw,Lat,Lng,Alt"),
    "ORGN": (63, "QBLLf", "<QBiif", "TimeUS,Type,Lat,Lng,Alt"),
    "MNT": (64, "QBffffffff", "<QBffffffff",
            "TimeUS,I,DesRoll,Roll,DesPitch,Pitch,DesYawB,YawB,DesYawE,YawE"),
}  # fmt: skip


def _fmt(msg_id: int, length: int, name: str, fmt: str, cols: str) -> bytes:
    body = struct.pack("<BB4s16s64s", msg_id, length, name.encode(), fmt.encode(), cols.encode())
    return HEAD + bytes([FMT_ID]) + body


class DataFlashWriter:
    def __init__(self, path: Path, kinds: tuple[str, ...] = ("ATT", "POS", "ORGN")) -> None:
        self.fh = Path(path).open("wb")
        self.fh.write(_fmt(FMT_ID, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"))
        for name in kinds:
            msg_id, chars, sfmt, cols = RECORDS[name]
            self.fh.write(_fmt(msg_id, 3 + struct.calcsize(sfmt), name, chars, cols))

    def write(self, name: str, *values) -> None:
        msg_id, _, sfmt, _ = RECORDS[name]
        self.fh.write(HEAD + bytes([msg_id]) + struct.pack(sfmt, *values))

    def close(self) -> None:
        self.fh.close()


def tlog_to_dataflash(tlog: Path, out: Path, attitude: str = "ATT", mount: bool = False) -> None:
    """Rewrite a tlog's ATTITUDE / GLOBAL_POSITION_INT / HOME_POSITION as DataFlash records
    (degrees for angles, 1e-7 degrees for lat/lon, as ArduPilot logs them); with ``mount`` its
    GIMBAL_DEVICE_ATTITUDE_STATUS (yaw in the vehicle frame) as MNT (4.x: YawB, YawE)."""
    from pymavlink import mavutil

    from companion.link.gimbal import quaternion_to_euler

    kinds = ("AHR2", "ORGN") if attitude == "AHR2" else ("ATT", "POS", "ORGN")
    kinds += ("MNT",) if mount else ()
    w = DataFlashWriter(out, kinds)
    conn = mavutil.mavlink_connection(str(tlog))
    origin = False
    last = {}
    while True:
        m = conn.recv_match(
            type=[
                "ATTITUDE",
                "GLOBAL_POSITION_INT",
                "HOME_POSITION",
                "GIMBAL_DEVICE_ATTITUDE_STATUS",
            ]
        )
        if m is None:
            break
        kind = m.get_type()
        if kind == "GIMBAL_DEVICE_ATTITUDE_STATUS" and mount:
            roll, pitch, yaw = (math.degrees(v) for v in quaternion_to_euler(m.q))
            yaw_e = yaw + math.degrees(m.delta_yaw)
            w.write(
                "MNT", m.time_boot_ms * 1000, 0, roll, roll, pitch, pitch, yaw, yaw, yaw_e, yaw_e
            )
        if kind == "HOME_POSITION" and not origin:
            w.write("ORGN", 0, 0, m.latitude, m.longitude, m.altitude / 1000.0)
            origin = True
        elif kind == "ATTITUDE":
            last["att"] = (m.time_boot_ms, [math.degrees(v) for v in (m.roll, m.pitch, m.yaw)])
            if attitude == "ATT":
                w.write("ATT", m.time_boot_ms * 1000, *last["att"][1])
        elif kind == "GLOBAL_POSITION_INT":
            if attitude == "AHR2" and "att" in last:
                w.write(
                    "AHR2", m.time_boot_ms * 1000, *last["att"][1], m.lat, m.lon, m.alt / 1000.0
                )
            elif attitude == "ATT":
                w.write(
                    "POS", m.time_boot_ms * 1000, m.lat, m.lon, m.alt / 1000.0,
                    m.relative_alt / 1000.0,
                )  # fmt: skip
    conn.close()
    w.close()
