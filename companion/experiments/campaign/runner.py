"""Running a campaign: its unfinished runs on an executor, each result appended to
``OUT/results.jsonl``, with a progress bar.

Each finished run is one JSON line appended by a single ``os.write`` of the complete line on an
``O_APPEND`` descriptor (only the parent writes). A rerun with the same --out first cuts a
truncated last line (a kill mid-write), then skips every run whose id is in the file, so nothing
finished is lost or repeated.

Determinism: a run's result depends only on its description; the seed enters ``run_one``, which
draws every random stream from a child ``SeedSequence`` of that seed and ``Simulation.reset(seed)``.
``execute`` is what the workers run (submitted by reference: it stays at module level).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from companion.experiments.campaign.executors import open_executor
from companion.experiments.campaign.grid import Campaign, RunSpec
from infotrack.config import UserError

log = logging.getLogger(__name__)

RESULTS = "results.jsonl"


def execute(run: RunSpec) -> dict[str, Any]:
    """Run one grid point; the JSON record of its result (everything but ``wall_s`` and ``cpu_s``
    is a function of the run's description)."""
    from companion.experiments.sim_runner import run_one

    t0, c0 = time.perf_counter(), time.process_time()
    runlog, metrics = run_one(
        run.experiment,
        run.experiment.controllers[0],
        run.seed,
        n_particles=run.particles,
        fidelity=run.fidelity,
        duration_s=run.duration_s,
        road_prior=run.road_prior,
    )
    return {
        "id": run.id,
        "scenario": run.scenario,
        "controller": run.controller,
        "horizon_steps": run.horizon_steps,
        "particles": run.particles,
        "seed": run.seed,
        "metrics": metrics,
        "steps": len(runlog.time_s),
        "final_entropy": runlog.entropy[-1] if runlog.entropy else None,
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
        "config": run.describe(),
    }


def read_results(path: Path) -> dict[str, dict[str, Any]]:
    """Finished runs by id. A truncated last line (killed mid-write) is cut from the file so the
    next append starts a fresh line; a complete line that is not a result is a UserError."""
    if not path.exists():
        return {}
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror}") from None
    end = data.rfind(b"\n") + 1
    if end < len(data):
        log.warning("%s: dropping a truncated last line (%d bytes)", path, len(data) - end)
        with path.open("r+b") as fh:
            fh.truncate(end)
    done: dict[str, dict[str, Any]] = {}
    for i, line in enumerate(data[:end].splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            rid = rec["id"]
        except (ValueError, KeyError, TypeError):
            raise UserError(f"{path}:{i}: not a campaign result line") from None
        done.setdefault(rid, rec)
    return done


class ResultWriter:
    """Appends one complete JSON line per result with a single write on an O_APPEND descriptor.
    Holds an exclusive lock on the file: a second campaign on the same directory is refused
    (it would run the same unfinished runs again)."""

    def __init__(self, path: Path) -> None:
        import fcntl

        try:
            self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except OSError as exc:
            raise UserError(f"{path}: cannot write: {exc.strerror}") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            raise UserError(f"{path}: another campaign is writing it") from None

    def append(self, record: dict[str, Any]) -> None:
        line = (json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n").encode()
        n = os.write(self.fd, line)
        if n != len(line):  # a regular file takes it whole; else the rest (a rerun cuts a tail)
            os.write(self.fd, line[n:])

    def close(self) -> None:
        os.close(self.fd)


class Progress:
    """A one-line progress bar on a terminal (nothing otherwise)."""

    def __init__(self, total: int, skipped: int, stream: TextIO | None) -> None:
        self.total, self.skipped, self.done, self.failed = total, skipped, 0, 0
        self.stream = stream if stream is not None and stream.isatty() else None
        self.t0 = time.monotonic()
        self.draw()

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += not ok
        self.draw()

    def draw(self) -> None:
        if self.stream is None:
            return
        n = self.total - self.skipped
        frac = self.done / n if n else 1.0
        width = 30
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        eta = ""
        if 0 < self.done < n:
            left = (time.monotonic() - self.t0) / self.done * (n - self.done)
            eta = f", eta {int(left // 60)}m{int(left % 60):02d}s"
        failed = f", {self.failed} failed" if self.failed else ""
        self.stream.write(
            f"\r[{bar}] {self.done}/{n} runs ({self.skipped} already done{failed}{eta})  "
        )
        self.stream.flush()

    def close(self) -> None:
        if self.stream is not None:
            self.stream.write("\n")
            self.stream.flush()


@dataclass
class CampaignOutcome:
    """What a call of ``run_campaign`` did."""

    records: list[dict[str, Any]]  # the campaign's results, in grid order
    ran: int
    skipped: int
    failed: list[tuple[str, str]]  # (run id, error line)
    foreign: int  # lines in the results file that belong to no run of this campaign
    wall_s: float


def run_campaign(
    campaign: Campaign,
    out: Path,
    executor: Executor | None = None,
    *,
    kind: str = "local",
    workers: int = 1,
    scheduler: str | None = None,
    progress: TextIO | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> CampaignOutcome:
    """Run the campaign's unfinished runs into ``out/results.jsonl`` (on ``executor`` if given,
    else one opened from ``kind`` / ``workers`` / ``scheduler``) and return every result."""
    t0 = time.monotonic()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create directory: {exc.strerror}") from None
    path = out / RESULTS
    writer = ResultWriter(path)  # first: the lock, then the read (which may cut a partial line)
    failed: list[tuple[str, str]] = []
    try:
        done = read_results(path)
        todo = sorted((r for r in campaign.runs if r.id not in done), key=lambda r: -r.work())
        skipped = len(campaign.runs) - len(todo)
        if todo:
            bar = Progress(len(campaign.runs), skipped, progress)
            with contextlib.ExitStack() as stack:
                stack.callback(bar.close)
                ex = executor or stack.enter_context(open_executor(kind, workers, scheduler))
                futures: dict[Future[dict[str, Any]], RunSpec] = {
                    ex.submit(execute, r): r for r in todo
                }
                for fut in as_completed(futures):
                    run = futures[fut]
                    try:
                        rec = fut.result()
                    except Exception as exc:
                        msg = f"{type(exc).__name__}: {exc}".splitlines()[0]
                        failed.append((run.id, msg))
                        log.error("run %s (%s seed %d) failed: %s", run.id, run.cell, run.seed, msg)
                        bar.update(False)
                        continue
                    writer.append(rec)
                    done[rec["id"]] = rec
                    if on_result is not None:
                        on_result(rec)
                    bar.update(True)
    finally:
        writer.close()
    records = [done[r.id] for r in campaign.runs if r.id in done]
    wanted = {r.id for r in campaign.runs}
    foreign = sum(rid not in wanted for rid in done)
    return CampaignOutcome(
        records, len(todo) - len(failed), skipped, failed, foreign, time.monotonic() - t0
    )
