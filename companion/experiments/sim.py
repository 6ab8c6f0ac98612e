"""Simulations 2-4 of Ryan & Hedrick: what each experiment is (``paper_specs``).

Paper setting: the kinematic eq. (17) vehicle flown through the autopilot in GUIDED (the turn rate
becomes a roll setpoint by ``phi = atan(V u / g)``), detections sampled from the eq. (18) sensor
model (camera="model") once per control step (the scenario's camera rate is set to 1 / Delta, so
every frame is looked at), a 500-particle filter updated with every frame ("looked, saw nothing"
included) and the paper's piecewise-linear entropy.

The specs are plain data, kept apart so that the lockstep runner (``sim_runner``), the figures
(``sim_plots``), the CLI (``sim_cli``), the pass study and ``companion campaign`` share them
without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.planning.rhc import RhcConfig

SIM3_PRIOR_HALF_EXTENT_M = (10.0, 10.0)


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of an experiment: ``kind`` proportional | rhc | straight (wings level,
    u = 0) and its planner settings."""

    name: str
    kind: str
    rhc: RhcConfig | None = None
    gain_per_s: float = 0.5
    # rhc: base-policy steps after the horizon that the choice also scores (``planning.rollout``;
    # 0: the plain planner)
    rollout_steps: int = 0


@dataclass(frozen=True)
class ExperimentSpec:
    """An experiment: bundled scenario, prior box, controllers, the horizon of the cost window.
    With ``paired_metric`` the first controller is compared seed by seed with each of the others
    (``run_experiment``'s ``paired_vs``; ``paired`` is the first of those pairs)."""

    name: str
    scenario: str
    prior_half_extent_m: tuple[float, float]  # uniform prior: half-sizes (north, east)
    prior_centre: str  # "target" (the truth start) or "origin"
    controllers: tuple[ControllerSpec, ...]
    cost_horizon_steps: int
    paired_metric: str | None = None
    predict_proportional: bool = False
    # the camera sensor's measurement (``tracking.camera_sensor``): "bearing2" (two angles in the
    # camera frame) or "azimuth" (one ground-plane angle, bearing-only: Simulation 3's reading)
    measurement: str = "bearing2"
    # per-run approach metrics (sim3: does the path curve away before it approaches?)
    approach_metrics: bool = False
    # the planner's step entropy (the paper's: piecewise-linear) and the filter's realised one
    # (``tracking.entropy``; the paper's the same, the project's default quadrature)
    estimator: str = "piecewise-linear"
    entropy: str = "piecewise-linear"
    # independent re-evaluations of each predicted sequence (``RhcConfig.predictive_runs``)
    predictive_runs: int = 0


def paper_specs(
    n_samples: int = 20,
    mode: str = "fast",
    tie_break: str = "intercept",
    sim3_measurement: str = "azimuth",
    estimator: str = "piecewise-linear",
    predictive_runs: int = 0,
    entropy: str | None = None,
    adaptive: bool = False,
    rollout_steps: int = 0,
) -> dict[str, ExperimentSpec]:
    """The three experiments with the paper's values (Tables 2, Simulations 2-4). Simulation 3's
    sensor is bearing-only by default (``sim3_measurement="azimuth"``: eq. (18)'s scalar z~ and
    the paper's "better triangulation with the bearing-only sensor"); sim2 and sim4 keep the
    two-angle bearing. ``estimator`` is the planner's step entropy, ``entropy`` the filter's
    realised one (default: the same estimator). ``adaptive`` (section III-A's sample batches) and
    ``rollout_steps`` (``planning.rollout``) apply to sim4's RHC only, the greedy baseline
    unchanged."""
    common = {
        "n_u": 5,
        "n_samples": n_samples,
        "mode": mode,
        "tie_break": tie_break,
        "estimator": estimator,
        "predictive_runs": predictive_runs,
    }
    sim4_rhc = RhcConfig(n_c=3, horizon_steps=6, dt_s=1.0, adaptive=adaptive, **common)
    # the greedy baseline ("information surfing"): the same planner with a one-step horizon
    greedy = RhcConfig(n_c=1, horizon_steps=1, dt_s=1.0, **common)
    long = RhcConfig(n_c=2, horizon_steps=4, dt_s=0.5, **common)
    short = RhcConfig(n_c=1, horizon_steps=1, dt_s=0.5, **common)
    return {
        "sim2": ExperimentSpec(
            "sim2",
            "paper-sim2",
            (150.0, 100.0),
            "target",
            (ControllerSpec("proportional", "proportional"),),
            6,
            None,
            predict_proportional=True,
            estimator=estimator,
            predictive_runs=predictive_runs,
            entropy=entropy or estimator,
        ),
        "sim3": ExperimentSpec(
            "sim3",
            "paper-sim3",
            # a detected target, as in Figure 7 (the paths curve away from a known target, then
            # approach it): the box's 5.8 m standard deviation is about one bearing's ground
            # error at 150 m (150 tan 2.5 deg = 6.5 m, the two-angle sensor), not a search area
            SIM3_PRIOR_HALF_EXTENT_M,
            "target",
            (ControllerSpec("long", "rhc", long), ControllerSpec("short", "rhc", short)),
            4,
            "mean_entropy",
            measurement=sim3_measurement,
            approach_metrics=True,
            estimator=estimator,
            predictive_runs=predictive_runs,
            entropy=entropy or estimator,
        ),
        "sim4": ExperimentSpec(
            "sim4",
            "paper-sim4",
            (150.0, 100.0),
            "target",
            (
                ControllerSpec("rhc", "rhc", sim4_rhc, rollout_steps=rollout_steps),
                ControllerSpec("proportional", "proportional"),
                ControllerSpec("greedy", "rhc", greedy),
            ),
            6,
            "time_avg_cost",
            estimator=estimator,
            predictive_runs=predictive_runs,
            entropy=entropy or estimator,
        ),
    }
