"""nn-learners (MODEL.md section 7): the radial-basis-function network per joint under the source's training
process. Checked against a second implementation of the fit (pure-Python basis, least squares), exact
interpolation without a ridge, the convergence criterion on a set that cannot be fitted, the dependent
chaining by hand, a resumed run, the weights artifact, and the MLP cell against nn-dependent's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from motionlearn.arm.kinematics import Arm
from motionlearn.study.experiment import execute_run, plan
from motionlearn.learning.nn.rbf import RbfState, rbf_predict, rbf_train
from motionlearn.core.seeding import run_seed_sequence
from motionlearn.core.spec import ExperimentSpec, RbfNetworkSpec, RunConfig
from motionlearn.core.paths import SpecError, apply_overrides
from motionlearn.learning.training import load_weights, network_commands, run_training

SMALL = {
    "robot.joints": 2,
    "network.structure": "dependent",
    "training.size": 8,
    "training.test_targets": 6,
    "haea.generations": 6,
    "haea.population": 8,
    "haea.bits": 4,
    "network.learner": "rbf",
}


def spec(**kw) -> RbfNetworkSpec:
    return RbfNetworkSpec(learner="rbf", **kw)


def test_the_fit_against_a_second_implementation():
    rng = np.random.default_rng(1)
    x, t = rng.uniform(-1, 1, (12, 2)), rng.uniform(-1, 1, (12, 1))
    state = RbfState.empty(1, spec(rbf_width=0.4, rbf_ridge=1e-3))
    rbf_train(state, x, None, t, spec(rbf_width=0.4, rbf_ridge=1e-3))
    K = np.array([[math.exp(-((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2) / (2 * 0.4**2)) for b in x] for a in x])
    w = np.linalg.lstsq(K + 1e-3 * np.eye(12), t[:, 0], rcond=None)[0]
    assert np.allclose(state.weights[0], w, rtol=0, atol=1e-8)
    probe = rng.uniform(-1, 1, (5, 2))
    by_hand = [
        sum(wp * math.exp(-((p[0] - c[0]) ** 2 + (p[1] - c[1]) ** 2) / 0.32) for wp, c in zip(w, x)) for p in probe
    ]
    assert np.allclose(rbf_predict(state, probe)[:, 0], by_hand, rtol=0, atol=1e-8)


def test_without_a_ridge_it_interpolates_and_a_contradiction_fails():
    rng = np.random.default_rng(2)
    x, t = rng.uniform(-1, 1, (10, 2)), rng.uniform(-1, 1, (10, 1))
    exact = spec(rbf_width=0.3, rbf_ridge=0.0)
    state = RbfState.empty(1, exact)
    report = rbf_train(state, x, None, t, exact)
    assert report.all_converged and np.allclose(rbf_predict(state, x), t, rtol=0, atol=1e-8)
    # the same input asked for two commands 0.5 apart: the best fit misses each by 0.25, 0.5 err^2 = 0.031
    x2, t2 = np.vstack([x, x[:1]]), np.vstack([t, t[:1] + 0.5])
    smooth = spec(rbf_width=0.3, rbf_ridge=1e-3)
    report = rbf_train(RbfState.empty(1, smooth), x2, None, t2, smooth)
    assert not report.all_converged and report.error[0] > smooth.error_limit


def test_the_dependent_structure_chains_by_hand():
    rng = np.random.default_rng(3)
    x, t = rng.uniform(-1, 1, (9, 2)), rng.uniform(-1, 1, (9, 2))
    s = spec(structure="dependent")
    state = RbfState.empty(2, s)
    rbf_train(state, x, t, t, s)  # joint 1 trains on joint 0's commands as its third input
    assert state.centres[1].shape == (9, 3) and np.array_equal(state.centres[1][:, 2], t[:, 0])
    probe = rng.uniform(-1, 1, (4, 2))
    out = rbf_predict(state, probe)
    again = rbf_predict(state, probe, upstream=np.column_stack([out[:, 0], np.zeros(4)]))
    assert np.array_equal(out, again)  # chained = fed its own joint-0 predictions


def test_a_resumed_run_and_the_weights_artifact():
    cfg = apply_overrides(RunConfig(), SMALL)
    rng = lambda: np.random.default_rng(run_seed_sequence(4, 0))  # noqa: E731
    saved: list[bytes] = []
    whole = run_training(cfg, rng(), save_checkpoint=saved.append)
    resumed = run_training(cfg, rng(), checkpoint=saved[3])
    assert resumed.metrics == whole.metrics and resumed.records == whole.records
    assert resumed.artifacts["weights"] == whole.artifacts["weights"]
    state = load_weights(whole.artifacts["weights"], cfg)
    tested = whole.records["tested"]
    points = np.array([[r["x"], r["y"]] for r in tested])
    assert network_commands(state, Arm.from_spec(cfg.robot), points).tolist() == [r["commands"] for r in tested]


def test_the_mlp_cell_is_nn_dependent_and_the_cells_share_their_targets():
    tiny = {"training.size": 3, "training.test_targets": 4, "network.max_iterations": 300}
    learners = ExperimentSpec(protocol="nn-learners", runs=1, seed=6, set=tiny)
    dependent = ExperimentSpec(protocol="nn-dependent", runs=1, seed=6, set=tiny)
    cells = plan(learners)
    assert [(c.config.robot.joints, c.config.network.learner) for c in cells] == [
        (2, "gaussian-mlp"),
        (2, "rbf"),
        (3, "gaussian-mlp"),
        (3, "rbf"),
    ]
    mlp, twin = execute_run(learners, 0, 0, cells=cells), execute_run(dependent, 0, 0)
    assert mlp.metrics == twin.metrics and mlp.artifacts["weights"] == twin.artifacts["weights"]
    rbf = execute_run(learners, 1, 0, cells=cells)
    assert [(r["x"], r["y"]) for r in rbf.records["tested"]] == [(r["x"], r["y"]) for r in mlp.records["tested"]]
    assert rbf.records["trained"][0]["x"] == mlp.records["trained"][0]["x"]


def test_growing_an_rbf_is_refused_naming_the_field():
    with pytest.raises(SpecError) as err:
        plan(ExperimentSpec(protocol="nn-learners", runs=1, set={"training.grow": "failures"}))
    assert err.value.path.removeprefix("set.") == "training.grow"


def test_a_singular_fit_without_a_ridge_falls_back_to_least_squares():
    exact = spec(rbf_ridge=0.0)
    x = np.array([[0.1, 0.2], [0.1, 0.2], [0.5, 0.5]])  # two samples at one input: K is singular
    t = np.array([[0.1], [0.3], [0.2]])
    report = rbf_train(RbfState.empty(1, exact), x, None, t, exact)
    assert report.error[0] == pytest.approx(0.5 * (0.1**2 + 0.1**2) / 3, rel=1e-6)  # the mean of the pair is met
    assert not report.all_converged
