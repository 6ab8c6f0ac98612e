"""`companion replay`: post-processed tracking from a recorded video and telemetry log.

As in the paper's flight experiment, video recorded on board is processed afterwards: every
video frame gets its time on the autopilot clock (frames file, or start time + frame rate, plus an
offset), the pose interpolated at that time from the log (``PoseHistory``), and goes through the
same ``FrameTracker`` as `companion run` (classifier -> predict -> update). There is no control,
so no planner. A frame without a pose within ``[companion] max_pose_gap_s`` is skipped and
counted, never processed with a stale pose; a video longer than the log (or than its frames file)
is processed up to where the log ends, with a warning saying where.

Outputs in ``--out``: steps.jsonl (one record per processed frame, as `companion run` writes),
summary.json, track.png and costs.png, overlay.mp4, figure10.png, and with ``--truth`` the score
of `make demo` in the summary.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from camera.geometry import Pose
from companion.pipeline.builders import build_filter, build_motion, build_sensor, estimator_name
from companion.pipeline.config import CompanionConfig, load_companion_config
from companion.pipeline.tracker_loop import FrameResult, FrameTracker, draw_overlay, frame_record
from companion.replay.figure import DensitySnapshot, plot_figure10, snapshot
from companion.replay.gimbal_log import FrameGimbal
from companion.replay.inputs import (
    MAX_JUMPS_LISTED,
    FrameTimes,
    read_frames_csv,
    read_telemetry,
    start_rate_times,
)
from companion.replay.overlay_writer import BackgroundWriter
from companion.replay.reboots import frame_epochs
from companion.replay.video_file import VideoReader
from companion.web.options import add_web_arguments, open_web_view
from infotrack.bundled import SCENARIOS_DIR, resolve_bundled
from infotrack.config import UserError
from infotrack.runlog import JsonlWriter, make_run_dir, versions, write_json

log = logging.getLogger(__name__)

MANY_DETECTIONS = 20  # Figure 10's "after many detections" panel is taken at this count


class Progress:
    """A one-line progress report on stderr, only when stderr is a terminal."""

    def __init__(self, total: int | None, stream=None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total = total
        self._last = 0.0

    def update(self, i: int, t_s: float | None, speed: float | None, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (not force and now - self._last < 0.2):
            return
        self._last = now
        of = f"/{self.total}" if self.total else ""
        pct = f" {100.0 * i / self.total:5.1f}%" if self.total else ""
        t = f" t={t_s:8.2f} s" if t_s is not None else ""
        sp = f" {speed:5.1f}x real time" if speed else ""
        self.stream.write(f"\rreplay: frame {i}{of}{pct}{t}{sp}   ")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


class Replay:
    """One `companion replay`: inputs, the shared tracker, the outputs."""

    def __init__(self, args: argparse.Namespace, cfg: CompanionConfig) -> None:
        self.args = args
        self.cfg = cfg
        self.warnings: list[str] = []
        self.counters: Counter = Counter()
        self.max_gap_s = (
            float(args.max_pose_gap) if args.max_pose_gap else cfg.link["max_pose_gap_s"]
        )
        # inputs first: a bad input is an error before anything is written
        self.telemetry = read_telemetry(args.telemetry)
        self.warnings += self.telemetry.warnings
        self.home, self.home_source = self.telemetry.resolve_home(cfg.home)
        self.poses, self.jumps, self.pose_counts, self.boots = self.telemetry.pose_history(
            self.home, self.max_gap_s
        )
        self.video = VideoReader(args.video)
        self.frames = self._frame_times()
        self.warnings += list(self.frames.warnings)
        self._map_reboots()
        self.gimbal = self._gimbal()
        self.out = make_run_dir(args.out)
        self.seed = int(args.seed)
        pf_ss = np.random.SeedSequence(self.seed).spawn(3)[0]  # the stream `companion run` uses
        self.motion = build_motion(cfg)
        self.tracker = FrameTracker(
            build_filter(cfg, self.motion, np.random.default_rng(pf_ss)),
            build_sensor(cfg),
            cfg.classifier,
            cfg.camera,
            estimator_name(cfg),
        )
        self.steps = JsonlWriter(self.out / "steps.jsonl")
        self.update_ms: list[float] = []
        self.track: list[dict] = []
        self.overlay = None
        self.view = None  # the live web view (--web)
        self.fig_before: DensitySnapshot | None = None
        self.fig_first: DensitySnapshot | None = None
        self.fig_many: DensitySnapshot | None = None
        self.fig_raw: np.ndarray | None = None
        self.fig_raw_title = ""

    # -- inputs -------------------------------------------------------------------------
    def _frame_times(self) -> FrameTimes:
        a = self.args
        if a.frames is not None and a.video_start is not None:
            raise UserError("--frames and --video-start: give one of them, not both")
        if a.video_start is not None:
            fps = a.fps or self.video.fps or float(self.cfg.raw.get("camera", {}).get("rate_hz", 0))
            return start_rate_times(a.video_start, fps, a.offset)
        frames = a.frames
        if frames is None:
            beside = self.video.beside("frames.csv")
            if not beside.is_file():
                raise UserError(
                    f"--video {a.video}: no frames.csv beside it; give --frames FILE or "
                    "--video-start TIME (s on the telemetry clock)"
                )
            frames = beside
            log.info("frame times from %s", frames)
        return read_frames_csv(frames, a.offset)

    def _map_reboots(self) -> None:
        """Frames-file epochs onto the telemetry's boots (``companion/replay/reboots.py``)."""
        b, path = self.boots, self.telemetry.path
        for r in b.reboots:
            self._warn(
                f"telemetry {path}: autopilot reboot (boot clock {r['before_s']:.2f} s -> "
                f"{r['after_s']:.2f} s in both streams): boot {r['boot']} continues the replay "
                f"clock {r['shift_s']:+.2f} s on (gap {r['gap_from']})"
            )
        if self.frames.times_s is None:
            return
        b.frame_epochs = frame_epochs(self.frames.times_s)
        b.frame_restarts = int(b.frame_epochs[-1]) if len(b.frame_epochs) else 0
        if b.frame_restarts != b.count:
            self._warn(
                f"{self.frames.source}: its clock restarts {b.frame_restarts} time(s), the "
                f"telemetry's {b.count}: frame boots go with telemetry boots in order (any "
                "beyond the last telemetry boot with that one)"
            )

    def _gimbal(self) -> FrameGimbal:
        """The frames' gimbal attitudes (``[camera.gimbal]``): the log's, else the frames file's."""
        g = FrameGimbal(self.cfg.camera, self.poses, self.frames, self.telemetry.gimbal)
        if self.cfg.camera.gimbal is not None and g.source is None:
            raise UserError(
                f"--config {self.cfg.path}: [camera.gimbal], but neither --telemetry "
                f"{self.telemetry.path} (GIMBAL_DEVICE_ATTITUDE_STATUS, MNT) nor the frames file "
                "(gimbal_pitch_rad,gimbal_yaw_rad) holds the gimbal's attitude"
            )
        return g

    def _warn(self, msg: str) -> None:
        self.warnings.append(msg)
        log.warning("%s", msg)

    # -- per frame ----------------------------------------------------------------------
    def _skip_reason(self, t: float) -> str:
        span = self.boots.span_s
        if span is None or t < span[0]:
            return "frames_before_log"
        if t > span[1] + self.max_gap_s:
            return "frames_after_log"
        return "frames_in_gap"

    def _process(self, i: int, t: float, image: np.ndarray, wall_read: float) -> None:
        sample = self.poses.sample(t)
        if sample is None:
            self.counters["frames_no_pose"] += 1
            self.counters[self._skip_reason(t)] += 1
            return
        pose = self.gimbal.pose(i, t, sample.pose)
        if pose is None:
            return  # counted by the gimbal (frames_no_gimbal)
        before = self.tracker.counters["detections"]
        res = self.tracker.process(t, image, pose)
        if res is None:
            self.counters["frames_out_of_order"] += 1
            return
        latency = (time.perf_counter() - wall_read) * 1e3
        rec = frame_record(
            res,
            self.frames.seq_of(i),
            pose,
            video_frame=i,
            roll_cmd=None,
            engagement="replay",
            frame_to_update_ms=latency,
        )
        rec["boot"], rec["boot_time_s"] = self.boots.frame_epoch(i) + 1, self.frames.time_of(i)
        self.steps.write(rec)
        self.update_ms.append(res.update_ms)
        self.track.append(
            {
                "t": t,
                "uav": pose.position_ned[:2].tolist(),
                "est": res.mean_ne.tolist(),
                "h": res.entropy,
                "det": res.used is not None,
            }
        )
        self._figure_panels(res, pose, image, before)
        if self.view is not None:
            self.view.feed.frame(t, image, pose, res, self.tracker.pf.particles, "replay")
        if self.overlay is not None:
            label = f"t={t:7.1f}s H={res.entropy:5.2f} replay"
            self.overlay.write(
                draw_overlay(image, self.cfg.camera, self.tracker.pf.particles, pose, res, label)
            )

    def _figure_panels(self, res: FrameResult, pose: Pose, image: np.ndarray, before: int) -> None:
        n_det = self.tracker.counters["detections"]
        ps = self.tracker.pf.particles
        track = len(self.track)
        if n_det == 0:
            self.fig_before = snapshot("before the first detection", res.time_s, ps, pose, track, 0)
        elif before == 0:
            self.fig_first = snapshot(
                "right after the first detection", res.time_s, ps, pose, track, n_det
            )
            self._raw_panel(res, image)
        elif n_det >= MANY_DETECTIONS and self.fig_many is None:
            self.fig_many = snapshot("after many detections", res.time_s, ps, pose, track, n_det)

    def _raw_panel(self, res: FrameResult, image: np.ndarray) -> None:
        import cv2

        img = image.copy()
        for i, d in enumerate(res.detections):
            colour = (0, 255, 0) if i == res.used else (0, 165, 255)
            c = tuple(int(x) for x in d.centroid_px)
            cv2.rectangle(img, (c[0] - 14, c[1] - 14), (c[0] + 14, c[1] + 14), colour, 2)
        self.fig_raw = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        self.fig_raw_title = f"raw frame with the detection, t = {res.time_s:.1f} s"

    def _open_overlay(self, fps: float) -> None:
        from infotrack.video_files import open_mp4_writer

        cam = self.cfg.camera
        path = str(self.out / "overlay.mp4")
        writer = open_mp4_writer(path, fps, (cam.width, cam.height))
        if not writer.isOpened():
            self._warn(f"{path}: cannot open the overlay video writer")
            return
        self.overlay = BackgroundWriter(writer)

    # -- the loop -------------------------------------------------------------------------
    def run(self) -> dict:
        fps = self.video.fps or self.frames.fps or 10.0
        if not self.args.no_overlay:
            self._open_overlay(fps)
        self.view = open_web_view(self.args, self.cfg)
        total = self.video.announced
        if self.frames.times_s is not None:
            total = min(total or len(self.frames), len(self.frames))
        progress = Progress(total)
        wall0 = time.perf_counter()
        t_first: float | None = None
        size_checked = False
        last_t: float | None = None
        stopped_by_frames_file = False
        frames = self.video.frames()
        try:
            for i, image in frames:
                wall_read = time.perf_counter()
                if not size_checked:
                    self._check_size(image)
                    size_checked = True
                t = self.frames.time_of(i)
                if t is None:
                    stopped_by_frames_file = True
                    break
                t = self.boots.frame_time(i, t)  # on the replay clock, across reboots
                self.counters["frames_read"] += 1
                if t_first is None:
                    t_first = t
                if self.args.realtime:
                    lag = (t - t_first) - (time.perf_counter() - wall0)
                    if lag > 0:
                        time.sleep(lag)
                self._process(i, t, image, wall_read)
                last_t = t
                elapsed = time.perf_counter() - wall0
                speed = (t - t_first) / elapsed if elapsed > 0 else None
                progress.update(i + 1, t, speed)
        finally:
            frames.close()  # stops the decoder thread before the capture is released
            progress.close()
            self.video.close()
            self.steps.close()
            if self.overlay is not None:
                self.overlay.release()
            if self.view is not None:
                self.view.close()
        wall_s = time.perf_counter() - wall0
        self._end_warnings(stopped_by_frames_file, last_t)
        return self._finish(wall_s, t_first, last_t)

    def _check_size(self, image: np.ndarray) -> None:
        cam = self.cfg.camera
        h, w = image.shape[:2]
        if (w, h) != (cam.width, cam.height):
            where = self.cfg.path or "the default camera"
            raise UserError(
                f"--video {self.video.path}: frames are {w}x{h} px but {where} [camera] says "
                f"{cam.width}x{cam.height} (width_px, height_px)"
            )

    def _end_warnings(self, stopped_by_frames_file: bool, last_t: float | None) -> None:
        read = self.counters["frames_read"]
        if stopped_by_frames_file:
            self._warn(
                f"video {self.video.path} is longer than the frames file ({len(self.frames)} "
                f"rows): frames from {read} on have no time and were not processed"
            )
        elif self.frames.times_s is not None and read < len(self.frames):
            self._warn(
                f"video {self.video.path} ends at frame {read} (t = {last_t:.2f} s) before the "
                f"frames file ({len(self.frames)} rows): processed up to there"
                if last_t is not None
                else f"video {self.video.path}: no readable frame"
            )
        if self.video.announced is not None and read < self.video.announced:
            if not stopped_by_frames_file:
                self._warn(
                    f"video {self.video.path}: truncated or unreadable after frame {read} of the "
                    f"{self.video.announced} its container announces"
                )
        span = self.boots.span_s
        for key, text in (
            ("frames_after_log", f"ends at t = {span[1]:.2f} s: {{n}} later frame(s) skipped "
             "(video longer than the log)"),
            ("frames_before_log", f"starts at t = {span[0]:.2f} s: {{n}} earlier frame(s) "
             "skipped"),
        ):  # fmt: skip
            if self.counters[key]:
                n = self.counters[key]
                self._warn(f"telemetry {self.telemetry.path} " + text.format(n=n))
        gap = self.counters["frames_in_gap"]
        if gap:
            self._warn(f"{gap} frame(s) skipped in telemetry gaps longer than {self.max_gap_s:g} s")
        for j in self.jumps[:MAX_JUMPS_LISTED]:
            self._warn(
                f"telemetry {self.telemetry.path}: {j.stream} timestamp {j.kind} "
                f"{j.before_s:.3f} s -> {j.after_s:.3f} s"
            )
        if len(self.jumps) > MAX_JUMPS_LISTED:
            self._warn(f"... {len(self.jumps) - MAX_JUMPS_LISTED} more timestamp jumps")

    # -- outputs --------------------------------------------------------------------------
    def _finish(self, wall_s: float, t_first: float | None, last_t: float | None) -> dict:
        tc = self.tracker.counters
        processed = tc["frames"]
        if processed == 0:
            span = self.boots.span_s
            first = self.frames.time_of(0)
            raise UserError(
                f"no frame was processed: {self.counters['frames_read']} frame(s) read from "
                f"{self.video.path} starting at t = {first:.2f} s, telemetry covers "
                f"{span[0]:.2f}-{span[1]:.2f} s; check --frames / --video-start / --offset"
            )
        video_span = (last_t - t_first) if (last_t is not None and t_first is not None) else 0.0
        score = None
        if self.args.truth:
            from companion.pipeline.scoring import read_jsonl, score_run

            truth = read_jsonl(self.args.truth)
            if not truth:
                raise UserError(f"--truth {self.args.truth}: no truth records")
            try:
                steps = read_jsonl(self.steps.path)  # what was written, not kept in memory
                score = score_run(steps, truth, self.cfg.camera)
            except (KeyError, TypeError, ValueError) as exc:
                raise UserError(
                    f"--truth {self.args.truth}: not a flightsim truth.jsonl ({exc!r})"
                ) from None
        summary = {
            "command": "companion replay",
            "seed": self.seed,
            "config": str(self.cfg.path) if self.cfg.path else None,
            "config_tables": {k: self.cfg.raw.get(k) for k in ("prior", "tracker", "companion")},
            "versions": versions(),
            "video": str(self.video.path),
            "telemetry": str(self.telemetry.path),
            "telemetry_kind": self.telemetry.kind,
            "frame_times": self.frames.source,
            "offset_s": self.frames.offset_s,
            "home": vars(self.home),
            "home_source": self.home_source,
            "max_pose_gap_s": self.max_gap_s,
            "telemetry_span_s": self.boots.span_s,
            "reboots": self.boots.count,
            "boots": self.boots.reboots,
            "frame_clock_restarts": self.boots.frame_restarts,
            "telemetry_counts": dict(self.telemetry.counters) | self.pose_counts,
            "timestamp_jumps": [j.to_dict() for j in self.jumps[:MAX_JUMPS_LISTED]],
            "timestamp_jumps_total": len(self.jumps),
            "video_frames_announced": self.video.announced,
            "frames_read": self.counters["frames_read"],
            "frames_processed": processed,
            "frames_no_pose": self.counters["frames_no_pose"],
            "frames_before_log": self.counters["frames_before_log"],
            "frames_after_log": self.counters["frames_after_log"],
            "frames_in_gap": self.counters["frames_in_gap"],
            "frames_out_of_order": self.counters["frames_out_of_order"],
            "gimbal_source": self.gimbal.source,
            "frames_no_gimbal": self.gimbal.no_gimbal,
            "detections": tc["detections"],
            "frames_with_blobs": tc["frames_with_blobs"],
            "reseeds": tc["reseeds"],
            "filter_recoveries": dict(self.tracker.pf.recoveries),
            "first_frame_time_s": t_first,
            "last_frame_time_s": last_t,
            "time_to_first_detection_s": (
                self.tracker.first_detection_s - t_first
                if self.tracker.first_detection_s is not None and t_first is not None
                else None
            ),
            "mean_entropy": float(np.nanmean([s["h"] for s in self.track]))
            if any(np.isfinite(s["h"]) for s in self.track)
            else None,
            "video_time_s": video_span,
            "wall_s": wall_s,
            "speed_x_realtime": video_span / wall_s if wall_s > 0 else None,
            "realtime": bool(self.args.realtime),
            "update_ms_p50": float(np.percentile(self.update_ms, 50)),
            "update_ms_p95": float(np.percentile(self.update_ms, 95)),
            "warnings": self.warnings,
            "web_view": self.view.summary() if self.view is not None else None,
            "score": score,
            "files": {
                "steps": "steps.jsonl",
                **(
                    {}
                    if self.args.no_plots
                    else {
                        "track_plot": "track.png",
                        "cost_plot": "costs.png",
                        "figure10": "figure10.png",
                    }
                ),
                "overlay_video": None if self.args.no_overlay else "overlay.mp4",
            },
        }
        write_json(self.out / "summary.json", summary)
        return summary

    def plots(self) -> None:
        try:
            from companion.pipeline.plots import plot_live_run
        except ImportError:  # pragma: no cover - matplotlib is the plot extra
            log.warning("matplotlib not installed: no plots (pip install infotrack[plot])")
            return
        plot_live_run(self.out, self.cfg, self.track, [], self.tracker.pf.particles)
        plot_figure10(
            self.out / "figure10.png",
            self.fig_raw,
            self.fig_raw_title,
            [self.fig_before, self.fig_first, self.fig_many],
            np.array([s["uav"] for s in self.track]),
            self.cfg.roads,
            self.cfg.camera,
        )


def replay_command(args: argparse.Namespace) -> int:
    cfg = load_companion_config(args.config)
    replay = Replay(args, cfg)
    summary = replay.run()
    if not args.no_plots:
        replay.plots()
    score = summary["score"]
    rms = ""
    if score is not None:
        r = score.get("rms_position_error_m_after_acquisition")
        rms = f", rms error after acquisition {r:.1f} m" if r is not None else ", not acquired"
    no_gimbal = ""
    if summary["gimbal_source"] is not None:
        no_gimbal = f", {summary['frames_no_gimbal']} without a gimbal attitude"
        no_gimbal += f" (from the {summary['gimbal_source']})"
    print(
        f"companion replay: {summary['frames_processed']} of {summary['frames_read']} frames "
        f"processed ({summary['frames_no_pose']} without a pose{no_gimbal}), "
        f"{summary['detections']} "
        f"detections, {summary['speed_x_realtime']:.1f}x real time{rms}, "
        f"{len(summary['warnings'])} warning(s) -> {replay.out}"
    )
    return 0


def _finite(name: str, value: float | None, positive: bool = False) -> None:
    if value is None:
        return
    if not math.isfinite(value) or (positive and value <= 0):
        raise UserError(f"{name} {value}: must be a finite number{' > 0' if positive else ''}")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="post-process a recorded video + telemetry log (the paper's flight experiment)",
        description=(
            "Track the target in a recorded video with the poses from a MAVLink .tlog or an "
            "ArduPilot DataFlash .bin, through the same tracker loop as `companion run`, as "
            "fast as it goes. Writes steps.jsonl, summary.json, track.png, costs.png, "
            "figure10.png and overlay.mp4 to --out."
        ),
    )
    p.add_argument(
        "--video", required=True, help="video file (anything OpenCV reads) or a directory of images"
    )
    p.add_argument(
        "--telemetry",
        required=True,
        help="MAVLink .tlog or DataFlash .bin (ATT, POS or AHR2; with [camera.gimbal] also "
        "GIMBAL_DEVICE_ATTITUDE_STATUS or MNT)",
    )
    when = p.add_mutually_exclusive_group()
    when.add_argument(
        "--frames",
        help="frame timestamps 'seq,time_us' per video frame (flightsim's frames.csv; default: "
        "frames.csv beside the video)",
    )
    when.add_argument(
        "--video-start",
        type=float,
        metavar="TIME",
        help="telemetry-clock time (s since autopilot boot) of the first frame; frames follow "
        "at the video's frame rate",
    )
    p.add_argument("--fps", type=float, help="frame rate for --video-start (default: the video's)")
    p.add_argument(
        "--offset",
        type=float,
        default=0.0,
        metavar="S",
        help="seconds added to every frame time (frame clock + S = telemetry clock)",
    )
    p.add_argument(
        "--config", help="scenario TOML or bundled name (camera, roads, [prior], [tracker], [home])"
    )
    p.add_argument("--truth", help="flightsim truth.jsonl: score the estimates as make demo does")
    p.add_argument("--out", default=None, help="output directory (default out/replay-<time>)")
    p.add_argument("--realtime", action="store_true", help="pace frames at their recorded rate")
    p.add_argument(
        "--max-pose-gap",
        type=float,
        metavar="S",
        help="largest telemetry gap bridged (default [companion] max_pose_gap_s)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the particle filter")
    p.add_argument("--no-overlay", action="store_true", help="do not write overlay.mp4")
    add_web_arguments(p, live=False)
    p.add_argument(
        "--no-plots", action="store_true", help="do not draw track.png, costs.png, figure10.png"
    )

    def func(args: argparse.Namespace) -> int:
        if args.out is None:
            args.out = f"out/replay-{time.strftime('%Y%m%d-%H%M%S')}"
        _finite("--offset", args.offset)
        _finite("--video-start", args.video_start)
        _finite("--fps", args.fps, positive=True)
        _finite("--max-pose-gap", args.max_pose_gap, positive=True)
        if args.config is not None and not resolve_bundled(args.config, SCENARIOS_DIR).is_file():
            raise UserError(f"--config {args.config}: file not found (nor a bundled scenario)")
        if args.truth is not None and not Path(args.truth).is_file():
            raise UserError(f"--truth {args.truth}: file not found")
        return replay_command(args)

    p.set_defaults(func=func)
