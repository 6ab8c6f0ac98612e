"""MAVLink link to the autopilot (pymavlink): heartbeats, telemetry -> pose history, time sync,
message-rate requests, setpoints and estimate publication.

The companion is a component of the vehicle's system (component 191, MAV_TYPE_ONBOARD_CONTROLLER).
A receive thread decodes everything the autopilot sends; a service thread sends our HEARTBEAT at
1 Hz, TIMESYNC at 1 Hz, measures the rates of ATTITUDE and GLOBAL_POSITION_INT on the autopilot's
clock every 2 s and, when they are below what we asked for, asks again with growing intervals and
then settles on the rate obtained (``companion/link/rates.py``: one warning, a new request only
when the rate changes or the autopilot restarts), sizing the pose gap and the frame's pose wait to
it; and it reads the airspeed limits a speed command must respect (PARAM_REQUEST_READ, retried a
few times). Bad packets are counted and skipped; socket errors are counted and the link keeps
trying. Every message received goes to the tlog (pymavlink's own logfile is never written on a
UDP link) through ``GuardedFile``: a full disk loses log records (counted), never telemetry.
"""

from __future__ import annotations

import logging
import math
import os
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 (signing, messages above id 255)
from pymavlink import mavutil

from companion.link.clock import ClockMap, StampClock
from companion.link.estimate_out import EstimateFix, send_estimate
from companion.link.gimbal import GIMBAL_MESSAGES, GimbalReports, send_pitchyaw
from companion.link.pose_history import PoseHistory
from companion.link.profiles import AutopilotProfile, profile_for
from companion.link.rates import SILENCE_GAPS, RateNegotiator, pose_limits, silence_limit
from infotrack.config import UserError
from infotrack.geodesy import Home, geodetic_to_ned
from infotrack.mavlink.datagrams import whole_datagrams
from infotrack.mavlink.signing import install_signing
from infotrack.runlog import GuardedFile

log = logging.getLogger(__name__)
mavlink = mavutil.mavlink

COMPANION_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
STREAMED = {"ATTITUDE": 30, "GLOBAL_POSITION_INT": 33}
PARAM_RETRY_S = 2.0  # the airspeed-limit parameters are asked again this often while unknown
PARAM_TRIES = 5  # ... at most this many times in all
MAX_AIRSPEED_MPS = 150.0  # no airspeed limit of a fixed-wing autopilot is above this


def plausible_position(lat_e7: int, lon_e7: int, relative_alt_mm: int) -> bool:
    """A GLOBAL_POSITION_INT on the globe, within 100 km of home's height (forged or corrupt
    ones beyond are never put in the pose history)."""
    return (
        abs(lat_e7) <= 900_000_000
        and abs(lon_e7) <= 1_800_000_000
        and (abs(relative_alt_mm) <= 100_000_000)
    )


@dataclass
class LinkStatus:
    """What the link knows about the autopilot right now."""

    system_id: int = 0
    autopilot: int = -1
    vehicle_type: int = -1  # MAV_TYPE of the first autopilot HEARTBEAT
    custom_mode: int = -1
    base_mode: int = 0
    last_heartbeat_local: float = -math.inf
    last_packet_local: float = -math.inf
    counters: Counter = field(default_factory=Counter)
    acks: dict = field(default_factory=dict)  # command id -> (result, local time)
    params: dict = field(default_factory=dict)  # parameter name -> value (PARAM_VALUE)


class AutopilotLink:
    """One pymavlink connection to one autopilot."""

    def __init__(
        self,
        url: str,
        *,
        requested_autopilot: str = "auto",
        home: Home | None = None,
        telemetry_hz: float = 50.0,
        signing_key: bytes | None = None,
        silence_timeout_s: float = 0.4,
        heartbeat_timeout_s: float = 2.5,
        tlog_path: str | Path | None = None,
        max_pose_gap_s: float = 0.5,
        pose_wait_s: float = 0.3,
        clock=time.monotonic,
    ) -> None:
        self.url = url
        self.requested_autopilot = requested_autopilot
        self.home = home
        self._home_from_config = home is not None
        self.telemetry_hz = float(telemetry_hz)
        self.signing_key = signing_key
        self.silence_timeout_s = silence_timeout_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.tlog_path = tlog_path
        self.clock = clock
        self.poses = PoseHistory(max_gap_s=max_pose_gap_s)
        self.configured_limits = (float(max_pose_gap_s), float(pose_wait_s))
        self._packet_gaps: deque[float] = deque(maxlen=SILENCE_GAPS)  # the autopilot's packets
        self._silence_s = silence_limit((), silence_timeout_s)  # raised for a sparse link
        self._gap_count = 0
        self.pose_wait_s = float(pose_wait_s)  # raised with the pose gap when telemetry is slow
        self.rates = RateNegotiator(self.telemetry_hz)
        self.tlog: GuardedFile | None = None
        self.timesync = ClockMap()
        self.stamp_clock = StampClock(max_ahead_s=max_pose_gap_s)
        self.status = LinkStatus()
        self.gimbal = GimbalReports(self.poses, self.status.counters)
        self.profile: AutopilotProfile | None = None
        self._conn = None
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._rate_window: Counter = Counter()  # accepted samples per stream in the window
        self._rate_window_start = 0.0
        self._window_stamp0: float | None = None  # the newest stamp when the window began
        self._newest_stamp: float | None = None
        self._window_restarted = False
        self.measured_rates: dict[str, float] = {}
        self._home_event = threading.Event()
        self._last_empty_poll = -math.inf

    # ----------------------------------------------------------------- connection
    def open(self, wait_s: float = 15.0) -> None:
        """Connect, wait for the autopilot's HEARTBEAT, learn its system id, start the threads."""
        try:
            self._conn = mavutil.mavlink_connection(
                self.url,
                source_system=1,
                source_component=COMPANION_COMPONENT,
                dialect="ardupilotmega",
                autoreconnect=True,
                robust_parsing=True,
            )
        except OSError as exc:
            raise UserError(f"--connect {self.url}: cannot open: {exc.strerror or exc}") from None
        except Exception as exc:  # pymavlink raises plain Exceptions for bad strings
            raise UserError(f"--connect {self.url}: cannot open: {exc}") from None
        whole_datagrams(self._conn)  # a cut frame never swallows the autopilot's next packets
        if self.tlog_path is not None:
            self.tlog = GuardedFile(self.tlog_path, binary=True)  # written by _recv
        if self.signing_key is not None:
            install_signing(self._conn, self.signing_key)
        deadline = self.clock() + wait_s
        next_hb = 0.0
        while self.clock() < deadline:
            now = self.clock()
            if now >= next_hb:
                self._send_heartbeat()
                next_hb = now + 1.0
            msg = self._recv(timeout=0.1)
            if msg is not None and msg.get_type() == "HEARTBEAT" and self._is_autopilot(msg):
                self._on_heartbeat(msg)
                break
        else:
            self.close()
            raise UserError(f"--connect {self.url}: no autopilot HEARTBEAT within {wait_s:g} s")
        self._conn.mav.srcSystem = self.status.system_id
        self.profile = profile_for(self.status.autopilot, self.requested_autopilot)
        log.info(
            "autopilot system %d (%s profile) on %s",
            self.status.system_id,
            self.profile.name,
            self.url,
        )
        self._stop.clear()
        for target, name in ((self._receive_loop, "mav-rx"), (self._service_loop, "mav-svc")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        self.request_rates()
        self.request_params(self._airspeed_param_names())
        if not self._home_from_config:
            self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)

    def wait_home(self, timeout_s: float) -> Home:
        if self.home is None and not self._home_event.wait(timeout_s):
            raise UserError(
                f"--connect {self.url}: no HOME_POSITION from the autopilot within "
                f"{timeout_s:g} s (give --config with a [home] table)"
            )
        assert self.home is not None
        return self.home

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None
        if self.tlog is not None:
            self.tlog.close()

    # ------------------------------------------------------------------- queries
    def alive(self) -> bool:
        """True while packets flow and heartbeats are recent.

        Silence is judged on evidence, not on the wall clock alone: the link is silent only when
        a receive poll that found nothing came ``silence_timeout_s`` after the last packet (longer
        when the autopilot's packets are that sparse: ``silence_limit``). A
        companion starved of CPU (its receive thread not running) therefore does not mistake its
        own stall for a silent autopilot; an autopilot that really stops is noticed within
        ``silence_timeout_s`` plus one poll (50 ms).
        """
        s = self.status
        if s.last_heartbeat_local == -math.inf:
            return False
        looked = max(self._last_empty_poll, s.last_packet_local)
        silent = self._last_empty_poll - s.last_packet_local > self._silence_s
        return not silent and looked - s.last_heartbeat_local <= self.heartbeat_timeout_s

    def autopilot_time_now(self) -> float | None:
        """The autopilot's time now from its telemetry stamps (``StampClock``): runs between
        samples, at the simulator's speed-up too; None before the first sample."""
        return self.stamp_clock.now(self.clock())

    def boot_time_now(self) -> float | None:
        return self.timesync.to_boot(self.clock())

    # --------------------------------------------------------------------- sends
    def _send(self, fn, *args) -> None:
        if self._conn is None:
            return
        try:
            with self._send_lock:
                fn(*args)
            self.status.counters["sent"] += 1
        except OSError:
            self.status.counters["send_errors"] += 1

    def _send_heartbeat(self) -> None:
        self._send(
            self._conn.mav.heartbeat_send,
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
        )

    def command_long(self, command: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.status.acks.pop(command, None)
        self._send(self._conn.mav.command_long_send, self.status.system_id, 1, command, 0, *p)

    def set_mode(self, base: int, main: int, sub: int = 0) -> None:
        self.command_long(mavlink.MAV_CMD_DO_SET_MODE, base, main, sub)

    def change_airspeed(self, airspeed_mps: float) -> None:
        """MAV_CMD_DO_CHANGE_SPEED: airspeed (type 0), throttle unchanged (-1)."""
        self.command_long(mavlink.MAV_CMD_DO_CHANGE_SPEED, 0.0, airspeed_mps, -1.0)
        self.status.counters["speed_commands"] += 1

    def request_params(self, names: Iterable[str]) -> None:
        """PARAM_REQUEST_READ by name for each of ``names``; answers land in ``status.params``
        (a name the firmware lacks is simply never answered)."""
        names = list(names)
        if not names:
            return
        for name in names:
            self._send(
                self._conn.mav.param_request_read_send,
                self.status.system_id,
                1,
                name.encode(),
                -1,
            )
        self.status.counters["param_requests"] += 1

    def airspeed_limits(self) -> tuple[float, float] | None:
        """The autopilot's airspeed range (m/s) from the profile's parameter pairs, the first
        pair whose two values are known and sane (0 < min <= max <= 150 m/s: a larger value is
        no airspeed limit but a forged or corrupt PARAM_VALUE); None until then."""
        if self.profile is None:
            return None
        known = self.status.params
        for lo_name, hi_name in self.profile.airspeed_limit_params:
            lo, hi = known.get(lo_name), known.get(hi_name)
            if lo is not None and hi is not None and 0.0 < lo <= hi <= MAX_AIRSPEED_MPS:
                return float(lo), float(hi)
        return None

    def _airspeed_param_names(self) -> list[str]:
        assert self.profile is not None
        return [n for pair in self.profile.airspeed_limit_params for n in pair]

    def request_rates(self, why: str = "start") -> None:
        interval_us = 1e6 / self.telemetry_hz
        for msg_id in STREAMED.values():
            self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
        self.status.counters["rate_requests"] += 1
        self.rates.asked(self.clock(), why)

    def rate_report(self) -> dict:
        """The telemetry rates asked and obtained, the requests made, and the pose limits used."""
        return {
            "asked_hz": self.telemetry_hz,
            "measured_hz": {k: round(v, 2) for k, v in self.measured_rates.items()},
            "settled_hz": (
                {k: round(v, 2) for k, v in self.rates.settled.items()}
                if self.rates.settled is not None
                else None
            ),
            "rate_requests": self.rates.requests,
            "requests": self.rates.history,
            "max_pose_gap_s": self.poses.max_gap_s,
            "pose_wait_s": self.pose_wait_s,
            "silence_timeout_s": self._silence_s,
        }

    def send_roll_setpoint(self, roll_rad: float) -> bool:
        """Stream one SET_ATTITUDE_TARGET with the profile's encoding; False if refused."""
        if self.profile is None or not math.isfinite(roll_rad):
            self.status.counters["setpoints_refused"] += 1
            return False
        sp = self.profile.setpoint(roll_rad)
        boot = self.boot_time_now() or 0.0
        self._send(
            self._conn.mav.set_attitude_target_send,
            int(boot * 1000) & 0xFFFFFFFF,
            self.status.system_id,
            1,
            sp.type_mask,
            sp.q,
            0.0,
            0.0,
            0.0,
            sp.thrust,
        )
        self.status.counters["setpoints_sent"] += 1
        return True

    def request_gimbal(self, attitude_hz: float) -> None:
        """Ask the gimbal manager for its limits and device (GIMBAL_MANAGER_INFORMATION) and for
        GIMBAL_DEVICE_ATTITUDE_STATUS at ``attitude_hz``."""
        self.command_long(
            mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION
        )
        status = mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS
        self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, status, 1e6 / attitude_hz)

    def point_gimbal(self, pitch_rad: float, yaw_vehicle_rad: float) -> bool:
        """GIMBAL_MANAGER_SET_PITCHYAW (``gimbal.send_pitchyaw``); False, counted, if refused."""
        ok = self._conn is not None and send_pitchyaw(
            self._send, self._conn.mav, self.status.system_id, self.gimbal.device_id,
            pitch_rad, yaw_vehicle_rad,
        )  # fmt: skip
        self.status.counters["gimbal_commands" if ok else "gimbal_commands_refused"] += 1
        return ok

    def publish_estimate(
        self,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        h_acc_m: float,
        vel_ne: tuple[float, float],
        entropy: float,
        p_detect: float,
        adsb: bool = False,
    ) -> None:
        """CAMERA_TRACKING_GEO_STATUS + NAMED_VALUE_FLOAT (entropy, P(detect)) [+ ADSB_VEHICLE]."""
        if not all(math.isfinite(v) for v in (lat_deg, lon_deg, alt_m, h_acc_m)):
            self.status.counters["estimates_refused"] += 1
            return
        if self._conn is None:
            return
        boot_ms = int((self.boot_time_now() or 0.0) * 1000) & 0xFFFFFFFF
        fix = EstimateFix(lat_deg, lon_deg, alt_m, h_acc_m, vel_ne, entropy, p_detect)
        send_estimate(self._send, self._conn.mav, boot_ms, fix, adsb)

    # ------------------------------------------------------------------ receive
    def _recv(self, timeout: float):
        try:
            msg = self._conn.recv_match(blocking=True, timeout=timeout)
        except (OSError, ValueError, TypeError, IndexError, KeyError) as exc:
            self.status.counters["recv_errors"] += 1
            log.debug("receive error: %s", exc)
            time.sleep(0.01)
            return None
        if msg is None:
            self._last_empty_poll = self.clock()
            return None
        if msg.get_type() == "BAD_DATA":
            self.status.counters["bad_packets"] += 1
            return None
        if self.tlog is not None:  # pymavlink's own logfile is never written on UDP links
            usec = int(time.time() * 1e6) & ~3
            self.tlog.write(struct.pack(">Q", usec) + bytes(msg.get_msgbuf()))
        return msg

    def _is_autopilot(self, msg) -> bool:
        """An autopilot's HEARTBEAT; once one is known, only one with its vehicle type and
        firmware (an autopilot does not change them in flight: a HEARTBEAT that does is forged or
        corrupt, and its mode must not release the engagement)."""
        s = self.status
        known = s.vehicle_type < 0 or (msg.type, msg.autopilot) == (s.vehicle_type, s.autopilot)
        return (
            msg.get_srcComponent() == 1
            and msg.type not in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            and known
        )

    def _on_heartbeat(self, msg) -> None:
        s = self.status
        if s.system_id == 0:
            s.system_id = msg.get_srcSystem()
        if s.vehicle_type < 0:
            s.vehicle_type = msg.type
        s.autopilot = msg.autopilot
        s.custom_mode = msg.custom_mode
        s.base_mode = msg.base_mode
        now = self.clock()
        s.last_heartbeat_local = now
        s.last_packet_local = now

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            msg = self._recv(timeout=0.05)
            if msg is None:
                continue
            if msg.get_srcSystem() != self.status.system_id:
                continue
            try:
                self._dispatch(msg)
            except (ValueError, TypeError, AttributeError, OverflowError) as exc:
                self.status.counters["bad_fields"] += 1
                log.debug("bad %s: %s", msg.get_type(), exc)

    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        now = self.clock()
        if msg.get_srcComponent() == 1:
            gap = now - self.status.last_packet_local
            if math.isfinite(gap):
                self._packet_gaps.append(gap)
                self._gap_count += 1
                if self._gap_count % 8 == 0:  # a sort of 128 floats every 8 packets
                    self._silence_s = silence_limit(self._packet_gaps, self.silence_timeout_s)
            self.status.last_packet_local = now
        self.status.counters[f"rx_{kind}"] += 1
        if kind == "HEARTBEAT":
            if self._is_autopilot(msg):
                self._on_heartbeat(msg)
            elif msg.get_srcComponent() == 1:
                self.status.counters["foreign_heartbeats"] += 1
        elif kind == "ATTITUDE":
            t = msg.time_boot_ms / 1000.0
            restarts = self.poses.clock_restarts
            if self.poses.add_attitude(
                t, msg.roll, msg.pitch, msg.yaw, (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            ):
                self._rate_window[kind] += 1
                self._on_stamp(t, now, restarts)
            else:
                self.status.counters["bad_attitude"] += 1
        elif kind == "GLOBAL_POSITION_INT":
            if self.home is None:
                return
            t = msg.time_boot_ms / 1000.0
            if not plausible_position(msg.lat, msg.lon, msg.relative_alt):
                self.status.counters["bad_position"] += 1
                return
            ned = geodetic_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, 0.0, self.home)
            ned[2] = -msg.relative_alt / 1000.0
            vel = np.array([msg.vx, msg.vy, msg.vz], float) / 100.0
            restarts = self.poses.clock_restarts
            if self.poses.add_position(t, ned, vel):
                self._rate_window[kind] += 1
                self._on_stamp(t, now, restarts)
            else:
                self.status.counters["bad_position"] += 1
        elif kind == "TIMESYNC":
            if msg.tc1 != 0 and msg.ts1 != 0:
                self.timesync.add_exchange(msg.ts1 * 1e-9, msg.tc1 * 1e-9, now)
        elif kind == "HOME_POSITION" and not self._home_from_config:
            self.home = Home(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000.0)
            self._home_event.set()
        elif kind in GIMBAL_MESSAGES:
            self.gimbal.on_message(msg)
        elif kind == "COMMAND_ACK":
            self.status.acks[msg.command] = (msg.result, now)
        elif kind == "PARAM_VALUE":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
            value = float(msg.param_value)
            if name and math.isfinite(value):
                self.status.params[name] = value
            else:
                self.status.counters["bad_param_value"] += 1

    def _on_stamp(self, boot_s: float, local_s: float, restarts_before: int) -> None:
        """An accepted telemetry stamp: tighten the clock map; a boot-clock restart resets it."""
        if self.poses.clock_restarts != restarts_before:
            self.status.counters["clock_restarts"] += 1
            log.warning("autopilot boot clock went back to %.1f s: reboot? clock map reset", boot_s)
            self.timesync.reset()
            self.stamp_clock.reset()
            self.rates.restart()  # a rebooted autopilot streams its defaults again
            self._newest_stamp = boot_s
            self._window_restarted = True
        elif self._newest_stamp is None or boot_s > self._newest_stamp:
            self._newest_stamp = boot_s
        self.timesync.add_arrival(boot_s, local_s)
        self.stamp_clock.add(boot_s, local_s)

    # ------------------------------------------------------------------ service
    def _service_loop(self) -> None:
        next_hb = next_sync = 0.0
        next_params, param_tries = self.clock() + PARAM_RETRY_S, 1
        self._rate_window_start = self.clock()
        while not self._stop.wait(0.05):
            now = self.clock()
            if now >= next_hb:
                self._send_heartbeat()
                next_hb = now + 1.0
            if now >= next_sync:
                self._send(self._conn.mav.timesync_send, 0, int(self.clock() * 1e9))
                next_sync = now + 1.0
            if (
                now >= next_params
                and param_tries < PARAM_TRIES
                and self.airspeed_limits() is None
                and self.profile is not None
                and self.profile.airspeed_limit_params
            ):
                self.request_params(self._airspeed_param_names())
                next_params, param_tries = now + PARAM_RETRY_S, param_tries + 1
            if now - self._rate_window_start >= 2.0:
                self._rate_step(now)

    def _rate_step(self, now: float) -> None:
        """Measure the streams' rates over the window just ended (on the autopilot's clock, so a
        sped-up simulator is judged per its own second) and act on the negotiator's decision."""
        stamp0, stamp1 = self._window_stamp0, self._newest_stamp
        counts = {k: self._rate_window[k] for k in STREAMED}
        restarted = self._window_restarted
        self._rate_window.clear()
        self._rate_window_start, self._window_stamp0 = now, stamp1
        self._window_restarted = False
        if restarted:
            return  # no valid window: a clock restart inside it
        if any(counts.values()):
            if stamp0 is None or stamp1 is None or stamp1 - stamp0 < 0.5:
                return  # the first samples, or too short a span of stamps to judge
            self.measured_rates = {k: n / (stamp1 - stamp0) for k, n in counts.items()}
        elif self.alive():
            self.measured_rates = dict.fromkeys(counts, 0.0)  # heartbeats, no telemetry
        else:
            return  # a silent autopilot: nothing to measure
        max_gap, wait = pose_limits(self.measured_rates, *self.configured_limits)
        if abs(max_gap - self.poses.max_gap_s) > 0.1 * self.poses.max_gap_s:
            log.info("telemetry rate: pose gap limit %.2f s, pose wait %.2f s", max_gap, wait)
        self.poses.max_gap_s, self.pose_wait_s = max_gap, wait
        self.stamp_clock.max_ahead_s = max_gap
        if not self.alive():
            return  # asked again only of an autopilot that is there
        decision = self.rates.update(now, self.measured_rates)
        if decision.warning:
            log.warning("%s", decision.warning)
            self.status.counters["rate_warnings"] += 1
        if decision.info:
            log.info("%s", decision.info)
        if decision.request:
            self.request_rates("rate changed" if decision.info else "rate low")
