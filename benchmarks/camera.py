"""Camera benchmark: render and classify speed, geometry speed and accuracy, detection quality.

Usage: ``python benchmarks/camera.py --json PATH [--frames 600] [--seed 0]``.

Keys written (640 x 480, 24 deg hfov, default renderer with distractors on):
- ``render_fps``: frames per second of ``SceneRenderer.render`` with the default settings (what a
  scenario's ``[render]`` gives: distractors, noise 2, no blur), target drawn, along a 22 deg-bank
  circle at 150 m flown at 25 m/s and 10 frames/s, tiles generated on demand as they come into
  view (included in the time); ``render_fps_effects`` the same with noise 3, blur 0.6 px and
  exposure jitter 0.15 (the detection frames' settings). ``*_fps_per_cpu_s``: frames per second
  of CPU time used by this process (all its threads), a figure less sensitive to other load.
- ``classify_fps``: ``ColourClassifier.detect`` on the random detection frames below (each call
  timed on its own).
- ``project_us_5000``: ``predicted_bearing`` of 5000 ground points (best of 5 x 200 calls);
  ``in_footprint_us_5000`` likewise.
- ``footprint_error_m``: the largest footprint corner error against the closed-form flat-ground
  corners, level flight at 150 m and a 22 deg bank, at several headings.
- ``detection_recall``, ``detection_precision``, ``bearing_error_deg_p50/p95``: ``--frames``
  random frames (altitude 100-200 m, roll +-30 deg, pitch +-10 deg, any yaw, target in, partly
  in and out of view, distractors on), counted as in ``camera.evaluate`` (its docstring defines
  full/partial/absent frames, which detection is the target, recall and precision).
- ``tiles_cached``, ``tile_cache_mb``, ``peak_rss_mb``: memory after the random frames, which
  are spread over a 2 km x 2 km area (the tile cache is bounded by ``tile_cache_mb``, 64 MB by
  default).
Load (``os.getloadavg``) is recorded beside the timings: the machine is shared.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

# this file is named camera.py: keep its directory off the path so `camera` is the package
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from camera.classify import ColourClassifier  # noqa: E402
from camera.evaluate import Tally, demo_roads, random_case, score_frame  # noqa: E402
from camera.geometry import CameraModel, Pose  # noqa: E402
from camera.ground import GroundScene  # noqa: E402
from camera.render import SceneRenderer  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402


def analytic_corners(h: float, roll: float, yaw: float, hfov: float, vfov: float) -> np.ndarray:
    """Closed-form ground corners (4, 2) of a straight-down camera (image top to the nose) on an
    aircraft at height h with bank ``roll`` and heading ``yaw``: the body ray (a, b, 1) with
    a = +-tan(vfov/2) forward and b = +-tan(hfov/2) right, rolled, meets the ground at
    h (a, b cos(roll) - sin(roll)) / (b sin(roll) + cos(roll)), then turned by the heading."""
    out = []
    for a, b in [(1, -1), (1, 1), (-1, 1), (-1, -1)]:
        ta, tb = a * math.tan(vfov / 2), b * math.tan(hfov / 2)
        den = tb * math.sin(roll) + math.cos(roll)
        fwd, right = h * ta / den, h * (tb * math.cos(roll) - math.sin(roll)) / den
        out.append(
            [
                fwd * math.cos(yaw) - right * math.sin(yaw),
                fwd * math.sin(yaw) + right * math.cos(yaw),
            ]
        )
    return np.array(out)


def footprint_error(camera: CameraModel) -> float:
    worst = 0.0
    for roll_deg in (0.0, 22.0, -22.0):
        for yaw in (0.0, 0.7, 2.0, -2.9):
            pose = Pose(np.array([120.0, -40.0, -150.0]), math.radians(roll_deg), 0.0, yaw)
            poly = camera.footprint(pose).polygon - pose.position_ned[:2]
            ref = analytic_corners(
                150.0, math.radians(roll_deg), yaw, camera.hfov_rad, camera.vfov_rad
            )
            d = np.linalg.norm(poly[:, None, :] - ref[None, :, :], axis=2)
            worst = max(worst, float(np.max(np.min(d, axis=1))), float(np.max(np.min(d, axis=0))))
    return worst


def best_us(fn, number: int = 200, repeat: int = 5) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best * 1e6


def render_circle(renderer: SceneRenderer, rng: np.random.Generator, n: int = 600) -> tuple:
    """(frames per wall second, frames per CPU second, tiles generated) rendering a 22 deg-bank
    circle at 150 m, 25 m/s, 10 frames/s, the target 45 m off the track (tiles included)."""
    speed, phi = 25.0, math.radians(22.0)
    radius = speed**2 / (9.81 * math.tan(phi))
    tiles0 = renderer.scene.tiles_generated
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(n):
        psi = speed * 0.1 * k / radius
        pos = np.array([0.0, radius]) + radius * np.array([math.sin(psi), -math.cos(psi)])
        p = Pose(np.array([pos[0], pos[1], -150.0]), phi, 0.03, psi)
        target = pos + 45.0 * np.array([math.sin(psi - 1.2), math.cos(psi - 1.2)])
        renderer.render(p, target, psi, rng)
    fps = n / (time.perf_counter() - t0)
    cpu_fps = n / (time.process_time() - c0)
    return round(fps, 1), round(cpu_fps, 1), renderer.scene.tiles_generated - tiles0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", required=True, type=Path, help="write the results here")
    parser.add_argument("--frames", type=int, default=600, help="random detection frames (>= 500)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    camera = CameraModel()
    roads = demo_roads()
    renderer = SceneRenderer(
        camera,
        GroundScene(roads, seed=args.seed),
        noise_sigma=3.0,
        blur_sigma_px=0.6,
        exposure_jitter=0.15,
    )
    classifier = ColourClassifier()
    rng = np.random.default_rng(args.seed)
    out: dict[str, float | int | str] = {
        "load_before": " ".join(f"{x:.2f}" for x in os.getloadavg())
    }

    # geometry
    pose = Pose(np.array([0.0, 0.0, -150.0]), math.radians(22.0), 0.05, 0.4)
    pts = rng.uniform(-300.0, 300.0, (5000, 2))
    out["project_us_5000"] = round(best_us(lambda: camera.predicted_bearing(pose, pts)), 1)
    out["in_footprint_us_5000"] = round(best_us(lambda: camera.in_footprint(pose, pts)), 1)
    out["footprint_error_m"] = footprint_error(camera)

    # render speed along a banked circle (25 m/s, 10 frames/s): the default renderer (what a
    # scenario's [render] gives: noise 2, no blur) and the effects renderer used for detection
    default = SceneRenderer(camera, GroundScene(roads, seed=args.seed))
    for key, r in (("render_fps", default), ("render_fps_effects", renderer)):
        fps, cpu_fps, tiles = render_circle(r, rng)
        out[key], out[key.replace("fps", "fps_per_cpu_s")] = fps, cpu_fps
        out[key.replace("fps", "tiles_generated")] = tiles
    # detection quality on random frames
    tally = Tally()
    classify_s = 0.0
    for _ in range(args.frames):
        case = random_case(rng, camera)
        img = renderer.render(case.pose, case.target_ne, case.heading, rng)
        t0 = time.perf_counter()
        dets = classifier.detect(img, camera, case.pose.altitude_m)
        classify_s += time.perf_counter() - t0
        centre, corners = renderer.target_pixels(case.pose, case.target_ne, case.heading)
        score_frame(tally, camera, case, centre, corners, dets)
    out["classify_fps"] = round(args.frames / classify_s, 1)
    err = np.degrees(np.array(tally.bearing_errors_rad))
    out.update(
        detection_recall=round(tally.recall, 4),
        detection_precision=round(tally.precision, 4),
        bearing_error_deg_p50=float(np.percentile(err, 50)) if len(err) else float("nan"),
        bearing_error_deg_p95=float(np.percentile(err, 95)) if len(err) else float("nan"),
        frames=args.frames,
        frames_full=tally.full,
        frames_partial=tally.partial,
        frames_absent=tally.absent,
        detections=tally.detections,
        true_detections=tally.true_detections,
        tiles_cached=len(renderer.scene._tiles),
        tile_cache_mb=round(sum(t.nbytes for t in renderer.scene._tiles.values()) / 2**20, 1),
        peak_rss_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        load_after=" ".join(f"{x:.2f}" for x in os.getloadavg()),
    )
    report_json(out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
