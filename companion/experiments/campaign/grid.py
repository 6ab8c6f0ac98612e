"""The campaign file (``configs/campaigns/``, keys in configs/README.md) and its grid.

A campaign declares a grid scenario x controller x horizon x particles x seeds; validating it
(errors name the dotted key) expands the grid into ``RunSpec``s, one ``sim_runner.run_one`` call
each. A run's id is a hash of everything that defines it (scenario file contents, prior,
controller, horizon, particles, seed, duration, fidelity), so a rerun skips what is finished and
an edited campaign reruns only what changed. Runs of one seed are paired across cells (same truth
and prior).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.experiments.sim import ControllerSpec, ExperimentSpec, paper_specs
from companion.experiments.stats import METRICS
from companion.planning.options import MODES, TIE_BREAKS
from companion.planning.rhc import RhcConfig
from infotrack.bundled import CAMPAIGNS_DIR, resolve_bundled
from infotrack.config import (
    ConfigError,
    Field,
    check_value,
    in_file,
    load_toml,
    read_table,
)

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
    return resolve_bundled(path, CAMPAIGNS_DIR)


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
