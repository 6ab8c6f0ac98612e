"""The companion's per-frame work, stage by stage, on frames the simulator renders: p50 / p95 ms.

    .venv/bin/python benchmarks/frame_path.py --json out/bench/frame_path.json [--sim-s 40]

The demo scenario (``configs/scenarios/demo.toml``: its camera, classifier, tracker and the
``quadrature`` entropy), two lockstep flights (kinematic vehicle, rendered camera, every frame,
``--sim-s`` each): ``search``, the demo as it is (its first loiter never sees the car: the prior
on the roads thinned by no-detections, a spread cloud, the entropy's component cubature), and
``tracking``, the car parked under that loiter with the prior box around it, off the road (the
frames after its first detection: a compact cloud, the entropy's grid). Per frame: ``classify``
(the colour classifier, timed apart on the same frame), ``update`` (``FrameTracker.update_frame``:
classify, predict, update, estimate: what `companion run`'s ``frame_to_update_ms`` covers after
the decode) and ``entropy``
(``FrameTracker.finish``: the step's entropy, after the update). Timings are per thread CPU
(``time.thread_time``) and wall: read the wall figures with the load printed beside them.
JSON: ``{"search" | "tracking": {"frames", "<stage>_ms": {"p50", "p95", "cpu_p50", "cpu_p95"}}}``.
"""

from __future__ import annotations

import os
import sys

# benchmarks/ holds scripts named like packages (camera.py): keep it off the import path
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # as the companion CLI does

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from companion.pipeline.builders import (  # noqa: E402
    build_filter,
    build_motion,
    build_sensor,
    estimator_name,
)
from companion.pipeline.config import load_companion_config  # noqa: E402
from companion.pipeline.tracker_loop import FrameTracker  # noqa: E402
from flightsim.scenario import load_scenario  # noqa: E402
from flightsim.sim import Simulation  # noqa: E402
from infotrack.bundled import SCENARIOS_DIR  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402

PARKED_NE = (-180.0, -20.0)  # under the demo's first loiter
EDITS = (
    ('start_ne_m = [0.0, 100.0]\nmotion = "road"',
     f'start_ne_m = [{PARKED_NE[0]}, {PARKED_NE[1]}]\nmotion = "static"'),
    ("centre_ne_m = [0.0, 150.0]", "centre_ne_m = [-150.0, -50.0]"),
    ("on_roads = true", "on_roads = false"),
)  # fmt: skip
STAGES = ("classify", "update", "entropy")


def parked_scenario(folder: Path) -> Path:
    """The demo scenario with the car parked where the first loiter's camera passes."""
    text = (SCENARIOS_DIR / "demo.toml").read_text()
    for old, new in EDITS:
        if old not in text:
            raise SystemExit(f"demo.toml: {old!r} not found (the benchmark's edit is stale)")
        text = text.replace(old, new)
    path = folder / "frame_path.toml"
    path.write_text(text)
    return path


def _timed(fn, *args):
    w, c = time.perf_counter(), time.thread_time()
    out = fn(*args)
    return out, (time.perf_counter() - w) * 1e3, (time.thread_time() - c) * 1e3


def fly(path: Path, sim_s: float, seed: int) -> dict[str, dict[str, list[tuple[float, float]]]]:
    """(wall, cpu) ms of each stage of every frame, before and after the first detection."""
    cfg = load_companion_config(path)
    motion = build_motion(cfg)
    tracker = FrameTracker(
        build_filter(cfg, motion, np.random.default_rng(seed)),
        build_sensor(cfg),
        cfg.classifier,
        cfg.camera,
        estimator_name(cfg),
    )
    sim = Simulation(load_scenario(path), vehicle="kinematic", camera="rendered")
    sim.reset(seed=seed)
    out: dict[str, dict[str, list]] = {p: {s: [] for s in STAGES} for p in ("search", "tracking")}
    while sim.time_s < sim_s:
        for fr in sim.tick():
            rng = cfg.camera.viewing_range(fr.pose)
            _, cw, cc = _timed(tracker.classifier.detect, fr.image, cfg.camera, rng)
            step, uw, uc = _timed(tracker.update_frame, fr.time_s, fr.image, fr.pose)
            if step is None:
                continue
            _, ew, ec = _timed(tracker.finish, step)
            phase = "search" if tracker.first_detection_s is None else "tracking"
            for stage, v in zip(STAGES, ((cw, cc), (uw, uc), (ew, ec)), strict=True):
                out[phase][stage].append(v)
    return out


def summarise(times: dict[str, dict[str, list]]) -> dict:
    res = {}
    for phase, stages in times.items():
        n = len(stages["update"])
        row: dict = {"frames": n}
        for stage, v in stages.items():
            if not v:
                continue
            a = np.array(v)
            row[f"{stage}_ms"] = {
                "p50": float(np.percentile(a[:, 0], 50)),
                "p95": float(np.percentile(a[:, 0], 95)),
                "cpu_p50": float(np.percentile(a[:, 1], 50)),
                "cpu_p95": float(np.percentile(a[:, 1], 95)),
            }
        res[phase] = row
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, metavar="PATH", help="write the result here")
    ap.add_argument("--sim-s", type=float, default=40.0, help="sim seconds of each flight")
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    searching = fly(SCENARIOS_DIR / "demo.toml", args.sim_s, args.seed)["search"]
    with tempfile.TemporaryDirectory() as tmp:
        tracking = fly(parked_scenario(Path(tmp)), args.sim_s, args.seed)["tracking"]
    out = summarise({"search": searching, "tracking": tracking})
    out["load_average"] = list(os.getloadavg())
    out["sim_s"] = args.sim_s
    report_json(out, args.json, ("search", "tracking", "load_average"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
