"""When the companion may move the aircraft: the engage / release state machine.

Pure logic: ``update`` is called at the setpoint rate with the time, whether the link is alive and
the autopilot's current custom mode, and says whether to send a setpoint now and whether to ask
for a mode. States:

- ``advisory``: estimates, plans and logs; sends nothing that moves the aircraft (the default).
- ``pre_stream``: (PX4) setpoints stream for ``profile.pre_stream_s`` before the mode switch.
- ``switching``: the engage mode was asked for and setpoints stream. The request is repeated
  every ``retry_s`` only while it is unanswered or refused; once the autopilot ACCEPTED it, the
  companion waits ``confirm_s`` for the heartbeat to show the mode (asking again then could undo
  a pilot's change made in between).
- ``engaged``: the autopilot is in the engage mode; setpoints stream.
- ``released``: the pilot (or a failsafe) changed mode while engaged, or to a third mode while
  the switch was pending: stop, never fight.
- ``link_lost``: the autopilot went silent: stop commanding at once. When the link is back the
  state stays ``link_lost`` (commanding nothing) until ``request_engage`` is called again, with
  one exception: an outage of an engaged companion that ends within ``resume_s`` with the
  autopilot still in the engage mode (nobody took the aircraft meanwhile; a PX4 that left
  OFFBOARD for its failsafe is not in it) resumes ``engaged`` by itself (counted in
  ``resumed``). A loaded computer that was descheduled for half a second, or a radio that
  dropped a few packets, then costs a few setpoints, not the operator's engagement; a longer
  outage, or any mode change, still waits to be told.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.link.profiles import AutopilotProfile


@dataclass(frozen=True)
class Decision:
    send_setpoint: bool
    mode_request: tuple[int, int, int] | None = None


class Engagement:
    def __init__(
        self,
        profile: AutopilotProfile,
        engage: bool = False,
        retry_s: float = 1.0,
        max_tries: int = 5,
        confirm_s: float = 3.0,
        resume_s: float = 0.0,
    ) -> None:
        self.profile = profile
        self.resume_s = resume_s  # a shorter outage of an engaged link resumes (0: never)
        self.resumed = 0
        self._lost_engaged_at: float | None = None  # when an engaged link was lost
        self.state = "advisory"
        self.retry_s = retry_s
        self.confirm_s = confirm_s
        self.max_tries = max_tries
        self._since = 0.0
        self._last_request = -1e9
        self._tries = 0
        self._pending = engage
        self._mode_before: int | None = None
        self._release = False
        self.history: list[tuple[float, str]] = []

    def _enter(self, now: float, state: str) -> None:
        if state != self.state:
            self.state = state
            self._since = now
            self.history.append((now, state))

    def request_engage(self) -> None:
        """Ask to (re-)engage at the next update (the --engage flag, SIGUSR1)."""
        self._pending = True

    def request_release(self) -> None:
        """Ask to hand the aircraft back at the next update (the web view's release button)."""
        self._pending = False
        self._release = True

    @property
    def commanding(self) -> bool:
        return self.state in ("pre_stream", "switching", "engaged")

    def update(
        self, now: float, link_alive: bool, custom_mode: int, ack: int | None = None
    ) -> Decision:
        """``ack``: the MAV_RESULT of the latest mode request, None while unanswered."""
        if not link_alive:
            if self.commanding or self._pending:
                self._lost_engaged_at = now if self.state == "engaged" else None
                self._pending = False
                self._enter(now, "link_lost")
            return Decision(False)
        if self.state == "link_lost" and self._lost_engaged_at is not None:
            short = now - self._lost_engaged_at <= self.resume_s
            self._lost_engaged_at = None
            if short and not self._release and self.profile.is_engaged_mode(custom_mode):
                self.resumed += 1
                self._enter(now, "engaged")
                return Decision(True)
        if self._release:
            self._release = False
            hold = self.commanding and self.profile.is_engaged_mode(custom_mode)
            if self.commanding:
                self._enter(now, "released")
            return Decision(False, self.profile.release_mode() if hold else None)
        if self._pending:
            self._pending = False
            self._tries = 0
            if self.profile.is_engaged_mode(custom_mode):
                self._enter(now, "engaged")
            elif self.profile.pre_stream_s > 0:
                self._enter(now, "pre_stream")
            else:
                self._enter(now, "switching")
                self._last_request = -1e9
            self._mode_before = custom_mode
        if self.state in ("pre_stream", "switching") and custom_mode != self._mode_before:
            if not self.profile.is_engaged_mode(custom_mode):
                self._enter(now, "released")  # someone else chose a mode meanwhile
                return Decision(False)
        if self.state == "pre_stream":
            if now - self._since >= self.profile.pre_stream_s:
                self._enter(now, "switching")
                self._last_request = -1e9
            return Decision(True)
        if self.state == "switching":
            if self.profile.is_engaged_mode(custom_mode):
                self._enter(now, "engaged")
                return Decision(True)
            wait = self.confirm_s if ack == 0 else self.retry_s  # 0 = MAV_RESULT_ACCEPTED
            if now - self._last_request >= wait:
                if self._tries >= self.max_tries:
                    self._enter(now, "advisory")
                    return Decision(False)
                self._tries += 1
                self._last_request = now
                return Decision(True, self.profile.engage_mode())
            return Decision(True)
        if self.state == "engaged":
            if not self.profile.is_engaged_mode(custom_mode):
                self._enter(now, "released")
                return Decision(False)
            return Decision(True)
        return Decision(False)

    def on_exit(
        self, now: float, link_alive: bool, custom_mode: int
    ) -> tuple[int, int, int] | None:
        """Hand back to LOITER (PX4: HOLD) if we hold the aircraft; otherwise leave it alone."""
        hold = self.commanding and link_alive and self.profile.is_engaged_mode(custom_mode)
        self._enter(now, "advisory")
        return self.profile.release_mode() if hold else None


class SpeedCommandGate:
    """When to send an airspeed command: only while engaged, when the value changed by at least
    ``step_mps`` or ``refresh_s`` passed since the last send (a lost command is repeated), and
    afresh after every (re-)engagement (the autopilot drops it at each mode change)."""

    def __init__(self, step_mps: float = 0.5, refresh_s: float = 5.0) -> None:
        self.step_mps = step_mps
        self.refresh_s = refresh_s
        self._sent: float | None = None
        self._sent_at = -math.inf

    def decide(self, now: float, engaged: bool, airspeed_mps: float | None) -> float | None:
        """The airspeed to send now, or None."""
        if not engaged or airspeed_mps is None or not math.isfinite(airspeed_mps):
            if not engaged:
                self._sent = None
            return None
        changed = self._sent is None or abs(airspeed_mps - self._sent) >= self.step_mps
        if changed or now - self._sent_at >= self.refresh_s:
            self._sent, self._sent_at = airspeed_mps, now
            return airspeed_mps
        return None
