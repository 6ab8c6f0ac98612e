"""Draw docs/images/run.png: a short lockstep run of the bundled ``demo`` scenario.

    .venv/bin/python docs/images/make_run_picture.py [--out docs/images/run.png] [--seconds 75]

The lockstep ``flightsim.Simulation`` (JSBSim aircraft, rendered levelled camera at 10 fps, the
car on the road loop) is flown in GUIDED by the companion's own parts, in one process and in the
order `companion run` uses them: every rendered frame goes through the ``FrameTracker``
(classifier, particle filter predicted to the frame's time and updated at its pose), and once a
control period the ``[planner]`` control law (the receding-horizon entropy planner) plans on a
snapshot of the particles; its first turn rate becomes the roll ``atan(V u / g)`` and the
``[speed]`` law's airspeed goes to the autopilot. Unlike `companion run`, the plan is used at
once (no planner process, no plan latency) and each frame's pose is the simulator's own, not one
interpolated from telemetry. Same seed, same picture (about 30-50 s of wall time).

Left: plan view, north up, local metres about home: roads, the UAV path, the camera footprint,
the particle cloud, the estimate and the true target (with its path). Right: the last camera
frame with the particles projected into it and the detection circled.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # as the companion CLI does

import numpy as np  # noqa: E402

from camera.geometry import Pose  # noqa: E402
from companion.live.planner_worker import PlanController, PlanRequest  # noqa: E402
from companion.pipeline.builders import (  # noqa: E402
    build_filter,
    build_motion,
    build_sensor,
    build_speed_policy,
    estimator_name,
)
from companion.pipeline.config import load_companion_config  # noqa: E402
from companion.pipeline.tracker_loop import FrameTracker  # noqa: E402
from companion.planning.platform import PlatformState, bank_angle  # noqa: E402
from companion.planning.speed import footprint_lead_m  # noqa: E402
from flightsim import Simulation, load_scenario  # noqa: E402
from infotrack.bundled import SCENARIOS_DIR  # noqa: E402
from infotrack.plotting import pyplot  # noqa: E402

GUIDED = 15
HERE = Path(__file__).resolve().parent


def fly(scenario_path: Path, seconds: float, seed: int, search_s: float) -> dict:
    """Fly the scenario for ``seconds`` of sim time; return what the picture needs (and the
    particle cloud at ``search_s``, before the first detection)."""
    scenario = load_scenario(scenario_path)
    cfg = load_companion_config(scenario_path)
    sim = Simulation(scenario, vehicle="jsbsim", camera="rendered")
    sim.reset(seed=seed)
    sim.autopilot.set_mode(GUIDED)
    pf_ss, plan_ss, snap_ss = np.random.SeedSequence(seed).spawn(3)
    motion = build_motion(cfg)
    sensor = build_sensor(cfg)
    tracker = FrameTracker(
        build_filter(cfg, motion, np.random.default_rng(pf_ss)),
        sensor,
        cfg.classifier,
        cfg.camera,
        estimator_name(cfg),
    )
    controller = PlanController(cfg, motion, sensor, np.random.default_rng(plan_ss))
    snap_rng = np.random.default_rng(snap_ss)
    speed = build_speed_policy(cfg)
    max_roll = math.radians(cfg.planner["max_roll_deg"])
    uav, target, estimate = [], [], []
    last = None
    search = None
    while sim.time_s < seconds - 1e-9:
        s = sim.vehicle_state()
        state = PlatformState(
            float(s.position_ned[0]),
            float(s.position_ned[1]),
            s.course_rad,
            max(float(s.groundspeed_mps), 5.0),
            s.altitude_m,
        )
        snap = tracker.snapshot(cfg.tracker["plan_particles"], snap_rng)
        plan = controller(PlanRequest(sim.time_s, state, snap.positions, snap.log_weights))
        u = float(plan.sequence[0])
        roll = float(np.clip(bank_angle(plan.speed_mps, u), -max_roll, max_roll))
        if speed is not None:
            mean, cov = tracker.pf.estimate()
            lead = footprint_lead_m(cfg.camera, state.altitude_m)
            sim.autopilot.set_airspeed(round(speed.command(state, mean, cov, lead) * 2.0) / 2.0)
        step = sim.step(roll)
        for fr in step.frames:
            res = tracker.process(fr.time_s, fr.image, fr.pose)
            if res is None:
                continue
            uav.append(fr.pose.position_ned[:2].copy())
            target.append(sim.target_truth(fr.time_s).position_ne.copy())
            estimate.append(res.mean_ne.copy())
            last = (fr, res)
            if search is None and fr.time_s >= search_s:
                search = tracker.pf.particles.positions.copy()
    assert last is not None, "no frame was processed"
    fr, res = last
    ps = tracker.pf.particles
    px, seen = cfg.camera.project(fr.pose, ps.positions)
    det = res.detections[res.used].centroid_px if res.used is not None else None
    return {
        "roads": cfg.roads,
        "uav": np.array(uav),
        "target": np.array(target),
        "estimate": np.array(estimate),
        "pose": fr.pose,
        "footprint": cfg.camera.footprint(fr.pose).polygon,
        "particles": ps,
        "search_particles": search,
        "search_s": search_s,
        "frame": fr.image[:, :, ::-1].copy(),  # BGR -> RGB
        "frame_particles_px": px[seen],
        "frame_detection_px": det,
        "time_s": fr.time_s,
        "detections": tracker.counters["detections"],
        "first_detection_s": tracker.first_detection_s,
        "error_m": float(np.linalg.norm(res.mean_ne - sim.target_truth(fr.time_s).position_ne)),
    }


def aircraft_marker(ax, pose: Pose, size_m: float = 28.0) -> None:
    """A small arrowhead at the aircraft, pointing along its heading (east = x, north = y)."""
    n, e = pose.position_ned[:2]
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    nose = (e + size_m * s, n + size_m * c)
    left = (e - 0.5 * size_m * s - 0.45 * size_m * c, n - 0.5 * size_m * c + 0.45 * size_m * s)
    right = (e - 0.5 * size_m * s + 0.45 * size_m * c, n - 0.5 * size_m * c - 0.45 * size_m * s)
    ax.fill(*zip(nose, left, right, strict=True), color="tab:blue", zorder=6)


def plot_plan(ax, run: dict, zoom: bool = False) -> None:
    """Roads, paths, footprint, particles, estimate and truth in (east, north) metres."""
    for road in run["roads"].roads:
        pts = np.asarray(road.points, float)
        if road.closed:
            pts = np.vstack([pts, pts[:1]])
        ax.plot(pts[:, 1], pts[:, 0], color="0.8", lw=5.0, solid_capstyle="round", zorder=1)
    fp = run["footprint"]
    if len(fp):
        ax.fill(fp[:, 1], fp[:, 0], color="gold", alpha=0.35, lw=0, zorder=2)
        ax.plot(*np.vstack([fp, fp[:1]])[:, ::-1].T, color="darkgoldenrod", lw=1.0, zorder=2)
    if not zoom and run["search_particles"] is not None:
        sp = run["search_particles"]
        ax.scatter(sp[:, 1], sp[:, 0], s=4, color="tab:green", alpha=0.7, lw=0, zorder=4.5)
    ps = run["particles"]
    ax.scatter(
        ps.positions[:, 1],
        ps.positions[:, 0],
        s=6 if zoom else 3,
        color="darkorange",
        lw=0,
        zorder=5,
    )
    uav, tgt, est = run["uav"], run["target"], run["estimate"]
    ax.plot(uav[:, 1], uav[:, 0], color="tab:blue", lw=1.4, zorder=4)
    aircraft_marker(ax, run["pose"], 9.0 if zoom else 28.0)
    ax.plot(tgt[:, 1], tgt[:, 0], color="magenta", lw=1.2, ls="--", zorder=4)
    ax.plot(*tgt[-1, ::-1], "*", color="magenta", ms=15, mec="k", mew=0.6, zorder=7)
    ax.plot(*est[-1, ::-1], "X", color="k", ms=8 if zoom else 6, mec="w", mew=0.6, zorder=8)


def draw(run: dict, out: Path) -> None:
    plt = pyplot()
    fig, (ax, axf) = plt.subplots(
        1, 2, figsize=(10.0, 4.6), gridspec_kw={"width_ratios": [1.05, 1.0]}, dpi=100
    )
    plot_plan(ax, run)
    # legend proxies
    ax.plot([], [], color="0.8", lw=5, label="roads")
    ax.plot([], [], color="tab:blue", lw=1.4, label="UAV path")
    ax.fill([], [], color="gold", alpha=0.5, label="camera footprint")
    ax.scatter([], [], s=10, color="tab:green", label=f"particles at {run['search_s']:.0f} s")
    ax.scatter([], [], s=10, color="darkorange", label="particles now")
    ax.plot([], [], "X", color="k", ms=7, ls="", label="estimate (mean)")
    ax.plot([], [], "*", color="magenta", ms=11, mec="k", mew=0.6, ls="", label="true target")
    ax.plot([], [], color="magenta", lw=1.2, ls="--", label="target path")
    ax.set_aspect("equal")
    ax.set_xlim(-330, 640)
    ax.set_ylim(-330, 560)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, color="0.93", zorder=0)
    ax.legend(loc="lower right", fontsize=7, framealpha=0.92, borderpad=0.5, labelspacing=0.35)
    first = run["first_detection_s"]
    seen = "no detection yet" if first is None else f"first detection at {first:.0f} s"
    ax.set_title(
        f"plan view, t = {run['time_s']:.0f} s ({seen}, error now {run['error_m']:.1f} m)",
        fontsize=9,
    )
    # a zoom on the target: the tracked cloud is a few metres across
    ins = ax.inset_axes([0.02, 0.6, 0.37, 0.38])
    plot_plan(ins, run, zoom=True)
    c = run["target"][-1]
    ins.set_xlim(c[1] - 22, c[1] + 22)
    ins.set_ylim(c[0] - 22, c[0] + 22)
    ins.set_aspect("equal")
    ins.set_xticks([])
    ins.set_yticks([])
    ins.text(0.03, 0.04, "44 m x 44 m", fontsize=7, transform=ins.transAxes)
    ax.indicate_inset_zoom(ins, edgecolor="0.3")

    axf.imshow(run["frame"], interpolation="antialiased")
    px = run["frame_particles_px"]
    axf.scatter(px[:, 0], px[:, 1], s=1.5, color="cyan", lw=0)
    if run["frame_detection_px"] is not None:
        u, v = run["frame_detection_px"]
        axf.plot(u, v, "o", ms=16, mfc="none", mec="lime", mew=2)
    h, w = run["frame"].shape[:2]
    axf.set_xlim(-0.5, w - 0.5)
    axf.set_ylim(h - 0.5, -0.5)
    axf.set_axis_off()
    axf.set_title(
        f"camera frame at t = {run['time_s']:.0f} s: particles (cyan), detection (green)",
        fontsize=9,
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    from PIL import Image  # matplotlib's own dependency

    # a palette keeps the file small (the camera frame is a noisy texture)
    img = Image.open(out).convert("RGB")
    img.quantize(256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE).save(
        out, optimize=True
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(HERE / "run.png"))
    p.add_argument("--scenario", default=str(SCENARIOS_DIR / "demo.toml"))
    p.add_argument("--seconds", type=float, default=75.0, help="sim seconds to fly")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--search-s", type=float, default=20.0, help="time of the searching cloud")
    args = p.parse_args()
    wall0 = time.monotonic()
    run = fly(Path(args.scenario), args.seconds, args.seed, args.search_s)
    draw(run, Path(args.out))
    print(
        f"{args.out}: {run['time_s']:.1f} s of sim, {run['detections']} detections, "
        f"error {run['error_m']:.1f} m, {time.monotonic() - wall0:.1f} s wall"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
