"""Level 1b from a pose (MODEL.md section 7; motionlearn.learning.poses, nn-pose, level2-learned).

Checked against independent references: the networks with pose inputs against the numpy reference trainer and
the scalar kernel (every kernel path, the engine), and against the two-input networks they contain when the
pose's weights are 0; per-movement start poses against one simulator per pose and the scalar loop; the run's
poses against draws from the sixth stream written out; the test's distances recomputed movement by movement;
a resumed run against an uninterrupted one; the learned path against its movements run by hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from motionlearn.learning import nn as bp
from motionlearn.arm.kinematics import Arm
from motionlearn.study.experiment import execute_run, plan
from motionlearn.search.fitness import fitness_terms, movement_max
from motionlearn.study.replay import replay
from motionlearn.learning.sequences import follow_with_networks, waypoints
from motionlearn.arm.sim import Simulator, simulate_reference
from motionlearn.core.spec import ExperimentSpec, MlpNetworkSpec, RunConfig
from motionlearn.core.paths import SpecError, apply_overrides
from motionlearn.learning.training import (
    STREAMS,
    TrainingProcess,
    load_weights,
    network_commands,
    run_training,
    weights_bytes,
)

from tests.learning.test_backprop import smooth_set

SMALL = {
    "robot.joints": 2,
    "network.hidden": [3, 3],
    "training.size": 6,
    "training.test_targets": 12,
    "network.max_iterations": 300,
    "network.learning_rate": 0.05,
    "network.structure": "dependent",
}


def config(pose: bool = True, start: str = "random", **extra) -> RunConfig:
    return apply_overrides(
        RunConfig(),
        {
            **SMALL,
            "training.start": start,
            "network.pose_inputs": pose,
            **{k.replace("__", "."): v for k, v in extra.items()},
        },
    )


def pose_set(n: int, joints: int, seed: int = 3):
    """(r/V_m, phi/180, q0/gamma ...) inputs and smooth commands of them."""
    inputs, targets = smooth_set(n, seed=seed)
    poses = np.random.default_rng(seed + 1).uniform(-1, 1, (n, joints))
    return np.hstack([inputs, poses]), targets[:, :joints] + 0.2 * np.sin(poses)


# ------------------------------------------------------------------ the networks


def test_the_pose_widens_every_joints_inputs():
    spec = MlpNetworkSpec(hidden=(4, 4), structure="dependent", pose_inputs=True)
    state = bp.NetworkState.init(np.random.default_rng(1), 3, spec)
    assert state.base == 5 and list(state.in_features) == [5, 6, 7]
    assert bp.base_width(3, MlpNetworkSpec()) == 2
    with pytest.raises(ValueError, match="shared inputs"):
        bp.train(state, *smooth_set(4), None, MlpNetworkSpec(hidden=(4, 4), structure="dependent"))
    with pytest.raises(ValueError, match=r"inputs must have shape \(4, 5\)"):
        bp.train(state, smooth_set(4)[0], np.zeros((4, 3)), np.zeros((4, 3)), spec)


@pytest.mark.parametrize("structure", ["independent", "dependent"])
@pytest.mark.parametrize("kernel", ["auto", "generic", "scalar"])
def test_pose_input_networks_train_as_the_reference_and_the_scalar_kernel(structure, kernel):
    spec = MlpNetworkSpec(
        hidden=(4, 4), structure=structure, pose_inputs=True, max_iterations=40, error_limit=2e-3, learning_rate=0.1
    )
    inputs, targets = pose_set(8, 3)
    upstream = np.random.default_rng(9).uniform(-1, 1, targets.shape)
    fast, slow, scalar = (bp.NetworkState.init(np.random.default_rng(11), 3, spec) for _ in range(3))
    for _ in range(2):
        got = bp.train(fast, inputs, upstream, targets, spec, kernel=kernel)
        want = bp.train_reference(slow, inputs, upstream, targets, spec)
        bp.train(scalar, inputs, upstream, targets, spec, kernel="scalar")
        np.testing.assert_array_equal(got.epochs, want.epochs)
        np.testing.assert_allclose(fast.params, slow.params, rtol=0, atol=1e-9)
        assert fast.params.tobytes() == scalar.params.tobytes()  # every path: the scalar kernel's bits
    assert np.abs(fast.params - bp.NetworkState.init(np.random.default_rng(11), 3, spec).params).max() > 1e-3
    np.testing.assert_allclose(bp.predict(fast, inputs), bp.predict_reference(fast, inputs), atol=1e-12)


def test_the_engine_trains_pose_input_networks_as_train_does():
    spec = MlpNetworkSpec(
        hidden=(4, 4), structure="dependent", pose_inputs=True, max_iterations=40, error_limit=2e-3, learning_rate=0.1
    )
    inputs, targets = pose_set(8, 3)
    engine = bp.TrainingEngine(spec, 3)
    assert engine.supported
    alone = [bp.NetworkState.init(np.random.default_rng(seed), 3, spec) for seed in (4, 5)]
    batched = [state.copy() for state in alone]
    reports = engine.train_many([(state, inputs, targets, targets) for state in batched])
    for state, together, report in zip(alone, batched, reports):
        want = bp.train(state, inputs, targets, targets, spec, kernel="scalar")
        np.testing.assert_array_equal(report.epochs, want.epochs)
        assert together.params.tobytes() == state.params.tobytes()


def test_with_zero_pose_weights_a_pose_network_is_the_two_input_network():
    """The pose's columns of W1 at 0: the outputs are the plain networks' outputs, whatever the pose."""
    plain_spec = MlpNetworkSpec(hidden=(5, 4), structure="dependent")
    pose_spec = plain_spec.model_copy(update={"pose_inputs": True})
    plain = bp.NetworkState.init(np.random.default_rng(2), 3, plain_spec)
    posed = bp.NetworkState.zeros(3, pose_spec)
    for k in range(3):
        W1, *rest = plain.layers(k)
        V1, *vrest = posed.layers(k)
        V1[:, :2], V1[:, 5:] = W1[:, :2], W1[:, 2:]  # (r, phi) and the upstream commands; pose columns 0
        for src, dst in zip(rest, vrest):
            dst[...] = src
    inputs, _ = smooth_set(10)
    poses = np.random.default_rng(6).uniform(-1, 1, (10, 3))
    want = bp.predict(plain, inputs)
    np.testing.assert_allclose(bp.predict(posed, np.hstack([inputs, poses])), want, rtol=0, atol=1e-15)


def test_the_weights_artifact_keeps_the_pose_inputs():
    cfg = config()
    state = bp.NetworkState.init(np.random.default_rng(3), 2, cfg.network)
    back = load_weights(weights_bytes(state), cfg)
    assert back.base == 4 and back.params.tobytes() == state.params.tobytes()


# ------------------------------------------------------------------ the arm from a pose


def test_each_movement_from_its_own_pose_is_one_simulator_per_pose():
    cfg = config(robot__joints=3)
    rng = np.random.default_rng(8)
    limit = cfg.robot.joint_limit
    starts, commands = rng.uniform(-limit, limit, (6, 3)), rng.uniform(-limit, limit, (6, 3))
    batched = Simulator.from_config(cfg).final_angles(commands, start_deg=starts)
    for start, command, got in zip(starts, commands, batched):
        alone = Simulator.from_config(cfg, start.tolist()).final_angles(command)
        assert got.tobytes() == alone.tobytes()
        scalar = simulate_reference(
            (command / limit).tolist(), cfg.robot.plant, cfg.controller, cfg.sim, start=(start / limit).tolist()
        )
        np.testing.assert_allclose(got, np.array(scalar) * limit, rtol=0, atol=1e-9)


def test_pose_inputs_need_movements_from_poses():
    with pytest.raises(SpecError, match="network.pose_inputs"):
        plan(
            ExperimentSpec.model_validate({"protocol": "nn-dependent", "runs": 2, "set": {"network.pose_inputs": True}})
        )
    plan(
        ExperimentSpec.model_validate(
            {"protocol": "nn-dependent", "runs": 2, "set": {"network.pose_inputs": True, "training.start": "random"}}
        )
    )


# ------------------------------------------------------------------ the training process


def test_the_poses_come_from_the_sixth_stream_in_the_stated_order():
    cfg = config()
    proc = TrainingProcess.start(cfg, np.random.default_rng(5))
    records = [proc.step() for _ in range(3)]
    assert STREAMS.index("poses") == 5
    stream = np.random.default_rng(5).spawn(6)[5]
    limit = cfg.robot.joint_limit
    np.testing.assert_array_equal(proc.test_poses, stream.uniform(-limit, limit, (cfg.training.test_targets, 2)))
    for record in records:
        assert record["start"] == stream.uniform(-limit, limit, 2).tolist()
    # the sample's inputs: (r/V_m, phi/180) of its target, then its pose / gamma_m
    accepted = [r for r in records if r["outcome"] == "accepted"]
    arm = Arm.from_spec(cfg.robot)
    for row, record in zip(proc.set_inputs, accepted):
        want = np.concatenate(
            [arm.network_inputs(np.array([[record["x"], record["y"]]]))[0], np.array(record["start"]) / limit]
        )
        np.testing.assert_array_equal(row, want)


def test_with_and_without_pose_inputs_a_run_sees_the_same_targets_and_poses():
    with_pose = run_training(config(pose=True), np.random.default_rng(2))
    without = run_training(config(pose=False), np.random.default_rng(2))
    first = [(r["x"], r["y"], r["start"]) for r in with_pose.records["trained"]][:1]
    assert first == [(r["x"], r["y"], r["start"]) for r in without.records["trained"]][:1]
    assert [r["start"] for r in with_pose.records["tested"]] == [r["start"] for r in without.records["tested"]]
    assert with_pose.metrics["DT_m"] != without.metrics["DT_m"]


def test_the_test_movements_start_at_their_poses():
    cfg = config()
    result = run_training(cfg, np.random.default_rng(4))
    arm = Arm.from_spec(cfg.robot)
    sim = Simulator.from_config(cfg)
    for row in result.records["tested"][:5]:
        start, commands = np.array(row["start"]), np.array(row["commands"])
        achieved = Simulator.from_config(cfg, start.tolist()).final_angles(commands)
        terms = fitness_terms(
            commands,
            achieved,
            np.array([row["x"], row["y"]]),
            arm,
            cfg.fitness.alpha,
            t_mmax=movement_max(arm, cfg.fitness.t_mmax),
            start_deg=start,
        )
        assert row["d_T"] == float(terms["d_T"]) and row["fitness"] == float(terms["fitness"])
        assert not np.array_equal(sim.final_angles(commands), achieved)  # not from home
    turned = [sum(abs(c - q) for c, q in zip(r["commands"], r["start"])) for r in result.records["tested"]]
    assert result.metrics["turned_m"] == pytest.approx(float(np.median(turned)), rel=1e-12)


@pytest.mark.parametrize("seeded", [False, True])
def test_a_resumed_pose_run_equals_an_uninterrupted_one(seeded):
    cfg = config()
    saved: list[bytes] = []
    whole = run_training(cfg, np.random.default_rng(1), seeded=seeded, save_checkpoint=saved.append)
    resumed = run_training(cfg, np.random.default_rng(99), seeded=seeded, checkpoint=saved[2])
    assert resumed.metrics == whole.metrics and resumed.records == whole.records


def test_a_home_run_draws_no_pose_and_records_none():
    result = run_training(config(pose=False, start="home"), np.random.default_rng(1))
    assert "turned_m" not in result.metrics
    assert all("start" not in r for r in result.records["trained"] + result.records["tested"])


# ------------------------------------------------------------------ replay and level 2


def test_pose_networks_answer_a_movement_from_a_pose():
    cfg = config()
    state = bp.NetworkState.init(np.random.default_rng(3), 2, cfg.network)
    arm = Arm.from_spec(cfg.robot)
    target, start = np.array([120.0, 40.0]), np.array([30.0, -50.0])
    body = replay(cfg, target=target.tolist(), start_deg=start.tolist(), solver="networks", networks=lambda: state)
    want = network_commands(state, arm, target[None, :], poses=start)[0]
    assert body["commands_deg"] == want.tolist() and body["source"] == "networks"
    assert not np.array_equal(want, network_commands(state, arm, target[None, :])[0])  # the pose matters


def test_the_learned_path_is_its_movements_run_by_hand():
    cfg = config(**{"sequence.waypoints": 3})
    state = bp.NetworkState.init(np.random.default_rng(3), 2, cfg.network)
    points = waypoints(cfg)
    moves = follow_with_networks(cfg, points, state)
    arm, pose = Arm.from_spec(cfg.robot), np.zeros(2)
    for target, move in zip(points, moves):
        commands = network_commands(state, arm, target[None, :], poses=pose)[0]
        sim = Simulator(
            cfg.robot.joint_plants,
            cfg.controller,
            cfg.sim,
            cfg.robot.joint_limit,
            None if not pose.any() else pose.tolist(),
        )
        achieved = sim.final_angles(commands)
        assert move.start_deg.tolist() == pose.tolist() and move.commands_deg.tolist() == commands.tolist()
        np.testing.assert_array_equal(move.achieved_deg, achieved)
        assert move.distance == float(np.hypot(*(arm.forward(achieved) - target)))
        assert move.movement_deg == pytest.approx(float(np.abs(commands - pose).sum()), rel=1e-12)
        pose = achieved


def test_level2_learned_run_reports_training_and_path():
    spec = ExperimentSpec.model_validate(
        {"protocol": "level2-learned", "runs": 1, "seed": 3, "set": {**SMALL, "sequence.waypoints": 3}}
    )
    result = execute_run(spec, 0, 0)
    assert len(result.records["path"]) == 3 and len(result.groups) == 3
    assert {"path_error", "DT_m", "turned_m", "TS_Total"} <= set(result.metrics)
    assert result.metrics["path_error"] == pytest.approx(np.mean([r["distance"] for r in result.records["path"]]))
    assert "weights" in result.artifacts and result.records["trained"][0]["start"]


def test_the_grid_optimum_of_a_search_from_a_pose_is_the_grid_from_that_pose():
    """Brute force from the pose: every genome evaluated by ReachProblem from the same start; HAEA's gap >= 0."""
    from motionlearn.learning.diagnostics import grid_optimum, training_diagnostics
    from motionlearn.search.fitness import ReachProblem, genomes_from_codes

    cfg = config(haea__bits=3)
    target, start = np.array([110.0, 70.0]), np.array([-90.0, 100.0])
    best, genome = grid_optimum(cfg, target, start)
    codes = np.array(np.meshgrid(*[np.arange(8)] * 2, indexing="ij")).reshape(2, -1).T
    every = ReachProblem(cfg, target, start_deg=start).evaluate(genomes_from_codes(codes, 3))
    assert best == every.max() and best != grid_optimum(cfg, target)[0]
    result = run_training(cfg, np.random.default_rng(2))
    assert training_diagnostics(cfg, result.records["trained"], seeded=False)["grid_gap"] >= 0
    assert result.metrics["grid_gap"] >= 0
