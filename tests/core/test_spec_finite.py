"""Every value the spec accepts gives a run with finite numbers (issue 28): a property-based test over the run
config's numeric fields that executes a tiny run of the science (motionlearn's own functions, small sizes).

For each example, hypothesis draws values for a few of the numeric fields of ``RunConfig`` from the whole range
of floats (huge, tiny, negative, infinite, NaN), and the sizes stay tiny. A config the model refuses is fine
(that is what the bounds are for); a config it accepts must run:

- the closed loop of every joint (fuzzy controller + RK4 plant, ``Simulator.movement_times``) over the full
  horizon, from home and from 180 degrees (the farthest start pose a trajectory replay takes): finite
  positions and times;
- HAEA's evaluation of random genomes (``ReachProblem.evaluate``: forward kinematics, distance, fitness);
- one seeded training run (``run_training``: targets, HAEA, the networks' training, the threshold T_H):
  no exception (HAEA refuses NaN fitness) and finite summary metrics.

The fields this found (old code: 202 and then every run failed) are bounded in motionlearn/core/spec.py; each bound
is explained in its field's description and in docs/spec.md.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from motionlearn.search.fitness import ReachProblem
from motionlearn.arm.sim import Simulator
from motionlearn.arm.targets import check_workspace
from motionlearn.core.spec import LEARNER_FIELDS, RunConfig
from motionlearn.learning.training import run_training

BASE = {
    "robot": {"joints": 2},
    "sim": {"t": 0.5, "dt": 0.05},
    "haea": {"population": 4, "generations": 2, "bits": 3},
    "network": {"hidden": [2, 2], "max_iterations": 20},
    "training": {"size": 3, "test_targets": 3},
}
"""Tiny sizes: a run takes some tens of milliseconds."""

FINITE_METRICS = ("DT_m", "f_m", "threshold_initial", "threshold_final", "grid_gap", "epochs_total")
"""The summary metrics a run always has (others are NaN by definition when empty, e.g. seeded_success)."""

MAX_STEPS = 400
"""sim.t / sim.dt of the drawn configs: enough for an unstable RK4 step to overflow (a factor of 563 per step
overflows in 112 steps), few enough for a quick test; the bound on sim.dt holds for any number of steps."""

any_float = st.one_of(
    st.floats(),  # everything, inf and nan included
    st.floats(min_value=0.0, max_value=1.0),  # plausible values: most configs are accepted
    st.floats(min_value=1e-3, max_value=10.0),
    st.floats(min_value=-1e3, max_value=1e3),
    st.floats(min_value=1e-12, max_value=1e12),
    st.sampled_from(
        [
            0.0,
            5e-324,
            1e-300,
            1e-12,
            1e-6,
            0.001,
            0.5,
            1.0,
            2.0,
            10.0,
            100.0,
            1e3,
            1e6,
            1e12,
            1e100,
            1e300,
            1e308,
            -1.0,
            float("inf"),
        ]
    ),
)

FIELDS = {  # path -> strategy of a value (numbers, or tuples of them)
    "robot.link_lengths": st.tuples(any_float, any_float),
    "robot.joint_limit": any_float,
    "robot.vision": any_float,
    "robot.plant.num": any_float,
    "robot.plant.a1": any_float,
    "robot.plant.a0": any_float,
    "controller.gain": any_float,
    "controller.speed_scale": any_float,
    "targets.tolerance": any_float,
    "fitness.alpha": any_float,
    "haea.f_min": any_float,
    "network.sigma": any_float,
    "network.init_range": any_float,
    "network.learning_rate": any_float,
    "network.momentum": any_float,
    "network.error_limit": any_float,
    "network.rbf_width": any_float,
    "network.rbf_ridge": any_float,
    "training.queue_factor": any_float,
    "seeded.beta": any_float,
    "seeded.threshold_init": st.tuples(any_float, any_float),
    "sensors.r_sigma": any_float,
    "sensors.phi_sigma": any_float,
    "sensors.d_sigma": any_float,
}

steps_and_dt = st.tuples(st.integers(1, MAX_STEPS), any_float | st.floats(min_value=1e-3, max_value=0.3))
choices = st.fixed_dictionaries(
    {"learner": st.sampled_from(["gaussian-mlp", "rbf"]), "mutation": st.sampled_from(["per-bit", "single-bit"])}
)


def config(values: dict, timing: tuple[int, float] | None, picks: dict) -> RunConfig | None:
    """The tiny config with ``values`` set (dotted paths), or None when the model refuses it."""
    data = {group: dict(fields) for group, fields in BASE.items()}
    data["network"]["learner"] = picks["learner"]
    data["haea"]["mutation"] = picks["mutation"]
    for path, value in values.items():
        node = data
        *groups, leaf = path.split(".")
        for group in groups:
            node = node.setdefault(group, {})
        node[leaf] = list(value) if isinstance(value, tuple) else value
    for learner, own in LEARNER_FIELDS.items():  # the network group holds its learner's fields only
        if learner != picks["learner"]:
            data["network"] = {k: v for k, v in data["network"].items() if k not in own}
    if timing is not None:
        steps, dt = timing
        data["sim"] = {"t": steps * dt, "dt": dt}
    try:
        cfg = RunConfig.model_validate(data)
        check_workspace(cfg.robot, cfg.targets)  # what plan() checks before any run (a thin workspace)
        return cfg
    except (ValidationError, ValueError, OverflowError):
        return None


def _set(cfg: RunConfig) -> dict:
    """The fields of ``cfg`` off their defaults (what a failure is about)."""
    mine, base = cfg.model_dump(mode="json"), RunConfig().model_dump(mode="json")
    return {
        f"{g}.{k}": v
        for g, fields in mine.items()
        if isinstance(fields, dict)
        for k, v in fields.items()
        if base.get(g, {}).get(k) != v
    }


def assert_finite_run(cfg: RunConfig) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an overflow shows up as a non-finite number below
        rng = np.random.default_rng(1)
        sim = Simulator.from_config(cfg)
        refs = np.array([[-1.0, 1.0], [0.3, -0.7], [1.0, 1.0]])
        y, times = sim.movement_times(refs)
        assert np.isfinite(y).all() and np.isfinite(times).all(), (y, times)
        posed = Simulator.from_config(cfg, start_deg=[180.0] * cfg.robot.joints)  # the farthest start a replay takes
        y, times = posed.movement_times(refs)
        assert np.isfinite(y).all() and np.isfinite(times).all(), ("from 180 degrees", y, times, _set(cfg))
        problem = ReachProblem(cfg, (cfg.robot.reach * 0.5, 0.0), evaluation="simulate")
        fitness = problem.evaluate(rng.integers(0, 2, size=(6, problem.genome_length)))
        assert np.isfinite(fitness).all(), fitness
        metrics = run_training(cfg, rng, seeded=True).metrics
        bad = {k: metrics[k] for k in FINITE_METRICS if k in metrics and not math.isfinite(metrics[k])}
        assert not bad, bad


@pytest.fixture(autouse=True)
def no_local_constants(monkeypatch):
    """The draws of this file, whatever ran before it. Hypothesis mixes into its draws constants it collects from
    the source of every local module in ``sys.modules`` (motionlearn, services, bench: not the test files), and
    reads that pool again whenever a module is imported; so the examples drawn depended on which modules the
    tests before this file had imported (alone: 15 % of the configs accepted, 126 s; after tests/core/test_spec.py:
    18 s). The pool is empty here (Hypothesis' own constants stay), and its cache of the permitted constants per
    range is cleared on the way in and out, so the 1000 examples are the same alone, in any order, in any suite."""
    from hypothesis.internal.conjecture import providers
    from hypothesis.internal.constants_ast import Constants

    empty = Constants()
    monkeypatch.setattr(providers, "_get_local_constants", lambda: empty)
    providers.CONSTANTS_CACHE.cache.clear()
    yield
    providers.CONSTANTS_CACHE.cache.clear()


@pytest.mark.slow
@settings(max_examples=1000, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
@given(
    values=st.lists(st.sampled_from(sorted(FIELDS)), min_size=1, max_size=3, unique=True).flatmap(
        lambda paths: st.fixed_dictionaries({p: FIELDS[p] for p in paths})
    ),
    timing=st.none() | steps_and_dt,
    picks=choices,
)
def test_every_accepted_value_runs_to_finite_numbers(values, timing, picks):
    cfg = config(values, timing, picks)
    event("refused by the model" if cfg is None else "accepted: ran")  # --hypothesis-show-statistics
    if cfg is None:
        return
    assert_finite_run(cfg)  # a workspace too thin for its sampler is refused above (check_workspace), never here
