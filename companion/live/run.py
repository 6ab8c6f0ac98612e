"""`companion run`: the live application against the bundled sim or a real autopilot.

Threads: the MAVLink link (receive + service), the video reader and this main loop, which takes
every frame through the shared ``FrameTracker`` with the pose at the frame's own time, schedules
a plan every control period on the autopilot's clock, streams the roll setpoint when engaged,
publishes the estimate and logs every step (flushed as it goes). Frames never wait for a plan:
the planner runs in a child process (``PlannerWorker``) on a snapshot of the particle set.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from array import array
from collections import Counter

import numpy as np

from companion.link.engagement import Engagement, SpeedCommandGate
from companion.link.mavlink_link import AutopilotLink
from companion.link.pose_history import PoseHistory
from companion.live.checkpoint import LiveCheckpoints
from companion.live.gimbal_pointing import ATTITUDE_STATUS_HZ, LookAtPointing
from companion.live.history import PlanLog, TrackLog
from companion.live.planner_worker import PlannerWorker, PlanRequest, PlanResult
from companion.pipeline.builders import (
    build_filter,
    build_motion,
    build_sensor,
    build_speed_policy,
    estimator_name,
)
from companion.pipeline.config import CompanionConfig
from companion.pipeline.gimbal_pose import camera_pose
from companion.pipeline.tracker_loop import FrameResult, FrameTracker, draw_overlay, frame_record
from companion.planning.platform import PlatformState, bank_angle, wrap_angle
from companion.planning.speed import footprint_lead_m
from companion.video.sources import FrameSource, VideoFrame, open_source
from companion.web.options import open_web_view
from infotrack.geodesy import Home, ned_to_geodetic
from infotrack.mavlink.signing import load_signing_key
from infotrack.runlog import (
    GuardedVideo,
    JsonlWriter,
    SummaryReserve,
    lost_writes,
    make_run_dir,
    versions,
)

log = logging.getLogger(__name__)
DO_SET_MODE = 176  # MAV_CMD_DO_SET_MODE
DO_CHANGE_SPEED = 178  # MAV_CMD_DO_CHANGE_SPEED


def percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


# --------------------------------------------------------------------------------- the loop
def platform_state(poses: PoseHistory, t: float, gimbal: bool) -> PlatformState | None:
    """The planner's start at ``t`` (autopilot clock) from the pose history: position, course
    (the heading below 3 m/s), ground speed and, with a ``gimbal``, the gimbal's pitch and yaw
    (from the course the planner flies, not the heading) when a report covers ``t``; None without
    a pose."""
    s = poses.sample(t)
    if s is None:
        return None
    vn, ve = float(s.velocity_ned[0]), float(s.velocity_ned[1])
    speed = math.hypot(vn, ve)
    course = math.atan2(ve, vn) if speed > 3.0 else s.pose.yaw
    g = poses.gimbal_at(t) if gimbal else None
    return PlatformState(
        float(s.pose.position_ned[0]),
        float(s.pose.position_ned[1]),
        course,
        max(speed, 5.0),
        s.pose.altitude_m,
        None if g is None else (g[1], float(wrap_angle(g[2] + s.pose.yaw - course))),
    )


class LiveRun:
    """One `companion run`: owns the link, the source, the tracker, the planner and the logs."""

    def __init__(self, args: argparse.Namespace, cfg: CompanionConfig) -> None:
        self.args = args
        self.cfg = cfg
        self.checkpoints = LiveCheckpoints(args, cfg)  # a bad --resume: refused first
        self.out = make_run_dir(args.out)
        self.summary_reserve = SummaryReserve(self.out)  # the summary lands on a full disk too
        self.stop = threading.Event()
        self._stop_commanding = threading.Event()
        self.counters: Counter = Counter()
        self.seed = int(args.seed)
        ss = np.random.SeedSequence(self.seed)
        pf_ss, plan_ss, snap_ss = ss.spawn(3)
        self.snap_rng = np.random.default_rng(snap_ss)
        key = load_signing_key(args.signing_key) if args.signing_key else None
        lk = cfg.link
        self.link = AutopilotLink(
            args.connect,
            requested_autopilot=args.autopilot,
            home=cfg.home,
            telemetry_hz=lk["telemetry_hz"],
            signing_key=key,
            tlog_path=self.out / "companion.tlog",
            max_pose_gap_s=lk["max_pose_gap_s"],
            pose_wait_s=lk["pose_wait_s"],  # both raised by the link when telemetry is slow
        )
        self.motion = build_motion(cfg)
        self.sensor = build_sensor(cfg)
        self.tracker = FrameTracker(
            build_filter(cfg, self.motion, np.random.default_rng(pf_ss)),
            self.sensor,
            cfg.classifier,
            cfg.camera,
            estimator_name(cfg),
        )
        self.plan_rng = np.random.default_rng(plan_ss)
        self.steps = JsonlWriter(self.out / "steps.jsonl")
        self.source: FrameSource | None = None
        self.planner: PlannerWorker | None = None
        self.engagement: Engagement | None = None
        self.plan: PlanResult | None = None
        self.roll_cmd = 0.0
        self.speed_policy = build_speed_policy(cfg)
        self.autopilot_airspeed_limits: tuple[float, float] | None = None
        self.speed_gate = SpeedCommandGate()
        self._speed_refusal_seen: float | None = None
        self.airspeed_cmd: float | None = None  # set by the main loop, sent by the commander
        self.airspeed_sent: list[tuple[float, float]] = []
        self.frame_to_update_ms = array("d")  # compact: these grow with the flight
        self.plan_ms = array("d")
        self.setpoint_times = array("d")
        self.track = TrackLog()
        self.plans = PlanLog()
        self.video = None
        self.home: Home | None = None
        self.view = None  # the live web view (--web)
        # [camera.gimbal], gimbal_policy look-at or planned
        self.pointing: LookAtPointing | None = None

    # -- set-up -------------------------------------------------------------------------
    def start(self) -> None:
        lk = self.cfg.link
        self.link.open(wait_s=lk["heartbeat_wait_s"])
        self.home = self.link.wait_home(timeout_s=10.0)
        self.engagement = Engagement(
            self.link.profile,
            engage=self.args.engage,
            resume_s=self.cfg.link["link_resume_s"],
        )
        if self.cfg.camera.gimbal is not None:  # the frames need the gimbal's attitude reports
            self.link.request_gimbal(ATTITUDE_STATUS_HZ)
        if self.cfg.camera.gimbal is not None and lk["gimbal_policy"] in ("look-at", "planned"):
            self.pointing = LookAtPointing(
                self.link,
                self.cfg.camera,
                lk["gimbal_rate_dps"],
                lk["gimbal_hz"],
                self.cfg.detection_range_m,
            )
        self.source = open_source(
            self.args.video, self.link.timesync.to_boot, lk["video_latency_s"]
        ).start()
        self.planner = PlannerWorker(self.cfg, self.motion, self.sensor, self.plan_rng)
        if not self.args.no_overlay:
            self._open_overlay()
        self.view = open_web_view(
            self.args, self.cfg, self.engagement.request_engage, self.engagement.request_release
        )
        log.info("tracking: %s -> %s (%s)", self.args.video, self.out, self.link.profile.name)

    def _open_overlay(self) -> None:
        from infotrack.video_files import open_mp4_writer

        cam = self.cfg.camera
        fps = self.cfg.camera_rate_hz
        path = str(self.out / "overlay.mp4")
        # H.264 (a browser plays it); ultrafast: it is written on the frame path
        writer = open_mp4_writer(path, fps, (cam.width, cam.height), preset="ultrafast")
        if not writer.isOpened():
            log.warning("%s: cannot open the overlay video writer", path)
            return
        self.video = GuardedVideo(writer, path)  # a full disk loses frames (counted), not the run

    # -- per frame ----------------------------------------------------------------------
    def _process(self, frame: VideoFrame, received_s: float) -> None:
        sample = self.link.poses.sample(frame.time_s)
        if sample is None:
            self.counters["frames_no_pose"] += 1
            return
        pose = camera_pose(self.link.poses, self.cfg.camera, sample.pose, frame.time_s)
        if pose is None:
            self.counters["frames_no_gimbal"] += 1
            return
        step = self.tracker.update_frame(frame.time_s, frame.image, pose)
        if step is None:
            return
        latency = (time.monotonic() - received_s) * 1e3  # to the estimate; its entropy follows
        self.frame_to_update_ms.append(latency)
        res = self.tracker.finish(step)
        self.steps.write(self._frame_record(frame, pose, res, latency))
        self.track.append(
            {
                "t": res.time_s,
                "uav": sample.pose.position_ned[:2].tolist(),
                "est": res.mean_ne.tolist(),
                "h": res.entropy,
                "det": res.used is not None,
            }
        )
        if self.video is not None:
            self._draw(frame, pose, res)
        if self.view is not None:
            self.view.feed.frame(
                res.time_s,
                frame.image,
                pose,
                res,
                self.tracker.pf.particles,
                self.engagement.state if self.engagement else None,
            )

    def _frame_record(self, frame: VideoFrame, pose, res: FrameResult, latency: float) -> dict:
        return frame_record(
            res,
            frame.seq,
            pose,
            roll_cmd=self.roll_cmd,
            engagement=self.engagement.state if self.engagement else None,
            frame_to_update_ms=latency,
        )

    def _draw(self, frame: VideoFrame, pose, res: FrameResult) -> None:
        label = f"t={res.time_s:7.1f}s H={res.entropy:5.2f} {self.engagement.state}"
        self.video.write(
            draw_overlay(frame.image, self.cfg.camera, self.tracker.pf.particles, pose, res, label)
        )

    # -- per control period -------------------------------------------------------------
    def _platform_state(self, t: float) -> PlatformState | None:
        return platform_state(self.link.poses, t, self.cfg.camera.gimbal is not None)

    def _request_plan(self, t: float) -> None:
        state = self._platform_state(t)
        if state is None:
            self.counters["plans_no_pose"] += 1
            return
        if self.speed_policy is not None:
            self._fit_speed_policy()
            mean, cov = self.tracker.pf.estimate()
            lead = footprint_lead_m(self.cfg.camera, state.altitude_m)
            v = self.speed_policy.command(state, mean, cov, lead)
            self.airspeed_cmd = round(v * 2.0) / 2.0  # 0.5 m/s steps: fewer commands
        snap = self.tracker.snapshot(self.cfg.tracker["plan_particles"], self.snap_rng)
        if not self.planner.submit(PlanRequest(t, state, snap.positions, snap.log_weights)):
            self.counters["plans_skipped_busy"] += 1

    def _fit_speed_policy(self) -> None:
        """Once the autopilot's airspeed limits are read, keep the law inside them: a command
        outside is refused (ArduPlane), so the law's values there would never be flown."""
        if self.autopilot_airspeed_limits is not None:
            return
        limits = self.link.airspeed_limits()
        if limits is None:
            return
        self.autopilot_airspeed_limits = limits
        fitted = self.speed_policy.within(*limits)
        if (fitted.min_mps, fitted.max_mps) != (
            self.speed_policy.min_mps,
            self.speed_policy.max_mps,
        ):
            log.warning(
                "[speed] %g-%g m/s lies outside the autopilot's airspeed limits %g-%g m/s: "
                "commanding %g-%g m/s (cruise %g)",
                self.speed_policy.min_mps,
                self.speed_policy.max_mps,
                *limits,
                fitted.min_mps,
                fitted.max_mps,
                fitted.cruise_mps,
            )
            self.counters["speed_range_narrowed"] += 1
        else:
            log.info("autopilot airspeed limits %g-%g m/s hold [speed]", *limits)
        self.speed_policy = fitted

    def _collect_plans(self) -> None:
        for res in self.planner.poll():
            self.plan = res
            self.plan_ms.append(res.plan_ms)
            if res.summary.get("evaluated", {}).get("deadline_hit"):
                self.counters["plans_cut_by_deadline"] += 1  # anytime: a worse plan, on time
            rec = {
                "kind": "plan",
                "time_s": res.time_s,
                "sequence": res.sequence.tolist(),
                "plan_ms": res.plan_ms,
                "airspeed_cmd": self.airspeed_cmd,
                "planned_path_ne": res.path_ne,
                **{k: v for k, v in res.summary.items() if k != "sequence"},
            }
            self.steps.write(rec)
            self.plans.append(rec)
            if self.view is not None:
                self.view.feed.plan(rec)

    def _roll_command(self, t: float) -> float:
        if self.plan is None:
            return 0.0
        k = int(max(0.0, t - self.plan.time_s) // self.cfg.planner["dt_s"])
        u = float(self.plan.sequence[min(k, len(self.plan.sequence) - 1)])
        limit = math.radians(self.cfg.planner["max_roll_deg"])
        roll = float(bank_angle(self.plan.speed_mps, u))
        return float(np.clip(roll, -limit, limit))

    def _aim_offset(self, t: float) -> np.ndarray | None:
        """The latest plan's aim offset (north, east m) for the step at ``t`` (gimbal_policy
        planned; None otherwise or before a plan that has one)."""
        offsets = None if self.plan is None else self.plan.summary.get("pointing_offset_ne")
        if offsets is None or self.cfg.link["gimbal_policy"] != "planned":
            return None
        k = int(max(0.0, t - self.plan.time_s) // self.cfg.planner["dt_s"])
        return np.asarray(offsets[min(k, len(offsets) - 1)], float)

    def _engage_step(self, t_ap: float | None) -> None:
        now = time.monotonic()
        alive = self.link.alive()
        ack = self.link.status.acks.get(DO_SET_MODE)
        decision = self.engagement.update(
            now, alive, self.link.status.custom_mode, None if ack is None else ack[0]
        )
        if decision.mode_request is not None:
            self.link.set_mode(*decision.mode_request)
            self.counters["mode_requests"] += 1
        if decision.send_setpoint and t_ap is not None:
            self.roll_cmd = self._roll_command(t_ap)
            if self.link.send_roll_setpoint(self.roll_cmd):
                self.setpoint_times.append(t_ap)
        self._speed_step(now, t_ap)

    def _speed_step(self, now: float, t_ap: float | None) -> None:
        """Airspeed commands (``[speed] control``, ArduPilot): engaged only; the autopilot
        drops the value at every mode change, so a release needs nothing sent."""
        if self.speed_policy is None or not self.link.profile.speed_command:
            return
        engaged = self.engagement.state == "engaged" and self.link.alive()
        ack = self.link.status.acks.get(DO_CHANGE_SPEED)
        if ack is not None and ack[0] != 0 and ack[1] != self._speed_refusal_seen:
            self._speed_refusal_seen = ack[1]
            self.counters["speed_commands_refused"] += 1
        if t_ap is None:
            return  # with the setpoints only: the gate counts what it lets through as sent
        cmd, limits = self.airspeed_cmd, self.link.airspeed_limits()
        if cmd is not None and limits is not None:  # read after the law's last command
            cmd = min(max(cmd, limits[0]), limits[1])
        v = self.speed_gate.decide(now, engaged, cmd)
        if v is not None:
            self.link.change_airspeed(v)
            self.airspeed_sent.append((t_ap, v))

    def _publish(self, t_ap: float) -> None:
        mean, cov = self.tracker.pf.estimate()
        lat, lon, alt = ned_to_geodetic(np.array([mean[0], mean[1], 0.0]), self.home)
        h_acc = float(math.sqrt(max(np.trace(cov), 0.0)))
        h = self.track[-1]["h"] if self.track else float("nan")
        pdet = float(np.mean(self.plan.summary.get("p_detect", [0.0]))) if self.plan else 0.0
        self.link.publish_estimate(
            float(lat), float(lon), float(alt), h_acc, (0.0, 0.0), h, pdet, self.cfg.link["adsb"]
        )
        if self.view is not None:
            src = self.source.counters if self.source else Counter()
            self.view.feed.health(dict(self.link.status.counters), dict(src), dict(self.counters))

    def _command_loop(self) -> None:
        """Engagement and setpoint streaming on their own thread: frame processing and planning
        never delay a setpoint or the reaction to a silent autopilot. Setpoints are due by the
        autopilot's clock (``StampClock``: its stamps, run on between samples): per sim second in
        a sped-up sim, and at their own rate over slow telemetry."""
        sp_period = 1.0 / self.cfg.link["setpoint_hz"]
        next_sp, wait = -math.inf, 0.02
        while not self._stop_commanding.wait(wait):
            latest = self.link.autopilot_time_now()
            due = latest is not None and latest >= next_sp and self.link.alive()
            self._engage_step(latest if due else None)
            if due:  # a late one is made up by the next (up to a period late), not lost
                next_sp = max(next_sp + sp_period, latest - sp_period)
            wait = self.link.stamp_clock.wait_s(next_sp, 0.02)

    # -- main loop ------------------------------------------------------------------------
    def run(self) -> dict:
        dt = self.cfg.planner["dt_s"]
        pub_period = 1.0 / self.cfg.link["publish_hz"]
        pending: list[tuple[VideoFrame, float]] = []
        t_start = None
        wall0 = time.monotonic()
        commander = threading.Thread(target=self._command_loop, name="commander", daemon=True)
        commander.start()
        try:
            t_start = self._loop(pending, dt, pub_period)
        finally:
            self._stop_commanding.set()
            commander.join(timeout=5.0)
        return self._finish(t_start, wall0)

    def _loop(self, pending: list, dt: float, pub_period: float) -> float | None:
        t_start = None
        next_plan = next_pub = -math.inf
        while not self.stop.is_set():
            frame = self.source.read(timeout=0.01)
            if frame is not None:  # latency counted from the frame's arrival, before its decode
                arrived = frame.received_s if frame.received_s is not None else time.monotonic()
                pending.append((frame, arrived))
            latest = self.link.poses.latest_time()
            self.checkpoints.step(self, latest, pending)
            keep = []
            for fr, recv in pending:
                if latest is not None and latest >= fr.time_s:
                    self._process(fr, recv)
                elif time.monotonic() - recv > self.link.pose_wait_s:
                    self.counters["frames_no_pose"] += 1
                else:
                    keep.append((fr, recv))
            pending = keep
            self._collect_plans()
            if latest is not None:
                if t_start is None:
                    t_start = latest
                    next_plan = next_pub = latest
                if latest >= next_plan:
                    self._request_plan(latest)
                    next_plan = max(next_plan + dt, latest)
                if latest >= next_pub:
                    self._publish(latest)
                    next_pub = max(next_pub + pub_period, latest)
                if self.pointing is not None:
                    engaged = self.engagement.state == "engaged" and self.link.alive()
                    particles = lambda: self.tracker.pf.particles  # noqa: E731
                    self.pointing.step(latest, engaged, particles, self._aim_offset(latest))
                if self.args.duration and latest - t_start >= self.args.duration:
                    break
        return t_start

    def _finish(self, t_start: float | None, wall0: float) -> dict:
        mode = None
        if self.engagement is not None:
            mode = self.engagement.on_exit(
                time.monotonic(), self.link.alive(), self.link.status.custom_mode
            )
            if mode is not None:
                self.link.set_mode(*mode)
                time.sleep(0.2)
        self.checkpoints.close(self)
        latest = self.link.poses.latest_time()
        summary = self.summary(t_start, latest, time.monotonic() - wall0, mode is not None)
        self.summary_reserve.write(self.out / "summary.json", summary)  # else on stdout
        return summary

    def summary(self, t_start, latest, wall_s: float, handed_back: bool) -> dict:
        from companion.pipeline.calibration_plot import live_calibration

        span = (latest - t_start) if (latest is not None and t_start is not None) else 0.0
        src = self.source.counters if self.source else Counter()
        return {
            "command": "companion run",
            "seed": self.seed,
            "config": str(self.cfg.path) if self.cfg.path else None,
            "config_tables": {
                k: self.cfg.raw.get(k)
                for k in ("prior", "tracker", "planner", "speed", "companion")
            },
            "versions": versions(),
            "connect": self.args.connect,
            "video": self.args.video,
            "autopilot_profile": self.link.profile.name if self.link.profile else None,
            "engage": bool(self.args.engage),
            "engagement_history": self.engagement.history if self.engagement else [],
            "engagement_resumed": self.engagement.resumed if self.engagement else 0,
            "handed_back": handed_back,
            "autopilot_time_s": span,
            "wall_s": wall_s,
            "frames_received": src["received"],
            "frames_processed": self.tracker.counters["frames"],
            # queue overflow, lost (private stream), unused after an RTP loss, without a pose
            "frames_dropped": sum(src[k] for k in ("dropped", "lost", "frames_corrupt"))
            + self.counters["frames_no_pose"],
            "frames_corrupt": src["corrupt"] + src["frames_corrupt"],
            "frames_no_pose": self.counters["frames_no_pose"],
            "frames_wrong_size": self.tracker.counters["wrong_size"],  # not the camera's size
            "detections": self.tracker.counters["detections"],
            "reseeds": self.tracker.counters["reseeds"],
            "filter_recoveries": dict(self.tracker.pf.recoveries),
            "time_to_first_detection_s": (
                self.tracker.first_detection_s - t_start
                if self.tracker.first_detection_s is not None and t_start is not None
                else None
            ),
            "mean_entropy": (
                float(np.nanmean([s["h"] for s in self.track])) if self.track else None
            ),
            "setpoints_sent": len(self.setpoint_times),
            "setpoint_rate_hz": self._setpoint_rate(),
            "airspeed_commands_sent": len(self.airspeed_sent),
            "airspeed_commanded_mps": (
                [min(v for _, v in self.airspeed_sent), max(v for _, v in self.airspeed_sent)]
                if self.airspeed_sent
                else None
            ),
            "autopilot_airspeed_limits_mps": (
                list(self.autopilot_airspeed_limits) if self.autopilot_airspeed_limits else None
            ),
            "airspeed_range_mps": (
                [self.speed_policy.min_mps, self.speed_policy.max_mps]
                if self.speed_policy is not None
                else None
            ),
            "plans": len(self.plan_ms),
            "plan_ms_p50": percentile(self.plan_ms, 50),
            "plan_ms_p95": percentile(self.plan_ms, 95),
            "frame_to_update_ms_p50": percentile(self.frame_to_update_ms, 50),
            "frame_to_update_ms_p95": percentile(self.frame_to_update_ms, 95),
            "link_counters": dict(self.link.status.counters),
            "telemetry_rates": self.link.rate_report(),
            "video_counters": dict(src),
            "counters": dict(self.counters),
            **self.checkpoints.summary(),
            "lost_writes": lost_writes(self.steps.file, self.link.tlog, self.video),
            "planner_failures": self.planner.failures if self.planner else 0,
            "planner_restarts": self.planner.restarts if self.planner else 0,
            "web_view": self.view.summary() if self.view is not None else None,
            "calibration": live_calibration(self.track, self.plans, self.cfg.planner),
        }

    def _setpoint_rate(self) -> float | None:
        """Setpoints per second of autopilot time while commanding."""
        t = self.setpoint_times
        if len(t) < 2:
            return None
        gaps = np.diff(t)
        active = gaps[gaps < 1.0]  # gaps longer than 1 s are periods of not commanding
        return float(len(active) / active.sum()) if active.sum() > 0 else None

    def close(self) -> None:
        for part in (self.planner, self.source, self.view):
            if part is not None:
                part.close()
        if self.video is not None:
            self.video.release()
        self.steps.close()
        self.link.close()
        self.summary_reserve.release()  # a run that ended before its summary leaves no reserve

    def plots(self) -> None:
        from companion.pipeline.calibration_plot import plot_live_calibration
        from companion.pipeline.plots import plot_live_run

        try:
            plot_live_run(self.out, self.cfg, self.track, self.plans, self.tracker.pf.particles)
            plot_live_calibration(self.out, self.track, self.plans, self.cfg.planner)
        except ImportError:
            log.warning("matplotlib not installed: no plots (pip install infotrack[plot])")
        except OSError as exc:  # a full disk: the summary was written (its room was kept)
            log.warning("%s: plots not written (%s)", self.out, exc.strerror or exc)
