"""What the live web view costs the frame path: the demo without the view against the demo with the
view open in a headless browser, same seed, side by side (alternating when ``--repeats`` > 1).

Each run is ``python -m companion.demo`` (the bundled sim and `companion run` as two processes);
the figure is the companion's ``frame_to_update_ms_p95`` (and p50) from its summary. With
``--screenshot PATH`` the browser saves the view once, mid-run (the README's picture).

Usage: ``benchmarks/web_view.py --json out/bench/web_view.json [--duration 90] [--repeats 1]
[--screenshot docs/images/web.png]``. Prints and writes JSON: ``{"runs": [{"view", "frame_to_
update_ms_p50", "frame_to_update_ms_p95", "view_updates_per_s", "fraction_time_target_in_footprint",
"load_before", "load_after", ...}], "p95_without_ms", "p95_with_ms", "p95_rise_ms"}`` (medians over
repeats).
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


def _serving(url: str) -> bool:
    try:
        with urllib.request.urlopen(url + "state.json", timeout=2):
            return True
    except OSError:
        return False


def measure_update_rate(browser: HeadlessChromium, wait_s: float = 5.0, span_s: float = 10.0):
    """Server-Sent Event updates the page handled per second of wall time."""
    time.sleep(wait_s)
    u0, t0 = browser.js("(window.viewStats || {}).updates || 0"), time.monotonic()
    time.sleep(span_s)
    u1, t1 = browser.js("(window.viewStats || {}).updates || 0"), time.monotonic()
    return (u1 - u0) / (t1 - t0)


def run_demo(out: Path, duration_s: float, seed: int, view: bool, shot: Path | None) -> dict:
    """One demo; with ``view`` a headless browser keeps the page open for the whole flight."""
    cmd = [sys.executable, "-m", "companion.demo", "--out", str(out), "--duration", str(duration_s)]
    cmd += ["--seed", str(seed), "--web-port", "0" if view else "-1"]
    load_before = _load()
    log_path = out.with_suffix(".log")
    out.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True)
        browser, rate = None, None
        try:
            if view:
                url = None
                deadline = time.monotonic() + 60
                while url is None and time.monotonic() < deadline and proc.poll() is None:
                    m = VIEW_LINE.search(log_path.read_text())
                    url = m.group(1) if m else None
                    time.sleep(0.2)
                while url and not _serving(url) and proc.poll() is None:
                    time.sleep(0.2)
                if url and proc.poll() is None:
                    browser = HeadlessChromium()
                    browser.open(url)
                    rate = measure_update_rate(browser)
                    if shot is not None:
                        time.sleep(max(0.0, duration_s * 0.5 - 15.0))
                        browser.screenshot(shot)
            proc.wait(timeout=duration_s * 3 + 300)
        finally:
            if browser is not None:
                browser.close()
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    if proc.returncode != 0:
        raise SystemExit(f"demo failed ({proc.returncode}): see {log_path}")
    s = json.loads((out / "summary.json").read_text())
    comp = json.loads((out / "companion" / "summary.json").read_text())
    return {
        "view": view,
        "browser_connected": browser is not None,
        "view_updates_per_s": rate,
        "frame_to_update_ms_p50": comp["frame_to_update_ms_p50"],
        "frame_to_update_ms_p95": comp["frame_to_update_ms_p95"],
        "fraction_time_target_in_footprint": s["fraction_time_target_in_footprint"],
        "rms_position_error_m_after_acquisition": s["rms_position_error_m_after_acquisition"],
        "frames_processed": s["frames_processed"],
        "web_view": s.get("web_view"),
        "load_before": load_before,
        "load_after": _load(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", type=Path, help="write the result here")
    p.add_argument("--duration", type=float, default=90.0, help="sim seconds per demo")
    p.add_argument("--repeats", type=int, default=1, help="pairs of runs (alternating)")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--screenshot", type=Path, help="save the view here once, mid-run")
    args = p.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory(prefix="web-view-bench-") as tmp:
        for r in range(args.repeats):
            for view in (False, True):
                shot = args.screenshot if view and r == 0 else None
                out = Path(tmp) / f"run{r}-{'view' if view else 'none'}"
                runs.append(run_demo(out, args.duration, args.seed, view, shot))

    def p95(view: bool) -> float:
        return float(np.median([x["frame_to_update_ms_p95"] for x in runs if x["view"] == view]))

    result = {
        "duration_s": args.duration,
        "seed": args.seed,
        "runs": runs,
        "p95_without_ms": p95(False),
        "p95_with_ms": p95(True),
        "p95_rise_ms": p95(True) - p95(False),
    }
    report_json(result, args.json, ("p95_without_ms", "p95_with_ms", "p95_rise_ms"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
