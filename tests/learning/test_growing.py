"""nn-growing (MODEL.md section 7, "adapt the network configuration using the same targets"): the hidden layers
grow by a neuron after ``grow_after`` failed samples in a row. Checked against the networks before growing (the
grown ones compute the same function, bit for bit), the draws written out, the rule replayed by hand over a
run's own records, a resumed run, the weights artifact, and the batched trainer (the same numbers)."""

from __future__ import annotations

import numpy as np
import pytest

from motionlearn.study.batched import execute_runs
from motionlearn.study.experiment import execute_run, plan
from motionlearn.learning.nn import NetworkState, predict
from motionlearn.core.seeding import run_seed_sequence
from motionlearn.core.spec import ExperimentSpec, MlpNetworkSpec, RunConfig
from motionlearn.core.paths import apply_overrides
from motionlearn.learning.training import load_weights, run_training

SMALL = {
    "robot.joints": 2,
    "network.hidden": [2, 2],
    "network.structure": "dependent",
    "network.max_iterations": 300,
    "training.size": 10,
    "training.test_targets": 5,
    "haea.generations": 6,
    "haea.population": 8,
    "haea.bits": 4,
    "training.grow": "failures",
    "training.grow_after": 1,
    "training.grow_max": 5,
}


def config(**extra) -> RunConfig:
    return apply_overrides(RunConfig(), {**SMALL, **extra})


def rng(run: int = 0) -> np.random.Generator:
    return np.random.default_rng(run_seed_sequence(3, run))


@pytest.mark.parametrize(
    "structure, joints, output",
    [("dependent", 3, "linear"), ("independent", 2, "linear"), ("dependent", 3, "gaussian")],
)  # network.output too
def test_grown_networks_compute_the_same_function_bit_for_bit(structure, joints, output):
    state = NetworkState.init(
        np.random.default_rng(1), joints, MlpNetworkSpec(hidden=(3, 4), structure=structure, output=output)
    )
    grown = state.grown(np.random.default_rng(2), 0.5)
    assert grown.hidden == (4, 5)
    x = np.random.default_rng(3).uniform(-1, 1, (40, 2))
    assert predict(state, x).tobytes() == predict(grown, x).tobytes()
    # the draws, written out: per joint one uniform call, the new neurons' incoming weights and biases
    draws = np.random.default_rng(2)
    for k in range(joints):
        n_in = int(state.in_features[k])
        fresh = draws.uniform(-0.5, 0.5, n_in + 1 + 4 + 1)
        W1, b1, W2, b2, W3, b3 = grown.layers(k)
        assert W1[3].tolist() == fresh[:n_in].tolist() and b1[3] == fresh[n_in]
        assert W2[4].tolist() == fresh[n_in + 1 : n_in + 5].tolist() and b2[4] == fresh[-1]
        assert not W2[:4, 3].any() and W3[0, 4] == 0.0  # the new neurons feed nothing yet
        assert np.array_equal(W1[:3], state.layers(k)[0]) and np.array_equal(W2[:4, :3], state.layers(k)[2])


def test_the_rule_replayed_over_the_runs_own_records():
    cfg = config(**{"training.grow_after": 2})
    result = run_training(cfg, rng(), seeded=False)
    failing, hidden = 0, 2
    for record in result.records["trained"]:
        failing = 0 if record["outcome"] == "accepted" else failing + 1
        if failing >= 2 and hidden < 5:
            hidden += 1
            failing = 0
            assert record["grown_to"] == [hidden, hidden], record
        else:
            assert "grown_to" not in record, record
    assert result.metrics["hidden_final"] == hidden and result.metrics["grown"] == hidden - 2
    assert hidden > 2  # the case means something: it grew


def test_growth_stops_at_grow_max():
    result = run_training(config(**{"training.grow_max": 3}), rng(), seeded=False)
    assert result.metrics["hidden_final"] == 3 and result.metrics["grown"] == 1


def test_a_resumed_grown_run_and_its_weights():
    cfg = config()
    saved: list[bytes] = []
    whole = run_training(cfg, rng(1), seeded=False, save_checkpoint=saved.append)
    assert whole.metrics["grown"] >= 1
    grown_at = next(i for i, r in enumerate(whole.records["trained"]) if "grown_to" in r)
    resumed = run_training(cfg, rng(1), seeded=False, checkpoint=saved[grown_at + 1])  # after it grew
    assert resumed.metrics == whole.metrics and resumed.artifacts["weights"] == whole.artifacts["weights"]
    state = load_weights(whole.artifacts["weights"], cfg)
    assert state.hidden == (whole.metrics["hidden_final"],) * 2
    tested = whole.records["tested"][0]
    from motionlearn.learning.training import network_commands
    from motionlearn.arm.kinematics import Arm

    commands = network_commands(state, Arm.from_spec(cfg.robot), np.array([[tested["x"], tested["y"]]]))[0]
    assert commands.tolist() == tested["commands"]


def test_batched_runs_that_grow_give_the_numbers_of_runs_alone():
    spec = ExperimentSpec(
        protocol="nn-growing",
        runs=2,
        seed=5,
        set={k: v for k, v in SMALL.items() if k not in ("network.hidden", "training.grow")},
    )
    cells = plan(spec)
    growing = next(c for c in cells if c.config.training.grow == "failures")
    together = execute_runs(spec, growing.index, [0, 1], cells=cells)
    for run in (0, 1):
        alone = execute_run(spec, growing.index, run, cells=cells)
        assert together[run].metrics == alone.metrics
        assert together[run].artifacts["weights"] == alone.artifacts["weights"]


def test_the_protocol_pairs_each_dof_with_the_sources_fixed_size():
    cells = plan(ExperimentSpec(protocol="nn-growing", runs=1))
    assert [(c.config.robot.joints, c.config.network.hidden, c.config.training.grow) for c in cells] == [
        (2, (6, 6), "off"),
        (2, (2, 2), "failures"),
        (3, (8, 8), "off"),
        (3, (2, 2), "failures"),
    ]
    fixed = execute_run(
        ExperimentSpec(protocol="nn-growing", runs=1, set={"training.size": 2, "training.test_targets": 3}), 0, 0
    )
    assert "grown" not in fixed.metrics  # the faithful loop's metrics stay what they were
