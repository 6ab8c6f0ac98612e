"""``python -m camera example``: write an example frame and its footprint drawn on the map.

Reads only the camera's own tables of a scenario (``[camera]``, ``[render]``, ``[classifier]``,
``[[world.roads]]``); ``none`` uses the defaults over the built-in 2 km test world.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from camera.classify import ColourClassifier, Detection
from camera.evaluate import demo_roads
from camera.geometry import CameraModel, Pose
from camera.render import SceneRenderer
from infotrack.bundled import SCENARIOS_DIR, resolve_bundled
from infotrack.config import ConfigError, UserError, in_file, load_toml
from infotrack.roads import roads_from_config


def load_camera_tables(scenario: str) -> tuple[str, dict[str, Any]]:
    """(path or 'none', raw TOML dict) of a scenario path, bundled name, or ``none``."""
    if scenario.lower() == "none":
        return "none", {}
    p = resolve_bundled(scenario, SCENARIOS_DIR)
    return str(p), load_toml(p)


def build(raw: dict[str, Any]) -> tuple[CameraModel, SceneRenderer, ColourClassifier]:
    """Camera, renderer and classifier from a scenario's tables (defaults where absent)."""
    camera = CameraModel.from_config(raw.get("camera"), "camera")
    world = raw.get("world")
    if world is not None and not isinstance(world, dict):
        raise ConfigError(f"key 'world': expected a table, got {world!r}")
    if world and "roads" in world:
        roads = roads_from_config(world["roads"], "world.roads")
    else:
        roads = demo_roads()
    renderer = SceneRenderer.from_config(camera, roads, raw.get("render"), "render")
    classifier = ColourClassifier.from_config(raw.get("classifier"), "classifier", renderer.target)
    return camera, renderer, classifier


def annotate(img: np.ndarray, dets: list[Detection], truth_px: np.ndarray) -> np.ndarray:
    """Frame with detections (green boxes) and the projected truth (magenta cross)."""
    out = img.copy()
    for d in dets:
        r = max(6, int(math.sqrt(d.area_px)))
        c = np.round(d.centroid_px).astype(int)
        cv2.rectangle(out, tuple(c - r), tuple(c + r), (0, 255, 0), 1)
    if np.all(np.isfinite(truth_px)):
        cv2.drawMarker(
            out, tuple(int(v) for v in np.round(truth_px)), (255, 0, 255), cv2.MARKER_CROSS, 14, 1
        )
    return out


def footprint_map(
    renderer: SceneRenderer, pose: Pose, target_ne: np.ndarray, max_px: int = 900
) -> np.ndarray:
    """Top-down map (north up) of the scene texture around the aircraft with the footprint
    (yellow), the aircraft and its heading (blue), the nadir point and the target (magenta)."""
    fp = renderer.camera.footprint(pose, max_range_m=renderer.max_range_m)
    pts = [pose.position_ned[:2][None, :], np.asarray(target_ne, float)[None, :]]
    if not fp.empty:
        pts.append(fp.polygon)
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0) - 40.0, allp.max(axis=0) + 40.0
    scene = renderer.scene
    extent = float(np.max(hi - lo))
    key = scene.cover(lo, hi, max_px)
    mosaic = scene.mosaic(*key)
    top, left, s = scene.mosaic_origin(key)

    def to_px(ne: np.ndarray) -> np.ndarray:
        ne = np.atleast_2d(ne)
        return np.column_stack([(ne[:, 1] - left) / s - 0.5, (top - ne[:, 0]) / s - 0.5])

    r0, c0 = int((top - hi[0]) / s), int((lo[1] - left) / s)
    r1, c1 = math.ceil((top - lo[0]) / s), math.ceil((hi[1] - left) / s)
    img = mosaic.copy()
    if not fp.empty:
        poly = np.round(to_px(fp.polygon) * 16).astype(np.int32)
        cv2.polylines(img, [poly], True, (0, 255, 255), 2, cv2.LINE_AA, 4)
    a = to_px(pose.position_ned[:2])[0]
    hdg = np.array([math.sin(pose.yaw), -math.cos(pose.yaw)])  # map x = east, y = south
    tip = a + hdg * 25.0 / s
    cv2.arrowedLine(
        img,
        tuple(int(v) for v in a),
        tuple(int(v) for v in tip),
        (255, 80, 0),
        2,
        cv2.LINE_AA,
        0,
        0.3,
    )
    nadir = to_px(pose.position_ned[:2])[0]
    cv2.circle(img, tuple(int(v) for v in nadir), 4, (255, 80, 0), -1, cv2.LINE_AA)
    t = to_px(target_ne)[0]
    cv2.circle(img, tuple(int(v) for v in t), 6, (255, 0, 255), 2, cv2.LINE_AA)
    crop = img[max(r0, 0) : r1, max(c0, 0) : c1]
    bar_m = 10.0 ** math.floor(math.log10(max(extent / 4.0, 1.0)))
    bar_px = int(bar_m / s)
    h = crop.shape[0]
    cv2.line(crop, (10, h - 12), (10 + bar_px, h - 12), (255, 255, 255), 3)
    cv2.putText(
        crop, f"{bar_m:g} m", (12, h - 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1
    )
    return np.ascontiguousarray(crop)


def run(args: argparse.Namespace) -> int:
    """Render one frame at the given pose, detect, and write frame.png, frame_detections.png,
    footprint_map.png and example.json into ``--out``."""
    path, raw = load_camera_tables(args.scenario)
    camera, renderer, classifier = in_file(path, lambda: build(raw))
    for name in ("altitude_m", "roll_deg", "pitch_deg", "yaw_deg", "north_m", "east_m"):
        if not math.isfinite(getattr(args, name)):
            raise UserError(f"--{name.replace('_', '-')}: must be finite")
    if args.altitude_m <= 0.0:
        raise UserError(f"--altitude-m: must be > 0, got {args.altitude_m}")
    pose = Pose(
        np.array([args.north_m, args.east_m, -args.altitude_m]),
        math.radians(args.roll_deg),
        math.radians(args.pitch_deg),
        math.radians(args.yaw_deg),
    )
    if args.target_ne is not None:
        target = np.asarray(args.target_ne, float)
    else:  # a little off the image centre
        ground, ok = camera.back_project(
            pose, np.array([[0.6 * camera.width, 0.45 * camera.height]])
        )
        target = ground[0] if ok[0] else pose.position_ned[:2]
    heading = math.radians(args.target_heading_deg)
    img = renderer.render(pose, target, heading, np.random.default_rng(args.seed))
    dets = classifier.detect(img, camera, camera.viewing_range(pose))
    truth_px, _ = renderer.target_pixels(pose, target, heading)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create: {exc.strerror or exc}") from None
    cv2.imwrite(str(out / "frame.png"), img)
    cv2.imwrite(str(out / "frame_detections.png"), annotate(img, dets, truth_px))
    cv2.imwrite(str(out / "footprint_map.png"), footprint_map(renderer, pose, target))
    fp = camera.footprint(pose)
    true_bearing, _ = camera.predicted_bearing(pose, target[None, :])
    summary = {
        "scenario": path,
        "pose": {
            "position_ned_m": pose.position_ned.tolist(),
            "roll_deg": args.roll_deg,
            "pitch_deg": args.pitch_deg,
            "yaw_deg": args.yaw_deg,
        },
        "target_ne_m": target.tolist(),
        "target_px": truth_px.tolist(),
        "target_in_footprint": bool(camera.in_footprint(pose, target[None, :])[0]),
        "true_bearing_deg": np.degrees(true_bearing[0]).tolist(),
        "footprint_ne_m": fp.polygon.tolist(),
        "footprint_clipped": fp.clipped,
        "detections": [
            {
                "centroid_px": d.centroid_px.tolist(),
                "area_px": d.area_px,
                "score": d.score,
                "bearing_deg": np.degrees(d.bearing).tolist(),
            }
            for d in dets
        ],
    }
    (out / "example.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(
        f"wrote {out}/frame.png, frame_detections.png, footprint_map.png, example.json "
        f"({len(dets)} detection(s))"
    )
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "example",
        help="write an example camera frame and its footprint on the map (PNG)",
        description=run.__doc__,
    )
    p.add_argument("scenario", help="scenario TOML path, bundled name (paper-sim2) or 'none'")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--altitude-m", type=float, default=150.0)
    p.add_argument("--roll-deg", type=float, default=22.0, help="bank, + = right wing down")
    p.add_argument("--pitch-deg", type=float, default=0.0)
    p.add_argument("--yaw-deg", type=float, default=45.0, help="heading from north")
    p.add_argument("--north-m", type=float, default=0.0)
    p.add_argument("--east-m", type=float, default=0.0)
    p.add_argument(
        "--target-ne",
        type=float,
        nargs=2,
        metavar=("NORTH_M", "EAST_M"),
        default=None,
        help="target position (default: near the image centre)",
    )
    p.add_argument("--target-heading-deg", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.set_defaults(func=run)
