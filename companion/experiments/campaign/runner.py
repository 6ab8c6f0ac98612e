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
    pool_restarts: int = 0  # local pools opened again after a worker died


WORKER_DEATHS_WITHOUT_PROGRESS = 3  # pool deaths in a row with no run finished: give up


def worker_died(exc: BaseException) -> bool:
    """True when a run's future failed because its worker process died (killed, OOM, crash),
    not because the run raised: a local pool is then broken and every unfinished run is lost."""
    from concurrent.futures.process import BrokenProcessPool

    return isinstance(exc, BrokenProcessPool)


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
    else one opened from ``kind`` / ``workers`` / ``scheduler``) and return every result.

    A worker that dies mid-run breaks a local pool: the runs it lost are run again on a new
    pool (their results are functions of their descriptions, so the lines are the same as an
    undisturbed campaign's), for as long as runs finish between deaths; after
    ``WORKER_DEATHS_WITHOUT_PROGRESS`` deaths in a row without one they are reported failed.
    Dask reschedules a dead worker's task itself (``distributed.scheduler.allowed-failures``).
    """
    t0 = time.monotonic()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create directory: {exc.strerror}") from None
    path = out / RESULTS
    writer = ResultWriter(path)  # first: the lock, then the read (which may cut a partial line)
    failed: list[tuple[str, str]] = []
    restarts = 0
    try:
        done = read_results(path)
        todo = sorted((r for r in campaign.runs if r.id not in done), key=lambda r: -r.work())
        skipped = len(campaign.runs) - len(todo)
        if todo:
            bar = Progress(len(campaign.runs), skipped, progress)
            with contextlib.ExitStack() as stack:
                stack.callback(bar.close)
                pending, deaths_in_a_row = todo, 0
                while pending:
                    with contextlib.ExitStack() as pool:
                        ex = executor or pool.enter_context(open_executor(kind, workers, scheduler))
                        finished_before = len(done)
                        lost = _run_batch(ex, pending, writer, done, failed, bar, on_result)
                    if not lost:
                        break
                    deaths_in_a_row = 0 if len(done) > finished_before else deaths_in_a_row + 1
                    if executor is not None or deaths_in_a_row >= WORKER_DEATHS_WITHOUT_PROGRESS:
                        why = "a worker process died" + (
                            "" if executor is not None else f" {deaths_in_a_row} times in a row"
                        )
                        for run in lost:
                            failed.append((run.id, f"BrokenProcessPool: {why}"))
                            bar.update(False)
                        log.error("%s: %d runs not finished", why, len(lost))
                        break
                    restarts += 1
                    log.warning(
                        "a worker process died: %d unfinished runs go to a new pool", len(lost)
                    )
                    pending = lost
    finally:
        writer.close()
    records = [done[r.id] for r in campaign.runs if r.id in done]
    wanted = {r.id for r in campaign.runs}
    foreign = sum(rid not in wanted for rid in done)
    return CampaignOutcome(
        records,
        len(todo) - len(failed),
        skipped,
        failed,
        foreign,
        time.monotonic() - t0,
        restarts,
    )


def _run_batch(
    ex: Executor,
    runs: list[RunSpec],
    writer: ResultWriter,
    done: dict[str, dict[str, Any]],
    failed: list[tuple[str, str]],
    bar: Progress,
    on_result: Callable[[dict[str, Any]], None] | None,
) -> list[RunSpec]:
    """Submit ``runs`` to ``ex`` and take each result as it finishes (appended, counted); the
    runs a dead worker took with it are returned, in the order given, to be run again."""
    futures: dict[Future[dict[str, Any]], RunSpec] = {}
    lost: set[str] = set()
    for i, r in enumerate(runs):
        try:
            futures[ex.submit(execute, r)] = r
        except Exception as exc:  # the pool broke while the runs were being handed to it
            if not worker_died(exc):
                raise
            lost.update(x.id for x in runs[i:])
            break
    for fut in as_completed(futures):
        run = futures[fut]
        try:
            rec = fut.result()
        except Exception as exc:
            if worker_died(exc):
                lost.add(run.id)
                continue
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
    return [r for r in runs if r.id in lost]
