"""What the live web view costs the frame path, measured inside one flight: `make demo`'s flight
(``python -m companion.demo``, the bundled sim and `companion run --web` as two processes) with a
headless browser that opens the view and leaves it (``about:blank``) in turn, every
``--window`` seconds. Frames are split by the windows' sim times (read from the view's
``/state.json`` at each switch; the first ``--settle`` seconds of each window are left out) and
the companion's per-frame ``frame_to_update_ms`` (steps.jsonl) is compared: view open against
view closed, same flight, same minutes. Whole demos with and without the view differ by more
than the view costs (their p95 ranged 18-27 ms on one seed): the flight itself (detections,
re-seeds, the planner's load) moves it.

Also measured while the view is open: the page's Server-Sent Event updates per second (from the
page's ``window.viewStats``). With ``--screenshot PATH`` the browser saves the view once (a
256-colour PNG: the README's picture).

Also per window: the CPU cores used by the browser (chromedriver and all it started), the
companion (with its planner process) and the simulator, from /proc: where the cores go.

Usage: ``benchmarks/web_view.py --json out/bench/web_view.json [--duration 180] [--window 15]
[--settle 2] [--nice 0] [--scenario PATH] [--screenshot docs/images/web.png]``. Prints and
writes JSON: ``{"open": {"frames", "frame_to_update_ms_p50", "frame_to_update_ms_p95"},
"closed": {...}, "p95_rise_ms", "p50_rise_ms", "view_updates_per_s", "cpu_cores_open",
"cpu_cores_closed", "windows", "demo": {summary figures}, "load_before", "load_after",
"browser_nice", "scenario"}``. ``--nice 19`` runs the browser at the lowest CPU priority, a
stand-in for the operator's own computer, where a real view is opened.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

# benchmarks/camera.py would shadow the camera package when this file runs as a script
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import numpy as np  # noqa: E402

from companion.web.headless import HeadlessChromium  # noqa: E402
from infotrack.runlog import report_json  # noqa: E402

VIEW_LINE = re.compile(r"live view at (http://127\.0\.0\.1:\d+/)")


def _load() -> float:
    return os.getloadavg()[0]


def sim_time(url: str) -> float | None:
    """The sim time of the companion's latest frame (None until there is one)."""
    try:
        with urllib.request.urlopen(url + "state.json", timeout=5) as resp:
            return json.loads(resp.read()).get("time_s")
    except OSError:
        return None


def small_png(path: Path) -> None:
    """The screenshot as a 256-colour PNG (a third of the size; Pillow comes with matplotlib)."""
    try:
        from PIL import Image
    except ImportError:
        return
    with Image.open(path) as img:
        small = img.convert("RGB").quantize(256)
    small.save(path, optimize=True)


CLK_TCK = os.sysconf("SC_CLK_TCK")


def processes() -> dict[int, tuple[int, str, float]]:
    """pid -> (parent pid, command line, CPU seconds used so far, user + system)."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            cmd = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(stat.parent.name)] = (
            int(fields[1]),
            cmd,
            (int(fields[11]) + int(fields[12])) / CLK_TCK,
        )
    return out


def descendants(procs: dict[int, tuple[int, str, float]], root: int) -> set[int]:
    """``root`` and every process below it."""
    tree, grew = {root}, True
    while grew:
        more = {pid for pid, (ppid, _, _) in procs.items() if ppid in tree} - tree
        tree |= more
        grew = bool(more)
    return tree


def cpu_now(demo_pid: int, browser_pid: int) -> dict[str, float]:
    """CPU seconds used so far by the demo's processes (the companion with its planner
    process, the simulator) and by the browser (chromedriver and everything it started):
    where the cores go while the view is open."""
    procs = processes()
    demo, browser = descendants(procs, demo_pid), descendants(procs, browser_pid)
    sums = dict.fromkeys(("browser", "companion", "sim"), 0.0)
    for pid, (_, cmd, cpu) in procs.items():
        if pid in browser:
            sums["browser"] += cpu
        elif pid in demo and "flightsim" in cmd:
            sums["sim"] += cpu
        elif pid in demo and pid != demo_pid:
            sums["companion"] += cpu
    return sums


def updates(browser: HeadlessChromium) -> int:
    return int(browser.js("(window.viewStats || {}).updates || 0"))


def alternate(
    proc: subprocess.Popen, url: str, browser: HeadlessChromium, window_s: float, shot: Path | None
) -> tuple[list[tuple[float, float, bool]], list[float]]:
    """Open and leave the view in turn until the demo ends: the windows' sim-time spans (start,
    end, open?, {process group: CPU cores used}) and the page's update rates of the open
    windows."""
    windows, rates = [], []
    is_open, k = False, 0
    start = sim_time(url)
    while proc.poll() is None and start is not None:
        is_open = not is_open
        if is_open:
            browser.open(url)
        else:
            browser.open("about:blank")
        wall0, cpu0 = time.monotonic(), cpu_now(proc.pid, browser.pid)
        u0 = None
        while proc.poll() is None and time.monotonic() - wall0 < window_s:
            time.sleep(0.5)
            if is_open and u0 is None and time.monotonic() - wall0 >= 2.0:
                u0, t0 = updates(browser), time.monotonic()
        if is_open and u0 is not None and proc.poll() is None:
            rates.append((updates(browser) - u0) / (time.monotonic() - t0))
            if shot is not None and k == 2:
                small_png(browser.screenshot(shot))
        end = sim_time(url)
        if end is None:
            break
        wall, cpu1 = time.monotonic() - wall0, cpu_now(proc.pid, browser.pid)
        cores = {k: round((cpu1[k] - cpu0[k]) / wall, 3) for k in cpu1}
        windows.append((start, end, is_open, cores))
        start, k = end, k + 1
    return windows, rates


def split_frames(
    steps: Path, windows: list[tuple[float, float, bool]], settle_s: float
) -> dict[bool, list[float]]:
    """frame_to_update_ms of the frames in open and in closed windows (settling time left out)."""
    out: dict[bool, list[float]] = {True: [], False: []}
    frames = []
    for line in steps.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if rec.get("kind") == "frame" and rec.get("frame_to_update_ms") is not None:
            frames.append((rec["time_s"], rec["frame_to_update_ms"]))
    for t0, t1, is_open, _ in windows:
        out[is_open] += [ms for t, ms in frames if t0 + settle_s <= t < t1]
    return out


def mean_cores(windows: list, is_open: bool) -> dict[str, float]:
    """Mean CPU cores used by each process group over the open (or closed) windows."""
    rows = [w[3] for w in windows if w[2] is is_open]
    return {k: round(float(np.mean([r[k] for r in rows])), 3) for k in rows[0]} if rows else {}


def stats(ms: list[float]) -> dict[str, float | int | None]:
    if not ms:
        return {"frames": 0, "frame_to_update_ms_p50": None, "frame_to_update_ms_p95": None}
    return {
        "frames": len(ms),
        "frame_to_update_ms_p50": float(np.percentile(ms, 50)),
        "frame_to_update_ms_p95": float(np.percentile(ms, 95)),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", type=Path, help="write the result here")
    p.add_argument("--duration", type=float, default=180.0, help="sim seconds of the demo")
    p.add_argument("--window", type=float, default=15.0, help="seconds open, then closed, ...")
    p.add_argument("--settle", type=float, default=2.0, help="seconds left out after a switch")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--scenario", type=Path, help="the demo's scenario (default: the demo's own)")
    p.add_argument("--nice", type=int, default=0, help="the browser's CPU priority (0-19)")
    p.add_argument("--screenshot", type=Path, help="save the view here once (PNG)")
    args = p.parse_args(argv)
    load_before = _load()
    with tempfile.TemporaryDirectory(prefix="web-view-bench-") as tmp:
        out = Path(tmp) / "demo"
        cmd = [sys.executable, "-m", "companion.demo", "--out", str(out)]
        cmd += ["--duration", str(args.duration), "--seed", str(args.seed), "--web-port", "0"]
        if args.scenario is not None:
            cmd += ["--scenario", str(args.scenario)]
        log_path = Path(tmp) / "demo.log"
        browser = None
        with log_path.open("w") as log:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True)
            try:
                url, deadline = None, time.monotonic() + 120
                while url is None and time.monotonic() < deadline and proc.poll() is None:
                    m = VIEW_LINE.search(log_path.read_text())
                    url = m.group(1) if m else None
                    time.sleep(0.2)
                while url and sim_time(url) is None and proc.poll() is None:
                    time.sleep(0.2)
                if url is None or proc.poll() is not None:
                    raise SystemExit(f"the demo's view did not come up:\n{log_path.read_text()}")
                browser = HeadlessChromium(nice=args.nice)
                windows, rates = alternate(proc, url, browser, args.window, args.screenshot)
                proc.wait(timeout=args.duration * 3 + 300)
            finally:
                if browser is not None:
                    browser.close()
                if proc.poll() is None:
                    proc.kill()
                    proc.wait(timeout=10)
        if proc.returncode != 0:
            raise SystemExit(f"demo failed ({proc.returncode}):\n{log_path.read_text()[-3000:]}")
        split = split_frames(out / "companion" / "steps.jsonl", windows, args.settle)
        demo = json.loads((out / "summary.json").read_text())
    opened, closed = stats(split[True]), stats(split[False])

    def rise(key: str) -> float | None:
        a, b = opened[key], closed[key]
        return None if a is None or b is None else a - b

    result = {
        "duration_s": args.duration,
        "seed": args.seed,
        "window_s": args.window,
        "settle_s": args.settle,
        "browser_nice": args.nice,
        "scenario": str(args.scenario) if args.scenario else None,
        "open": opened,
        "closed": closed,
        "p95_rise_ms": rise("frame_to_update_ms_p95"),
        "p50_rise_ms": rise("frame_to_update_ms_p50"),
        "view_updates_per_s": float(np.median(rates)) if rates else None,
        "view_updates_per_s_min": float(np.min(rates)) if rates else None,
        "cpu_cores_open": mean_cores(windows, True),
        "cpu_cores_closed": mean_cores(windows, False),
        "windows": windows,
        "demo": {
            k: demo.get(k)
            for k in (
                "frame_to_update_ms_p95",
                "fraction_time_target_in_footprint",
                "rms_position_error_m_after_acquisition",
                "frames_processed",
                "frames_dropped",
                "web_view",
            )
        },
        "load_before": load_before,
        "load_after": _load(),
    }
    report_json(
        result,
        args.json,
        (
            "open",
            "closed",
            "p95_rise_ms",
            "p50_rise_ms",
            "view_updates_per_s",
            "cpu_cores_open",
            "cpu_cores_closed",
            "load_after",
        ),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
