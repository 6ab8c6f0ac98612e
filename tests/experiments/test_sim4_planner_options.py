"""sim4's planner options: --adaptive and --rollout-steps reach the RHC (not the greedy
baseline), and a rollout RHC flies its plans."""

import subprocess
import sys

import numpy as np

from companion.experiments import sim_runner
from companion.experiments.sim import paper_specs
from companion.experiments.sim_runner import run_one
from companion.planning.rollout import RolloutPlanner


def test_options_apply_to_the_rhc_only_and_default_off():
    plain = paper_specs()["sim4"].controllers
    assert not plain[0].rhc.adaptive and plain[0].rollout_steps == 0
    rhc, prop, greedy = paper_specs(adaptive=True, rollout_steps=4)["sim4"].controllers
    assert rhc.rhc.adaptive and rhc.rollout_steps == 4
    assert not greedy.rhc.adaptive and greedy.rollout_steps == 0
    assert prop.rhc is None and prop.rollout_steps == 0


def test_a_rollout_rhc_flies_its_plans(monkeypatch):
    plans = []

    class Spy(RolloutPlanner):
        def plan(self, state, positions, log_weights, rng, stop=None):
            p = super().plan(state, positions, log_weights, rng, stop)
            plans.append((self.rollout_steps, p))
            return p

    monkeypatch.setattr(sim_runner, "RolloutPlanner", Spy)
    spec = paper_specs(n_samples=3, rollout_steps=2)["sim4"]
    log, _ = run_one(spec, spec.controllers[0], 1, n_particles=60, duration_s=3.0)
    assert len(plans) == len(log.u) == 3
    for (steps, p), u in zip(plans, log.u, strict=True):
        assert steps == 2 and p.u == u
        assert len(p.evaluated["rollout_cost_mean"]) == 25
        assert np.all(np.isfinite(p.cost_mean))
    assert log.predicted_horizon_steps == 6  # the plan reports (and is calibrated on) T steps


def test_negative_rollout_steps_is_a_one_line_error():
    r = subprocess.run(
        [sys.executable, "-m", "companion", "experiment", "sim4", "--rollout-steps", "-1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "--rollout-steps" in r.stderr and "Traceback" not in r.stderr
