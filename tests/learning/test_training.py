"""The training process (MODEL.md section 3), testing, and the seeded loop (section 4):
removal and queueing of failed samples, the queue limit, TS_Total, the threshold
rules in each branch, medians, dependent upstream inputs, checkpoints and seeds."""

from __future__ import annotations

import json

import numpy as np
import pytest

from motionlearn.learning import nn, training
from motionlearn.arm.kinematics import Arm
from motionlearn.arm.sim import Simulator
from motionlearn.core.spec import RunConfig, TrainingSpec
from motionlearn.core.paths import apply_overrides
from motionlearn.learning.training import (
    TrainingProcess,
    load_weights,
    queue_limit,
    run_training,
    seed_population,
    seeded_generations,
)

TINY = {
    "robot.joints": 2,
    "network.hidden": [3, 3],
    "training.size": 5,
    "training.test_targets": 15,
    "network.max_iterations": 150,
    "network.learning_rate": 0.05,
}


def config(**overrides) -> RunConfig:
    return apply_overrides(RunConfig(), {**TINY, **{k.replace("__", "."): v for k, v in overrides.items()}})


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def drive(proc: TrainingProcess) -> list[dict]:
    records = []
    while not proc.done:
        records.append(proc.step())
    return records


def as_json(result) -> str:
    return json.dumps(result.to_json(), sort_keys=True, allow_nan=True)


FAIL = {"network__max_iterations": 1, "network__error_limit": 1e-12}  # every training call fails


# ------------------------------------------------------------------ section 3


def test_queue_limit_values():
    assert [queue_limit(TrainingSpec(size=s)) for s in (60, 80, 100)] == [75, 100, 125]
    assert queue_limit(TrainingSpec(size=6)) == 7  # floor(7.5)
    assert queue_limit(TrainingSpec(size=5, queue_factor=0)) == 0


def test_forced_failure_queues_until_limit_then_drops():
    cfg = config(training__size=4, **FAIL)
    proc = TrainingProcess.start(cfg, rng(1))
    ts_rq = queue_limit(cfg.training)
    assert ts_rq == 5
    records = drive(proc)
    outcomes = [r["outcome"] for r in records]
    # 4 new + 5 pops; the first 5 failures are queued (TS_RQ), the rest dropped
    assert len(records) == 4 + ts_rq
    assert outcomes == ["queued"] * 5 + ["dropped"] * 4
    assert [r["source"] for r in records] == ["new"] * 4 + ["queue"] * 5
    assert proc.counters.queued_total == ts_rq and proc.counters.dropped == 4
    assert proc.ts_total == 0 and proc.set_inputs.shape == (0, 2) and proc.set_commands.shape == (0, 2)
    # FIFO: the pops are the failed targets in the order they were queued
    queued_xy = [(r["x"], r["y"]) for r in records if r["outcome"] == "queued"]
    popped_xy = [(r["x"], r["y"]) for r in records if r["source"] == "queue"]
    assert popped_xy == queued_xy
    res = proc.finish(with_weights=False)
    assert res.metrics["TS_Total"] == 0 and res.metrics["queued_total"] == 5 and res.metrics["dropped"] == 4


def test_no_queue_with_zero_factor():
    cfg = config(training__size=3, training__queue_factor=0.0, **FAIL)
    records = drive(TrainingProcess.start(cfg, rng(2)))
    assert [r["outcome"] for r in records] == ["dropped"] * 3


def test_failed_sample_removed_from_every_set_and_retrained(monkeypatch):
    """Fail exactly the 3rd sample: the sets after it equal the sets before it; it is queued."""
    real = nn.train
    calls = []

    def fake(state, inputs, upstream, targets, spec):
        report = real(state, inputs, upstream, targets, spec)
        calls.append(len(inputs))
        if len(calls) == 3:  # the call that added sample 3 (samples 1, 2 accepted -> 1 call each)
            report.converged[:] = [True, False]  # one network "hits I_NN"
        return report

    cfg = config(network__max_iterations=20000, network__error_limit=0.05)  # everything else converges
    proc = TrainingProcess.start(cfg, rng(3))
    monkeypatch.setattr(nn, "train", fake)
    proc.step(), proc.step()
    before = (proc.set_xy.copy(), proc.set_inputs.copy(), proc.set_commands.copy())
    assert proc.ts_total == 2
    rec = proc.step()
    assert rec["outcome"] == "queued" and "retrain_epochs" in rec
    assert calls == [1, 2, 3, 2]  # trained with the sample, then retrained on the reduced sets
    for now, then in zip((proc.set_xy, proc.set_inputs, proc.set_commands), before):
        np.testing.assert_array_equal(now, then)
    assert proc.queue == [[rec["x"], rec["y"]]]
    records = [*drive(proc)]
    assert records[-1]["source"] == "queue" and (records[-1]["x"], records[-1]["y"]) == (rec["x"], rec["y"])


def test_ts_total_counts_and_progress():
    cfg = config(training__size=6, network__max_iterations=60)  # some fail, some pass
    calls = []
    res = run_training(cfg, rng(4), progress=lambda **kw: calls.append(kw))
    trained = res.records["trained"]
    outcomes = [r["outcome"] for r in trained]
    m = res.metrics
    assert "accepted" in outcomes and "queued" in outcomes  # both happen with these parameters
    assert m["TS_Total"] == outcomes.count("accepted") == trained[-1]["ts_size"] == res.histories["ts_size"][-1]
    assert m["queued_total"] == outcomes.count("queued") <= queue_limit(cfg.training)
    assert m["dropped"] == outcomes.count("dropped")
    assert m["targets_tried"] == len(trained) == cfg.training.size + m["queued_total"]
    assert sum(r["source"] == "new" for r in trained) == cfg.training.size
    assert m["generations_mean"] == pytest.approx(np.mean([r["generations"] for r in trained]))
    assert m["epochs_total"] == sum(sum(r["epochs"]) + sum(r.get("retrain_epochs", [])) for r in trained)
    # progress after every target: done counts up, total = TS_size + queued so far
    assert [c["done"] for c in calls] == list(range(1, len(trained) + 1))
    queued_so_far = np.cumsum([o == "queued" for o in outcomes])
    assert [c["total"] for c in calls] == list(cfg.training.size + queued_so_far)
    assert [c["ts"] for c in calls] == [r["ts_size"] for r in trained]


def test_testing_uses_median_and_clipped_network_commands():
    cfg = config(training__size=4, robot__joints=3, network__structure="dependent")
    res = run_training(cfg, rng(5))
    tested = res.records["tested"]
    assert len(tested) == cfg.training.test_targets
    d = np.array([t["d_T"] for t in tested])
    f = np.array([t["fitness"] for t in tested])
    assert res.metrics["DT_m"] == float(np.median(d)) and res.metrics["f_m"] == float(np.median(f))
    # independent recomputation from the weights artifact
    arm, sim = Arm.from_spec(cfg.robot), Simulator.from_config(cfg)
    xy = np.array([[t["x"], t["y"]] for t in tested])
    state = load_weights(res.artifacts["weights"], cfg)
    cmd = np.clip(nn.predict(state, arm.network_inputs(xy)) * 120.0, -120.0, 120.0)
    np.testing.assert_allclose(cmd, [t["commands"] for t in tested], rtol=0, atol=1e-9)
    np.testing.assert_allclose(arm.distance(sim.final_angles(cmd), xy), d, rtol=0, atol=1e-9)
    assert np.abs(cmd).max() <= 120.0
    # the artifact is the torch state_dict of ArmNetworks: its chained forward gives the same commands
    import torch

    from motionlearn.learning.networks import load_state_dict_bytes

    nets = load_state_dict_bytes(res.artifacts["weights"], cfg.robot.joints, cfg.network)
    with torch.no_grad():
        out = nets(torch.from_numpy(arm.network_inputs(xy))).numpy()
    np.testing.assert_allclose(np.clip(out * 120.0, -120, 120), cmd, rtol=0, atol=1e-9)


def test_dependent_upstream_inputs_are_haea_commands(monkeypatch):
    real = nn.train
    seen = []

    def spy(state, inputs, upstream, targets, spec):
        seen.append((np.array(inputs), np.array(upstream), np.array(targets), spec.dependent_inputs))
        return real(state, inputs, upstream, targets, spec)

    monkeypatch.setattr(nn, "train", spy)
    cfg = config(robot__joints=3, network__structure="dependent", training__size=4)
    proc = TrainingProcess.start(cfg, rng(6))
    assert list(proc.state.in_features) == [2, 3, 4]
    records = drive(proc)
    accepted = [r for r in records if r["outcome"] == "accepted"]
    inputs, upstream, targets, mode = seen[-1]
    assert mode == "haea"
    np.testing.assert_array_equal(upstream, targets)  # the HAEA solution's normalized commands
    if accepted:
        expected = np.array([r["commands"] for r in accepted]) / 120.0
        np.testing.assert_allclose(upstream[: len(accepted)], expected, rtol=0, atol=1e-12)
        arm = Arm.from_spec(cfg.robot)
        np.testing.assert_allclose(inputs, arm.network_inputs(np.array([[r["x"], r["y"]] for r in accepted])))


def test_dependent_inputs_network_option_is_used():
    """ "network": training feeds the upstream nets' own outputs, so the trained weights differ."""
    runs = {}
    for mode in ("haea", "network"):
        cfg = config(robot__joints=3, network__structure="dependent", network__dependent_inputs=mode, training__size=3)
        proc = TrainingProcess.start(cfg, rng(17))
        drive(proc)
        runs[mode] = proc
    np.testing.assert_array_equal(runs["haea"].new_targets, runs["network"].new_targets)
    first = [r["commands"] for r in runs["haea"].trained_records[:1]]
    assert first == [r["commands"] for r in runs["network"].trained_records[:1]]  # same first search
    assert not np.array_equal(runs["haea"].state.params, runs["network"].state.params)


# ------------------------------------------------------------------ section 4


def test_seed_population():
    genome = np.array([1, 0, 1, 1, 0, 0, 1, 0], dtype=np.uint8)
    pop = seed_population(genome, 2000, rng(7), "one-plus-mutants")
    assert pop.shape == (2000, 8) and pop.dtype == np.uint8
    np.testing.assert_array_equal(pop[0], genome)
    flips = (pop[1:] != genome).mean()
    assert abs(flips - 1 / 8) < 0.01
    copies = seed_population(genome, 5, rng(7), "all-copies")
    assert (copies == genome).all()
    assert seeded_generations(config().haea, config().seeded) == 5
    assert seeded_generations(config(haea__generations=3).haea, config().seeded) == 1
    assert seeded_generations(config(haea__generations=22).haea, config().seeded) == 5


def _check_threshold_rules(proc: TrainingProcess, records: list[dict]) -> set[str]:
    """Every record follows section 4 given the threshold before it; returns the branches seen."""
    cfg = proc.cfg
    beta, g, g_p = cfg.seeded.beta, cfg.haea.generations, seeded_generations(cfg.haea, cfg.seeded)
    before = proc.threshold_initial
    assert cfg.seeded.threshold_init[0] <= before <= cfg.seeded.threshold_init[1]
    seen = set()
    for r in records:
        after, d = r["threshold"], r["d_NT"]
        if d is None:
            assert not r["seeded"] and after == before
            seen.add("no-trained")
        elif d < before:
            assert r["seeded"]
            if r["seed_met_f_min"]:
                assert after == before and r["generations"] <= g_p
                seen.add("near-met")
            else:
                assert after == max(0.0, before - beta * d) and g_p <= r["generations"] <= g_p + g
                seen.add("near-missed-floor" if after == 0.0 else "near-missed")
        else:
            assert not r["seeded"] and after == before + beta * d and r["generations"] <= g
            seen.add("far")
        before = after
    assert proc.histories["threshold"] == [r["threshold"] for r in records]
    return seen


def test_threshold_near_met_unchanged():
    cfg = config(training__size=6, seeded__threshold_init=[1000.0, 1001.0], haea__f_min=-0.6, network__error_limit=0.05)
    proc = TrainingProcess.start(cfg, rng(8), seeded=True)
    seen = _check_threshold_rules(proc, drive(proc))
    assert "near-met" in seen and "no-trained" in seen


def test_threshold_near_missed_decreases_floors_then_far_increases():
    # f_min unreachable: every seeded search misses -> decrease (beta large -> floor 0) -> far branch
    cfg = config(
        training__size=6,
        seeded__threshold_init=[300.0, 301.0],
        seeded__beta=2.0,
        haea__f_min=-1e-6,
        network__error_limit=0.05,
    )
    proc = TrainingProcess.start(cfg, rng(9), seeded=True)
    records = drive(proc)
    seen = _check_threshold_rules(proc, records)
    assert {"near-missed-floor", "far"} <= seen
    missed = [r for r in records if r["seeded"]]
    g_p = seeded_generations(cfg.haea, cfg.seeded)
    assert all(r["generations"] == g_p + cfg.haea.generations for r in missed)  # G_p then the full G
    res = proc.finish(with_weights=False)
    assert res.metrics["seeded_fraction"] == pytest.approx(len(missed) / len(records))


def test_threshold_default_run_mixed_branches():
    cfg = config(training__size=8, network__structure="dependent", network__error_limit=0.02)
    proc = TrainingProcess.start(cfg, rng(10), seeded=True)
    seen = _check_threshold_rules(proc, drive(proc))
    assert len(seen) >= 2


# ------------------------------------------------------------------ reproducibility and checkpoints


def test_same_seed_identical_different_seed_differs():
    cfg = config(training__size=4, network__structure="dependent")
    a, b, c = (run_training(cfg, rng(s), seeded=True) for s in (11, 11, 12))
    assert as_json(a) == as_json(b) and a.artifacts["weights"] == b.artifacts["weights"]
    assert as_json(a) != as_json(c) and a.artifacts["weights"] != c.artifacts["weights"]


@pytest.mark.parametrize("seeded", [False, True])
def test_checkpoint_resume_identical(seeded):
    cfg = config(training__size=5, network__structure="dependent", network__momentum=0.25, network__max_iterations=80)
    saves: list[bytes] = []
    full = run_training(cfg, rng(13), seeded=seeded, save_checkpoint=saves.append)
    assert len(saves) == full.metrics["targets_tried"]
    assert full.metrics["queued_total"] > 0  # the queue is part of what resumes
    for k in (1, 3, len(saves) - 1):
        resumed = run_training(cfg, rng(999), seeded=seeded, checkpoint=saves[k - 1])
        assert as_json(resumed) == as_json(full)
        assert resumed.artifacts["weights"] == full.artifacts["weights"]


def test_checkpoint_every_and_safe_format():
    cfg = config(training__size=5)
    saves: list[bytes] = []
    res = run_training(cfg, rng(14), save_checkpoint=saves.append, checkpoint_every=2)
    assert len(saves) == res.metrics["targets_tried"] // 2
    with np.load(__import__("io").BytesIO(saves[0]), allow_pickle=False) as npz:  # no pickled objects
        assert {"params", "velocity", "header", "set_inputs"} <= set(npz.files)
        assert all(npz[f].dtype != object for f in npz.files)
    with pytest.raises(ValueError, match="different config"):
        TrainingProcess.from_bytes(config(training__size=6), saves[0])
    with pytest.raises(ValueError, match="different config"):
        TrainingProcess.from_bytes(cfg, saves[0], seeded=True)


def test_resume_mid_process_step_by_step():
    """Stop at target k, serialize, rebuild from bytes alone, finish: the state matches an uninterrupted run."""
    cfg = config(training__size=5, network__structure="dependent")
    a = TrainingProcess.start(cfg, rng(15), seeded=True)
    b = TrainingProcess.start(cfg, rng(15), seeded=True)
    for _ in range(3):
        a.step(), b.step()
    b = TrainingProcess.from_bytes(cfg, b.to_bytes(), seeded=True)
    drive(a), drive(b)
    np.testing.assert_array_equal(a.state.params, b.state.params)
    assert a.threshold == b.threshold and a.trained_records == b.trained_records
    ra, rb = a.finish(), b.finish()
    assert as_json(ra) == as_json(rb) and ra.artifacts["weights"] == rb.artifacts["weights"]


def test_common_random_targets_across_structures():
    """The run's streams are split: training and test targets do not depend on the search."""
    ind = TrainingProcess.start(config(), rng(16))
    dep = TrainingProcess.start(config(network__structure="dependent"), rng(16), seeded=True)
    np.testing.assert_array_equal(ind.new_targets, dep.new_targets)
    np.testing.assert_array_equal(ind.test_targets, dep.test_targets)


def test_module_names():
    assert callable(training.evaluate_networks) and callable(training.weights_bytes)
