"""ArduPlane-compatible MAVLink endpoint for the simulator (system 1, component 1).

It copies what a client of ArduPlane notices: HEARTBEAT with ArduPlane's base_mode/custom_mode,
message streams grouped as ArduPilot's SRn_ streams (changeable per link by REQUEST_DATA_STREAM,
MAV_CMD_SET_MESSAGE_INTERVAL and the SRn_ parameters), MAV_CMD_REQUEST_MESSAGE, TIMESYNC,
AUTOPILOT_VERSION, a small parameter table, MAVLink FTP answered with NAK, COMMAND_ACK for every
COMMAND_LONG/COMMAND_INT, SET_ATTITUDE_TARGET read with ArduPlane's type_mask (GUIDED only), and
with a ``[camera.gimbal]`` the Gimbal Protocol v2 of ArduPilot's mount (flightsim.mavlink.gimbal).
Time in every message (time_boot_ms, TIMESYNC) is sim time. Bad packets are counted and skipped.

The endpoint is driven by the caller: ``service()`` once per autopilot tick reads everything
waiting on every link, acts on it, and sends what is due at the current sim time.

This module holds the links, the receive/dispatch loop and the small protocols (TIMESYNC,
mission count, the PARAM_* and FTP messages' routing); the other protocol areas are components
of the endpoint from the modules next to it: streams (Link), telemetry (Telemetry), params
(ParamTable), commands (Guidance and the command handlers), ftp.
"""

from __future__ import annotations

import logging
import select
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

from flightsim.mavlink.commands import (
    COMMANDS,
    Guidance,
    on_attitude_target,
    on_command,
    on_set_mode,
)
from flightsim.mavlink.common import EndpointStats, SimLike, mavlink, mavutil
from flightsim.mavlink.ftp import ftp_nak
from flightsim.mavlink.gimbal import GimbalManager
from flightsim.mavlink.params import ParamTable, arduplane_params
from flightsim.mavlink.streams import Link, request_data_stream
from flightsim.mavlink.telemetry import Telemetry
from infotrack.config import UserError
from infotrack.geodesy import Home
from infotrack.mavlink.datagrams import whole_datagrams
from infotrack.mavlink.signing import RateLimitedWarning, install_signing

log = logging.getLogger(__name__)


def parse_link_url(url: str) -> str:
    """Validate a pymavlink connection string we can serve; raise UserError otherwise."""
    prefixes = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcpin:", "tcp:")
    if url.startswith(prefixes):
        rest = url.split(":", 1)[1]
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise UserError(
                f"--mavlink {url!r}: expected PREFIX:HOST:PORT, e.g. udpout:127.0.0.1:14550"
            )
        return url
    if url.startswith("/dev/"):
        return url
    raise UserError(
        f"--mavlink {url!r}: unsupported connection string (use udpin:, udpout:, udp:, tcpin:, "
        "tcp: HOST:PORT or a /dev/ serial path)"
    )


class MavlinkEndpoint:
    """The simulated autopilot's MAVLink side: any number of bidirectional links."""

    def __init__(
        self,
        sim: SimLike,
        home: Home,
        urls: Sequence[str],
        *,
        system_id: int = 1,
        component_id: int = 1,
        tlog: Any | None = None,
        signing_key: bytes | None = None,
        loiter_radius_m: float = 80.0,
        max_roll_deg: float = 45.0,
        max_telemetry_hz: float | None = None,
    ) -> None:
        self.sim = sim
        self.max_telemetry_hz = max_telemetry_hz
        self.home = home
        self.sysid = system_id
        self.compid = component_id
        self.tlog = tlog
        self.stats = EndpointStats()
        self.guidance = Guidance(sim, loiter_radius_m, max_roll_deg)
        self.signing_key = signing_key
        self._unsigned_warning = RateLimitedWarning(
            log, "unsigned, wrongly signed or replayed MAVLink packets"
        )
        self.telemetry = Telemetry(sim, home)
        self.commands = dict(COMMANDS)
        # the gimbal manager, only with a [camera.gimbal] (else none of its messages is answered)
        self.gimbal = None if getattr(sim, "gimbal", None) is None else GimbalManager(sim)
        if self.gimbal is not None:
            self.telemetry.extra.update(self.gimbal.builders())
            self.commands.update(self.gimbal.commands())
        self.links: list[Link] = []
        for i, url in enumerate(urls):
            self.links.append(self._open(i, parse_link_url(url)))
        self.params = ParamTable(
            arduplane_params(
                sysid=self.sysid,
                max_roll_deg=max_roll_deg,
                loiter_radius_m=loiter_radius_m,
                set_loiter_radius=self.guidance.set_loiter_radius,
                autopilot_params=sim.autopilot.params,
                links=self.links,
                now_s=lambda: self.sim.time_s,
            )
        )
        self._handlers: dict[str, Callable[[Link, Any], None]] = {
            "HEARTBEAT": lambda link, m: None,
            "COMMAND_LONG": partial(on_command, self),
            "COMMAND_INT": partial(on_command, self),
            "SET_MODE": partial(on_set_mode, self),
            "SET_ATTITUDE_TARGET": partial(on_attitude_target, self),
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "TIMESYNC": self._on_timesync,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "MISSION_REQUEST_LIST": self._on_mission_list,
        }
        if self.gimbal is not None:
            self._handlers.update(self.gimbal.message_handlers(self.for_us))

    # ---------------------------------------------------------------- links
    def _open(self, index: int, url: str) -> Link:
        try:
            conn = mavutil.mavlink_connection(
                url,
                source_system=self.sysid,
                source_component=self.compid,
                autoreconnect=True,
            )
        except (OSError, ValueError) as exc:
            raise UserError(f"--mavlink {url!r}: cannot open: {exc}") from None
        conn.mav.robust_parsing = True
        whole_datagrams(conn)  # a cut frame never swallows the next datagrams
        if self.tlog is not None:
            conn.mav.set_send_callback(self._log_sent)
        if self.signing_key is not None:
            install_signing(conn, self.signing_key, link_id=index)
        log.info("MAVLink link %d: %s", index, url)
        return Link(index, url, conn, max_hz=self.max_telemetry_hz)

    def _log_sent(self, msg: Any) -> None:
        self.stats.sent += 1
        self.tlog.write(msg.get_msgbuf())

    def close(self) -> None:
        """Close every link."""
        for link in self.links:
            try:
                link.conn.close()
            except OSError:
                pass

    # ---------------------------------------------------------------- main entry
    @property
    def time_boot_ms(self) -> int:
        return self.telemetry.time_boot_ms

    def service(self, max_messages: int = 500, budget_s: float = 0.004) -> None:
        """Receive and act on what is waiting on every link, then send what is due now.

        Reading stops after ``max_messages`` per link or ``budget_s`` of wall time per link
        (what is left waits in the socket, and a flood beyond it is dropped by the kernel), so
        a flood of input cannot starve the autopilot loop and its telemetry.
        """
        for link in self.links:
            start = time.monotonic()
            for _ in range(max_messages):
                if time.monotonic() - start > budget_s:
                    self.stats.input_deferred += 1
                    break
                try:
                    msg = link.conn.recv_msg()
                except (OSError, mavlink.MAVError) as exc:
                    self.stats.bad_packets += 1
                    log.debug("link %d: receive error: %s", link.index, exc)
                    break
                if msg is None:
                    if _datagram_waiting(link.conn):
                        continue  # that datagram held no whole message; more are queued
                    break
                self._dispatch(link, msg)
        now = self.sim.time_s
        for link in self.links:
            for name in link.due(now):
                self.send_named(link, name)
            for msg in self.params.next_batch(link):
                self.send(link, msg)

    def steer(self) -> None:
        """Fly an active MAV_CMD_GUIDED_CHANGE_HEADING (once per autopilot tick)."""
        self.guidance.steer()

    def _dispatch(self, link: Link, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")).lower():
                self.stats.rejected_signature += 1
                self._unsigned_warning.note(f"link {link.index}")
            else:
                self.stats.bad_packets += 1
            return
        self.stats.received += 1
        self.stats.by_type[kind] = self.stats.by_type.get(kind, 0) + 1
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())
        handler = self._handlers.get(kind)
        if handler is None:
            return
        try:
            handler(link, msg)
        except Exception as exc:  # a malformed request must never stop the simulator
            self.stats.bad_packets += 1
            log.warning("link %d: cannot handle %s: %s", link.index, kind, exc)

    def for_us(self, msg: Any) -> bool:
        """True if a message targets this system and component (0 = any)."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    # ---------------------------------------------------------------- outgoing messages
    def send(self, link: Link, msg: Any) -> None:
        """Send one message on one link (a send error is logged, never raised)."""
        try:
            link.conn.mav.send(msg)
        except OSError as exc:
            log.debug("link %d: send failed: %s", link.index, exc)
        if self.tlog is None:
            self.stats.sent += 1

    def send_named(self, link: Link, name: str) -> bool:
        """Send the message of this MAVLink name as of now; False if the endpoint has none."""
        msg = self.telemetry.build(name)
        if msg is None:
            return False
        self.send(link, msg)
        return True

    def broadcast(self, msg_builder: Callable[[], Any]) -> None:
        """Send one message on every link."""
        for link in self.links:
            self.send(link, msg_builder())

    # ---------------------------------------------------------------- parameters
    def _on_param_list(self, link: Link, msg: Any) -> None:
        """Queue the whole table; sent a batch per service (ParamTable.next_batch)."""
        if not self.for_us(msg):
            return
        self.params.request_list(link)

    def _on_param_read(self, link: Link, msg: Any) -> None:
        if not self.for_us(msg):
            return
        p = self.params.read(msg)
        if p is not None:
            self.send(link, self.params.value_message(p))

    def _on_param_set(self, link: Link, msg: Any) -> None:
        if not self.for_us(msg):
            return
        p = self.params.set(msg)
        if p is None:
            return
        for other in self.links:  # ArduPilot announces a changed value on every link
            self.send(other, self.params.value_message(p))

    # ---------------------------------------------------------------- other protocols
    def _on_request_data_stream(self, link: Link, msg: Any) -> None:
        if not self.for_us(msg):
            return
        for group in request_data_stream(link, msg, self.sim.time_s):
            self.params[f"SR{link.index}_{group}"].value = link.group_hz[group]

    def _on_timesync(self, link: Link, msg: Any) -> None:
        if msg.tc1 == 0:
            now_ns = round(self.sim.time_s * 1e9)
            self.send(link, mavlink.MAVLink_timesync_message(now_ns, msg.ts1))

    def _on_ftp(self, link: Link, msg: Any) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        self.send(link, ftp_nak(msg))

    def _on_mission_list(self, link: Link, msg: Any) -> None:
        if not self.for_us(msg):
            return
        self.send(
            link,
            mavlink.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            ),
        )


def _datagram_waiting(conn: Any) -> bool:
    """True if a UDP connection has another datagram queued (never for other link kinds)."""
    if not isinstance(conn, mavutil.mavudp):
        return False
    try:
        return bool(select.select([conn.port], [], [], 0)[0])
    except (OSError, ValueError):
        return False
