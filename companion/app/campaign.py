"""`companion campaign CAMPAIGN.toml`: a Monte Carlo grid of seeded experiment runs.

A campaign file (``configs/campaigns/``, keys in configs/README.md) declares a grid
scenario x controller x horizon x particles x seeds; every point is one ``sim_experiments.run_one``
call. Runs go to a ``concurrent.futures.Executor``: ``local`` = ``ProcessPoolExecutor`` (spawned
workers), ``dask`` = a ``dask.distributed`` client's executor (a LocalCluster on 127.0.0.1, or the
scheduler given); the submit / ``as_completed`` / append path is the same for both.

Each finished run is one JSON line appended to ``OUT/results.jsonl`` by a single ``os.write`` of the
complete line on an ``O_APPEND`` descriptor (only the parent writes). A rerun with the same --out
first cuts a truncated last line (a kill mid-write), then skips every run whose id is in the file:
the id is a hash of everything that defines the run (scenario file contents, prior, controller,
horizon, particles, seed, duration, fidelity), so nothing finished is lost or repeated, and editing
the campaign reruns only what changed.

Determinism: a run's result depends only on its description; the seed enters ``run_one``, which
draws every random stream from a child ``SeedSequence`` of that seed and ``Simulation.reset(seed)``.
Runs of one seed are paired across cells (same truth and prior). Workers run BLAS single-threaded.

At the end: ``aggregate.csv`` / ``aggregate.md`` (per cell and metric: n, mean and the t-based
95 % interval of the mean), ``cost_vs_horizon.png`` and ``summary.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import hashlib
import json
import logging
import math
import os
import re
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from camera.config import (
    ConfigError,
    Field,
    UserError,
    check_value,
    in_file,
    load_toml,
    read_table,
)
from companion.app.sim_experiments import METRICS, ControllerSpec, ExperimentSpec, paper_specs
from companion.planning.rhc import MODES, TIE_BREAKS, RhcConfig

log = logging.getLogger(__name__)

CAMPAIGNS_DIR = Path(__file__).resolve().parents[2] / "configs" / "campaigns"
RESULTS = "results.jsonl"
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
EXPERIMENTS = ("sim2", "sim3", "sim4")

TOP_FIELDS = (
    Field("name", str, doc="campaign name (default --out is out/campaign-NAME)"),
    Field("description", str, ""),
    Field("seeds", int, lo=1, hi=100_000, doc="seeds per cell"),
    Field("first_seed", int, 1, lo=0),
    Field("fidelity", str, "paper", choices=("paper", "full")),
    Field("metric", str, "time_avg_cost", choices=METRICS, doc="the plotted metric"),
    Field("reference", str, "", doc="controller the others are compared with, seed by seed"),
)
GRID_FIELDS = (
    Field("scenarios", list),
    Field("controllers", list),
    Field("horizon_steps", list, [6]),
    Field("particles", list, [500]),
)
SCENARIO_FIELDS = (
    Field("experiment", str, None, choices=(None, *EXPERIMENTS)),
    Field("scenario", str, None),
    Field("prior", str, "box", choices=("box", "road")),
    Field("duration_s", float, None, lo=0.0, lo_open=True),
    Field("cost_horizon_steps", int, None, lo=1),
)
CONTROLLER_FIELDS = (
    Field("kind", str, choices=("rhc", "proportional")),
    Field("n_u", int, 5, lo=1, hi=51),
    Field("n_c", int, 3, lo=1),
    Field("dt_s", float, None, lo=0.0, lo_open=True),
    Field("n_samples", int, 20, lo=2),
    Field("mode", str, "fast", choices=MODES),
    Field("tie_break", str, "intercept", choices=TIE_BREAKS),
    Field("adaptive", bool, False),
    Field("max_samples", int, 100, lo=2),
    Field("sample_batch", int, 10, lo=1),
    Field("gain_per_s", float, 0.5, lo=0.0, lo_open=True),
)
RHC_ONLY = ("n_u", "n_c", "dt_s", "n_samples", "mode", "tie_break", "adaptive", "max_samples")


# ---------------------------------------------------------------------------------------------
# the campaign file


@dataclass(frozen=True)
class RunSpec:
    """One point of the grid: everything ``execute`` needs (picklable, sent to a worker)."""

    scenario: str  # the cell's scenario label (a [scenarios.NAME] or a paper experiment)
    controller: str
    horizon_steps: int | None  # None: the controller has no planning horizon (proportional)
    particles: int
    seed: int
    experiment: ExperimentSpec  # one controller: the one of this run
    fidelity: str
    duration_s: float | None
    road_prior: bool
    scenario_sha256: str

    def describe(self) -> dict[str, Any]:
        """The JSON description the run id hashes (and each result line carries)."""
        exp = dataclasses.asdict(self.experiment)
        return {
            "scenario": self.scenario,
            "controller": self.controller,
            "horizon_steps": self.horizon_steps,
            "particles": self.particles,
            "seed": self.seed,
            "fidelity": self.fidelity,
            "duration_s": self.duration_s,
            "road_prior": self.road_prior,
            "scenario_sha256": self.scenario_sha256,
            "experiment": exp,
        }

    @property
    def id(self) -> str:
        text = json.dumps(self.describe(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:20]

    @property
    def cell(self) -> tuple[str, str, int | None, int]:
        return (self.scenario, self.controller, self.horizon_steps, self.particles)

    def work(self) -> float:
        """A rough relative cost, to start the longest runs first (better load balance)."""
        steps = float(self.duration_s or 100.0)
        c = self.experiment.controllers[0]
        if c.rhc is None:
            return steps * self.particles
        blocks = math.ceil(c.rhc.horizon_steps / c.rhc.n_c)
        candidates = c.rhc.n_u**blocks
        return steps * self.particles * (1.0 + candidates * c.rhc.n_samples * c.rhc.horizon_steps)


@dataclass(frozen=True)
class Campaign:
    """A validated campaign file: its settings and the runs of its grid, in grid order."""

    name: str
    description: str
    path: Path
    metric: str
    settings: dict[str, Any]
    runs: tuple[RunSpec, ...]
    reference: str | None = None


def resolve_campaign_path(path: str | Path) -> Path:
    """A path as given, or a bundled campaign name (``horizon``) in configs/campaigns/."""
    p = Path(path)
    if p.is_file():
        return p
    bundled = CAMPAIGNS_DIR / (p.name if p.suffix == ".toml" else f"{p.name}.toml")
    if not p.parent.parts and bundled.is_file():
        return bundled
    return p


def _list_of(value: list[Any], item: Field, where: str, *, unique: bool = True) -> list[Any]:
    """Check every element of a non-empty array (``where[i]`` names a bad one)."""
    if not value:
        raise ConfigError(f"key '{where}': must not be empty")
    out = [_check_item(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
    if unique and len(set(out)) != len(out):
        raise ConfigError(f"key '{where}': repeated entries in {value!r}")
    return out


def _check_item(value: Any, item: Field, key: str) -> Any:
    return check_value(value, dataclasses.replace(item, name=key), "")


def _scenario_spec(
    label: str, table: dict[str, Any] | None, base_dir: Path, specs: dict[str, ExperimentSpec]
) -> tuple[ExperimentSpec, dict[str, Any], str, float]:
    """The experiment of a grid scenario, its settings, the scenario file hash, its control dt."""
    from flightsim.scenario import load_scenario, resolve_scenario_path

    where = f"scenarios.{label}"
    if table is None and label not in EXPERIMENTS:
        raise ConfigError(
            f"key 'grid.scenarios': {label!r} is neither a [scenarios.{label}] table nor one of "
            f"the paper's experiments ({', '.join(EXPERIMENTS)})"
        )
    s = read_table(table or {}, SCENARIO_FIELDS, where)
    experiment = s["experiment"] or label
    if experiment not in EXPERIMENTS:
        raise ConfigError(
            f"missing key '{where}.experiment' ({label!r} is not one of {', '.join(EXPERIMENTS)})"
        )
    spec = specs[experiment]
    if s["scenario"] is not None:
        given = Path(s["scenario"])
        file = given if given.is_absolute() else base_dir / given
        scen = str(file) if file.is_file() else s["scenario"]
        spec = dataclasses.replace(spec, scenario=scen)
    path = resolve_scenario_path(spec.scenario)
    if not path.is_file():
        raise ConfigError(f"key '{where}.scenario': no scenario file {spec.scenario!r}")
    try:
        scenario = load_scenario(path)
    except ConfigError as exc:
        raise ConfigError(f"key '{where}.scenario': {exc}") from None
    # a bundled scenario stays a name (each worker resolves it in its own installation, and the
    # run id does not depend on where the checkout lives); a file of the user's an absolute path
    if Path(spec.scenario).is_file():
        spec = dataclasses.replace(spec, scenario=str(path.resolve()))
    if s["cost_horizon_steps"] is not None:
        spec = dataclasses.replace(spec, cost_horizon_steps=s["cost_horizon_steps"])
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    return spec, s, sha, float(scenario.rates.control_dt_s)


def _controller(label: str, table: Any, horizon: int | None, dt_s: float) -> ControllerSpec:
    c = read_table(table, CONTROLLER_FIELDS, f"controllers.{label}")
    if c["kind"] == "proportional":
        for key in RHC_ONLY:
            if key in table:
                raise ConfigError(
                    f"key 'controllers.{label}.{key}': only for kind = 'rhc' (this is proportional)"
                )
        return ControllerSpec(label, "proportional", None, c["gain_per_s"])
    assert horizon is not None
    rhc = RhcConfig(
        n_u=c["n_u"],
        n_c=c["n_c"],
        horizon_steps=horizon,
        dt_s=c["dt_s"] if c["dt_s"] is not None else dt_s,
        n_samples=c["n_samples"],
        mode=c["mode"],
        adaptive=c["adaptive"],
        max_samples=c["max_samples"],
        sample_batch=c["sample_batch"],
        tie_break=c["tie_break"],
    )
    return ControllerSpec(label, "rhc", rhc, c["gain_per_s"])


def campaign_from_dict(raw: dict[str, Any], path: Path) -> Campaign:
    """Validate a campaign table (errors name the dotted key) and expand its grid."""
    top = read_table(raw, TOP_FIELDS, "", allow_extra=("grid", "scenarios", "controllers"))
    grid_raw = raw.get("grid")
    if grid_raw is None:
        raise ConfigError("missing required table '[grid]'")
    grid = read_table(grid_raw, GRID_FIELDS, "grid")
    scen_tables = read_table(
        raw.get("scenarios"), (), "scenarios", allow_extra=_keys(raw, "scenarios")
    )
    ctrl_tables = read_table(
        raw.get("controllers"), (), "controllers", allow_extra=_keys(raw, "controllers")
    )
    scenarios = _list_of(grid["scenarios"], Field("x", str), "grid.scenarios")
    controllers = _list_of(grid["controllers"], Field("x", str), "grid.controllers")
    horizons = _list_of(grid["horizon_steps"], Field("x", int, lo=1, hi=64), "grid.horizon_steps")
    particles = _list_of(grid["particles"], Field("x", int, lo=10, hi=1_000_000), "grid.particles")
    for label in scen_tables:
        if label not in scenarios:
            raise ConfigError(f"key 'scenarios.{label}': not in grid.scenarios {scenarios!r}")
    for label in ctrl_tables:
        if label not in controllers:
            raise ConfigError(f"key 'controllers.{label}': not in grid.controllers {controllers!r}")
    for label in controllers:
        if label not in ctrl_tables:
            raise ConfigError(
                f"key 'grid.controllers': {label!r} has no [controllers.{label}] table"
            )
    if top["reference"] and top["reference"] not in controllers:
        raise ConfigError(f"key 'reference': {top['reference']!r} is not in grid.controllers")
    specs = paper_specs()
    seeds = range(top["first_seed"], top["first_seed"] + top["seeds"])
    runs: list[RunSpec] = []
    for s_label in scenarios:
        spec, s, sha, dt = _scenario_spec(s_label, scen_tables.get(s_label), path.parent, specs)
        for c_label in controllers:
            table = ctrl_tables[c_label]
            kind = table.get("kind") if isinstance(table, dict) else None
            for horizon in horizons if kind == "rhc" else [None]:
                ctrl = _controller(c_label, table, horizon, dt)
                exp = dataclasses.replace(spec, name=s_label, controllers=(ctrl,))
                for n in particles:
                    for seed in seeds:
                        runs.append(
                            RunSpec(
                                s_label,
                                c_label,
                                horizon,
                                n,
                                seed,
                                exp,
                                top["fidelity"],
                                s["duration_s"],
                                s["prior"] == "road",
                                sha,
                            )
                        )
    settings = {**top, "grid": grid}
    return Campaign(
        top["name"],
        top["description"],
        path,
        top["metric"],
        settings,
        tuple(runs),
        top["reference"] or None,
    )


def _keys(raw: dict[str, Any], table: str) -> tuple[str, ...]:
    t = raw.get(table)
    return tuple(t) if isinstance(t, dict) else ()


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file; errors are one line naming the file and the key."""
    p = resolve_campaign_path(path)
    raw = load_toml(p)
    return in_file(p, lambda: campaign_from_dict(raw, p))


# ---------------------------------------------------------------------------------------------
# one run (in a worker)


def execute(run: RunSpec) -> dict[str, Any]:
    """Run one grid point; the JSON record of its result (everything but ``wall_s`` and ``cpu_s``
    is a function of the run's description)."""
    from companion.app.sim_experiments import run_one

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


# ---------------------------------------------------------------------------------------------
# the results file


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


# ---------------------------------------------------------------------------------------------
# executors


@contextlib.contextmanager
def _single_blas_threads() -> Iterator[None]:
    """BLAS at one thread in every worker started inside (spawned workers read it at import)."""
    old = {k: os.environ.get(k) for k in BLAS_ENV}
    os.environ.update(dict.fromkeys(BLAS_ENV, "1"))
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _exit_with_parent(parent_pid: int) -> None:
    """Pool worker initializer: exit when the campaign process is gone (killed without its
    process group), instead of running orphaned."""
    import threading

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


@contextlib.contextmanager
def open_executor(kind: str, workers: int, scheduler: str | None = None) -> Iterator[Executor]:
    """A ``concurrent.futures.Executor``: ``local`` = ProcessPoolExecutor of spawned workers;
    ``dask`` = a distributed Client's executor on ``scheduler`` or on a LocalCluster of ``workers``
    single-threaded processes on 127.0.0.1 (no dashboard)."""
    if kind == "local":
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # held while the pool lives: it spawns its workers on demand (at submit), not here
        with _single_blas_threads():
            ex = ProcessPoolExecutor(
                workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_exit_with_parent,
                initargs=(os.getpid(),),
            )
            try:
                yield ex
            except BaseException:  # interrupted: stop the runs in progress, not wait for them
                for proc in list((getattr(ex, "_processes", None) or {}).values()):
                    proc.terminate()
                ex.shutdown(wait=False, cancel_futures=True)
                raise
            ex.shutdown(wait=True)
        return
    if kind != "dask":
        raise UserError(f"--executor: must be local or dask, got {kind!r}")
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UserError(
            "--executor dask: dask.distributed is not installed (pip install 'infotrack[dask]')"
        ) from None
    if not log.isEnabledFor(logging.DEBUG):  # its INFO lines would bury the progress bar
        logging.getLogger("distributed").setLevel(logging.WARNING)
    with contextlib.ExitStack() as stack:
        if scheduler is None:
            with _single_blas_threads():
                cluster = LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                    # its HTTP endpoint (health, metrics) on a free port of 127.0.0.1, not 8787
                    scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                    env=dict.fromkeys(BLAS_ENV, "1"),
                )
            stack.callback(cluster.close)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise UserError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        stack.callback(client.close)
        yield client.get_executor(pure=False)  # closing the client drops unfinished tasks


# ---------------------------------------------------------------------------------------------
# progress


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


# ---------------------------------------------------------------------------------------------
# running a campaign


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


# ---------------------------------------------------------------------------------------------
# aggregate table and plot


def mean_interval(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and the t-based 95 % interval of the mean (NaN bounds below two values): the
    experiments' ``paired_difference`` against zero."""
    from companion.app.sim_experiments import paired_difference

    if len(values) == 0:
        return math.nan, math.nan, math.nan
    d = paired_difference(list(values), [0.0] * len(values))
    return d["mean_diff"], d["ci95"][0], d["ci95"][1]


def aggregate(
    records: Sequence[dict[str, Any]], metric: str | None = None, reference: str | None = None
) -> list[dict[str, Any]]:
    """One row per cell (scenario, controller, horizon, particles) in first-seen order: n runs
    and per metric n (runs where it is defined), mean, ci95_lo, ci95_hi. With ``reference`` (a
    controller) and ``metric``, also ``diff_n`` / ``diff_mean`` / ``diff_ci95_lo`` / ``_hi``: the
    paired difference cell - reference over the seeds both have (same scenario and particles;
    the same horizon when the reference has one), the interval from ``paired_difference``."""
    rows = _cell_rows(records)
    if reference is None or metric is None:
        return rows
    from companion.app.sim_experiments import paired_difference

    values: dict[tuple[Any, ...], dict[int, float]] = {}
    for r in records:
        v = r["metrics"].get(metric)
        if v is not None:
            key = (r["scenario"], r["controller"], r["horizon_steps"], r["particles"])
            values.setdefault(key, {})[r["seed"]] = v
    for row in rows:
        cell = (row["scenario"], row["controller"], row["horizon_steps"], row["particles"])
        ref = next(
            (
                k
                for k in values
                if k[0] == cell[0]
                and k[1] == reference
                and k[3] == cell[3]
                and k[2] in (None, cell[2])
            ),
            None,
        )
        seeds = sorted(set(values.get(cell, {})) & set(values.get(ref, {}))) if ref else []
        row["diff_n"] = len(seeds) if row["controller"] != reference else 0
        row["diff_mean"] = row["diff_ci95_lo"] = row["diff_ci95_hi"] = math.nan
        if row["diff_n"]:
            d = paired_difference([values[cell][k] for k in seeds], [values[ref][k] for k in seeds])
            row["diff_mean"] = d["mean_diff"]
            row["diff_ci95_lo"], row["diff_ci95_hi"] = d["ci95"]
    return rows


def _cell_rows(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    cells: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in records:
        key = (r["scenario"], r["controller"], r["horizon_steps"], r["particles"])
        cells.setdefault(key, []).append(r)
    rows = []
    for (scen, ctrl, horizon, n), recs in cells.items():
        row: dict[str, Any] = {
            "scenario": scen,
            "controller": ctrl,
            "horizon_steps": horizon,
            "particles": n,
            "runs": len(recs),
        }
        for m in METRICS:
            vals = [x["metrics"][m] for x in recs if x["metrics"].get(m) is not None]
            mean, lo, hi = mean_interval(vals)
            row[f"{m}_n"] = len(vals)
            row[f"{m}_mean"], row[f"{m}_ci95_lo"], row[f"{m}_ci95_hi"] = mean, lo, hi
        rows.append(row)
    return rows


def _num(x: Any) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return ""
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def write_csv(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """The aggregate table as CSV (an undefined value is an empty field)."""
    if not rows:
        path.write_text("")
        return
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for row in rows:
            w.writerow({k: _num(v) for k, v in row.items()})


def markdown_table(
    rows: Sequence[dict[str, Any]], metric: str | None = None, reference: str | None = None
) -> str:
    """The aggregate table as Markdown: per metric ``mean [lo, hi]`` (n when some runs lack it);
    with a reference, a last column of the paired difference of ``metric``."""
    paired = bool(rows) and "diff_n" in rows[0]
    head = ["scenario", "controller", "T", "particles", "runs", *METRICS]
    if paired:
        head.append(f"{metric} - {reference} (paired)")
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rows:
        cells = [
            r["scenario"],
            r["controller"],
            "-" if r["horizon_steps"] is None else str(r["horizon_steps"]),
            str(r["particles"]),
            str(r["runs"]),
        ]
        for m in METRICS:
            if r[f"{m}_n"] == 0:
                cells.append("-")
                continue
            lo, hi = r[f"{m}_ci95_lo"], r[f"{m}_ci95_hi"]
            text = f"{r[f'{m}_mean']:.3g}"
            if math.isfinite(lo):
                text += f" [{lo:.3g}, {hi:.3g}]"
            if r[f"{m}_n"] != r["runs"]:
                text += f" (n={r[f'{m}_n']})"
            cells.append(text)
        if paired:
            cells.append(_interval_text(r["diff_mean"], r["diff_ci95_lo"], r["diff_ci95_hi"]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _interval_text(mean: float, lo: float, hi: float) -> str:
    if not math.isfinite(mean):
        return "-"
    return f"{mean:.3g}" + (f" [{lo:.3g}, {hi:.3g}]" if math.isfinite(lo) else "")


def plot_cost_vs_horizon(
    rows: Sequence[dict[str, Any]],
    metric: str,
    path: Path,
    title: str = "",
    reference: str | None = None,
) -> None:
    """``metric`` (mean, 95 % interval) against the planning horizon T, one line per scenario /
    controller / particles; a controller without a horizon is a dashed level with its band. With
    paired differences in ``rows``, a second panel: cell - ``reference``, seed by seed."""
    from companion.app.sim_experiments import _plt

    plt = _plt()
    paired = bool(rows) and "diff_n" in rows[0]
    fig, axes = plt.subplots(1, 2 if paired else 1, figsize=(13 if paired else 7, 4.5))
    axes = np.atleast_1d(axes)
    _draw_vs_horizon(axes[0], rows, f"{metric}_mean", f"{metric}_ci95_lo", f"{metric}_ci95_hi")
    axes[0].set_ylabel(f"{metric} (mean, 95 % interval)")
    axes[0].set_title(title, fontsize=10)
    if paired:
        others = [r for r in rows if r["diff_n"]]
        _draw_vs_horizon(axes[1], others, "diff_mean", "diff_ci95_lo", "diff_ci95_hi")
        axes[1].axhline(0.0, color="k", lw=0.8)
        axes[1].set_ylabel(f"{metric} - {reference} (paired by seed, 95 % interval)")
        axes[1].set_title(f"difference from {reference}, seed by seed", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _draw_vs_horizon(
    ax: Any, rows: Sequence[dict[str, Any]], mean_key: str, lo_key: str, hi_key: str
) -> None:
    horizons = sorted({r["horizon_steps"] for r in rows if r["horizon_steps"] is not None})
    series: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        series.setdefault((r["scenario"], r["controller"], r["particles"]), []).append(r)
    many_particles = len({r["particles"] for r in rows}) > 1
    many_scenarios = len({r["scenario"] for r in rows}) > 1
    for (scen, ctrl, n), rs in series.items():
        label = (
            ctrl + (f", N={n}" if many_particles else "") + (f", {scen}" if many_scenarios else "")
        )
        y = np.array([r[mean_key] for r in rs], float)
        lo = np.array([r[lo_key] for r in rs], float)
        hi = np.array([r[hi_key] for r in rs], float)
        if rs[0]["horizon_steps"] is None:
            xs = [min(horizons, default=0) - 0.3, max(horizons, default=1) + 0.3]
            line = ax.plot(xs, [y[0], y[0]], "--", lw=1.2, label=f"{label} (no horizon)")[0]
            if math.isfinite(lo[0]):
                ax.fill_between(xs, lo[0], hi[0], color=line.get_color(), alpha=0.15)
            continue
        order = np.argsort([r["horizon_steps"] for r in rs])
        x = np.array([rs[i]["horizon_steps"] for i in order], float)
        y, lo, hi = y[order], lo[order], hi[order]
        err = np.vstack([y - lo, hi - y])
        ax.errorbar(
            x, y, yerr=np.where(np.isfinite(err), err, 0.0), fmt="o-", capsize=3, label=label
        )
    ax.set_xlabel("planning horizon T (control steps)")
    if horizons:
        ax.set_xticks(horizons)
    ax.grid(alpha=0.3)
    if series:
        ax.legend(fontsize=8)


def write_outputs(
    campaign: Campaign, outcome: CampaignOutcome, out: Path, meta: dict[str, Any]
) -> list[dict[str, Any]]:
    """aggregate.csv, aggregate.md, cost_vs_horizon.png and summary.json in ``out``."""
    from camera.runlog import versions
    from companion.app.experiments import _write_json

    rows = aggregate(outcome.records, campaign.metric, campaign.reference)
    try:
        write_csv(rows, out / "aggregate.csv")
        text = markdown_table(rows, campaign.metric, campaign.reference)
        (out / "aggregate.md").write_text(text)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot write: {exc.strerror}") from None
    seeds = campaign.settings["seeds"]
    plot_cost_vs_horizon(
        rows,
        campaign.metric,
        out / "cost_vs_horizon.png",
        f"{campaign.name}: {campaign.metric} against horizon ({seeds} seeds per cell)",
        campaign.reference,
    )
    summary = {
        "campaign": campaign.name,
        "file": str(campaign.path),
        "settings": campaign.settings,
        "runs": len(campaign.runs),
        "finished": len(outcome.records),
        "ran_now": outcome.ran,
        "skipped": outcome.skipped,
        "failed": [{"id": i, "error": e} for i, e in outcome.failed],
        "foreign_lines": outcome.foreign,
        "wall_s": outcome.wall_s,
        **meta,
        "versions": versions(),
        "aggregate": [
            {
                k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in row.items()
            }
            for row in rows
        ],
    }
    _write_json(out / "summary.json", summary, "--out")
    return rows


# ---------------------------------------------------------------------------------------------
# CLI

SCHEDULER_RE = re.compile(r"^(tcp|tls|ws|wss|inproc|ucx)://[^\s/]+(:\d+)?/?$")


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # SIGTERM as Ctrl-C: the workers are stopped, finished lines kept


def _cli(args: argparse.Namespace) -> int:
    import signal

    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        return _run_cli(args)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_cli(args: argparse.Namespace) -> int:
    campaign = load_campaign(args.campaign)
    if args.scheduler is not None:
        if args.executor != "dask":
            raise UserError("--scheduler: needs --executor dask")
        if not SCHEDULER_RE.match(args.scheduler):
            raise UserError(f"--scheduler: expected tcp://HOST:PORT, got {args.scheduler!r}")
        if args.workers is not None:
            raise UserError(
                "--workers: the scheduler's cluster has its own workers (drop --workers)"
            )
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise UserError(f"--workers: must be >= 1, got {workers}")
    out = args.out if args.out is not None else Path("out") / f"campaign-{campaign.name}"
    outcome = run_campaign(
        campaign,
        out,
        kind=args.executor,
        workers=workers,
        scheduler=args.scheduler,
        progress=sys.stderr,
    )
    meta = {
        "executor": args.executor,
        "workers": None if args.scheduler else workers,
        "scheduler": args.scheduler,
    }
    write_outputs(campaign, outcome, out, meta)
    print((out / "aggregate.md").read_text(), end="")
    print(
        f"campaign {campaign.name}: {len(outcome.records)}/{len(campaign.runs)} runs finished "
        f"({outcome.ran} now, {outcome.skipped} already done, {len(outcome.failed)} failed) "
        f"in {outcome.wall_s:.1f} s; outputs in {out}"
    )
    if outcome.foreign:
        print(f"note: {outcome.foreign} lines of {out / RESULTS} belong to no run of this campaign")
    if outcome.failed:
        print(
            f"error: {len(outcome.failed)} runs failed (first: {outcome.failed[0][1]}); "
            "rerun to retry them",
            file=sys.stderr,
        )
        return 1
    return 0


def add_parser(subparsers: Any) -> None:
    """Register ``campaign``."""
    p = subparsers.add_parser(
        "campaign",
        help="run a Monte Carlo grid of experiment runs (local process pool or Dask)",
        description="Run the grid scenario x controller x horizon x particles x seeds of a "
        "campaign file (a path or a bundled name in configs/campaigns/, e.g. horizon). Each "
        "finished run is one line of OUT/results.jsonl; a rerun with the same --out skips "
        "finished runs. At the end: aggregate.csv, aggregate.md, cost_vs_horizon.png, "
        "summary.json.",
    )
    p.add_argument("campaign", metavar="CAMPAIGN.toml", help="campaign file or bundled name")
    p.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="local: a process pool here; dask: a dask.distributed cluster",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="with --executor dask: an existing scheduler (default: a LocalCluster on 127.0.0.1)",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="worker processes (default: the CPU count)"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default out/campaign-NAME)"
    )
    p.set_defaults(func=_cli)
