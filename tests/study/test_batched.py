"""Runs of a cell trained together (motionlearn.study.batched) give exactly the runs executed alone."""

from __future__ import annotations

import math

import pytest

from motionlearn.study.batched import execute_runs
from motionlearn.study.experiment import execute_run, plan
from motionlearn.core.spec import ExperimentSpec

SMALL = {
    "robot.joints": 3,
    "training.size": 6,
    "network.max_iterations": 1500,
    "training.test_targets": 10,
    "network.hidden": [4, 4],
}


def _same(a, b) -> None:
    assert a.metrics.keys() == b.metrics.keys()
    for name, value in a.metrics.items():  # NaN (a run that kept no sample has no neighbour jump) equals NaN
        other = b.metrics[name]
        both_nan = isinstance(value, float) and isinstance(other, float) and math.isnan(value) and math.isnan(other)
        assert both_nan or value == other, (name, value, other)
    assert a.histories == b.histories
    assert a.records == b.records
    assert a.groups == b.groups
    assert a.artifacts.keys() == b.artifacts.keys()
    for name in a.artifacts:
        assert a.artifacts[name] == b.artifacts[name], name  # weights: byte for byte


@pytest.mark.parametrize(
    "protocol, extra, engine",
    [
        ("nn-independent", {}, True),
        ("nn-dependent", {}, True),
        ("nn-seeded", {}, True),
        ("nn-independent", {"network.momentum": 0.25, "network.update_order": "library"}, True),
        ("nn-independent", {"network.precision": "float32"}, True),
        (
            "nn-dependent",
            {
                "network.preset": "neuroph-2.5",
                "network.output": "gaussian",  # the library's options
                "network.init_rule": "nguyen-widrow",
            },
            True,
        ),
        ("nn-independent", {"network.momentum": 0.25, "network.momentum_memory": "jump-every-call"}, True),
        ("nn-dependent", {"network.dependent_inputs": "network"}, False),  # chaining: trained call by call
        ("nn-independent", {"network.error_measure": "after-epoch"}, False),  # not an engine case either
    ],
)
def test_batched_runs_equal_runs_alone(protocol, extra, engine):
    spec = ExperimentSpec.model_validate({"protocol": protocol, "runs": 4, "seed": 11, "set": {**SMALL, **extra}})
    cells = plan(spec)
    stats = {}
    batched = execute_runs(spec, 0, range(4), cells=cells, stats=stats)
    assert (stats["engine_calls"] > 0) == engine
    assert sorted(batched) == [0, 1, 2, 3]
    for r in range(4):
        _same(batched[r], execute_run(spec, 0, r, cells=cells))
    # the runs did train, and differently from each other
    assert len({batched[r].artifacts["weights"] for r in range(4)}) == 4
    assert all(batched[r].metrics["epochs_total"] > 0 for r in range(4))


def test_a_protocol_without_training_runs_too():
    spec = ExperimentSpec.model_validate({"protocol": "haea-robots", "runs": 3, "seed": 2, "set": {"targets.count": 3}})
    cells = plan(spec)
    batched = execute_runs(spec, 1, [0, 2], cells=cells)
    for r in (0, 2):
        _same(batched[r], execute_run(spec, 1, r, cells=cells))


def test_an_error_in_one_run_is_raised_after_the_others_finish():
    spec = ExperimentSpec.model_validate({"protocol": "nn-independent", "runs": 3, "seed": 1, "set": SMALL})
    finished = []

    def on_run_done(run_index, result):
        if run_index == 1:
            raise ValueError("run 1 broke")
        finished.append(run_index)

    with pytest.raises(ValueError, match="run 1 broke"):
        execute_runs(spec, 0, range(3), on_run_done=on_run_done)
    assert sorted(finished) == [0, 2]


def test_errors_dict_keeps_the_other_runs_results():
    spec = ExperimentSpec.model_validate({"protocol": "nn-independent", "runs": 3, "seed": 1, "set": SMALL})

    def on_run_done(run_index, result):
        if run_index == 1:
            raise ValueError("run 1 broke")

    errors = {}
    results = execute_runs(spec, 0, range(3), on_run_done=on_run_done, errors=errors)
    assert sorted(results) == [0, 2] and list(errors) == [1]
    assert isinstance(errors[1], ValueError)
    for r in (0, 2):
        _same(results[r], execute_run(spec, 0, r))


def test_each_run_resumes_from_its_own_checkpoint_beside_fresh_ones():
    """Per-run progress, checkpoints and saves: run 1 resumes mid-way, runs 0 and 2 start fresh, and
    all three end as the uninterrupted runs alone."""
    spec = ExperimentSpec.model_validate({"protocol": "nn-seeded", "runs": 3, "seed": 4, "set": SMALL})
    cells = plan(spec)
    saved = []
    alone = {
        r: execute_run(spec, 0, r, cells=cells, save_checkpoint=saved.append if r == 1 else None) for r in range(3)
    }
    assert len(saved) >= 3
    progress = {r: [] for r in range(3)}
    saves = {r: [] for r in range(3)}
    results = execute_runs(
        spec,
        0,
        range(3),
        cells=cells,
        checkpoints={1: saved[len(saved) // 2]},
        progress={r: (lambda d, t, info, r=r: progress[r].append(d)) for r in range(3)},
        save_checkpoint={r: saves[r].append for r in range(3)},
    )
    for r in range(3):
        _same(results[r], alone[r])
        assert progress[r] and saves[r]
    assert len(saves[1]) < len(saved)  # run 1 went on from the middle
    assert saves[1][-1] == saved[-1]  # ...to the same last state
    assert progress[1][0] > progress[0][0]


@pytest.mark.parametrize("workers, batch", [(1, 3), (2, 0)])
def test_run_experiment_batched_equals_unbatched(workers, batch):
    from motionlearn.study.runner import run_experiment

    spec = ExperimentSpec.model_validate(
        {
            "protocol": "nn-capacity",
            "runs": 3,
            "seed": 5,
            "set": {k: v for k, v in SMALL.items() if k != "network.hidden"},
        }
    )
    plain = run_experiment(spec, workers=1)
    done = []
    together = run_experiment(spec, workers=workers, batch=batch, on_run_done=lambda d, t: done.append((d, t)))
    assert together.summary == plain.summary
    assert sorted(together.results) == sorted(plain.results) and len(plain.results) == 4 * 3  # 4 cells x 3 runs
    for key in plain.results:
        _same(together.results[key], plain.results[key])
    assert done == [(i, 12) for i in range(1, 13)]  # run by run, not batch by batch


def test_cli_run_batch_prints_the_same_results():
    import json

    from typer.testing import CliRunner

    from motionlearn.cli import app

    args = [
        "run",
        "nn-independent",
        "--runs",
        "2",
        "--workers",
        "1",
        "--json",
        *[f"--set={k}={json.dumps(v) if isinstance(v, list) else v}" for k, v in SMALL.items()],
    ]
    plain = CliRunner().invoke(app, args)
    together = CliRunner().invoke(app, [*args, "--batch", "0"])
    assert plain.exit_code == 0 and together.exit_code == 0, plain.output + together.output
    assert json.loads(together.stdout)["summary"] == json.loads(plain.stdout)["summary"]
    bad = CliRunner().invoke(app, [*args, "--batch", "-1"])
    assert bad.exit_code == 2 and "--batch" in bad.output


# ---------------------------------------------------------------- one engine for cells and protocols


def _mixed_calls(spec, seed: int):
    """Calls of other shapes with one rule: 2 and 3 joints, independent and dependent, with and without
    the start pose as inputs (input widths 2 to 7), sets of 1..9 patterns."""
    import numpy as np

    from motionlearn.learning import nn

    rng = np.random.default_rng(seed)
    calls = []
    for joints, structure, pose in [
        (3, "independent", False),
        (3, "dependent", False),
        (2, "dependent", True),
        (3, "dependent", True),
        (2, "independent", False),
        (3, "independent", True),
    ] * 2:
        call_spec = spec.model_copy(update={"structure": structure, "pose_inputs": pose})
        state = nn.NetworkState.init(rng, joints, call_spec)
        n = int(rng.integers(1, 10))
        inputs = rng.uniform(-1, 1, (n, state.base))
        targets = rng.uniform(-0.8, 0.8, (n, joints))
        calls.append((state, inputs, rng.uniform(-1, 1, (n, joints)), targets, call_spec))
    return calls


@pytest.mark.parametrize("precision", ["float64", "float32-fma"])
def test_one_engine_trains_calls_of_other_shapes_padded_as_each_alone(precision):
    """Calls of several joint counts, structures and input widths in one engine whose jobs are padded to
    9 inputs (wider than any call's 7): each call's weights, velocities, epochs and errors are those of
    the call trained alone and unpadded (float64: the scalar kernel; float32-fma: train() on its path)."""
    import numpy as np

    from motionlearn.learning import nn
    from motionlearn.learning.nn.engine import rule_key
    from motionlearn.core.spec import MlpNetworkSpec

    spec = MlpNetworkSpec(hidden=(4, 4), max_iterations=300, error_limit=2e-3, learning_rate=0.1, precision=precision)
    mine, theirs = _mixed_calls(spec, 3), _mixed_calls(spec, 3)
    engine = nn.TrainingEngine(spec, 3, inputs=9)
    assert engine.NIN == 9
    tickets = [engine.submit(state, i, u, t, spec=s) for state, i, u, t, s in mine]
    got = {}
    while len(got) < len(tickets):
        got.update(engine.advance())
    assert engine.steps[1] == sum(int(got[tk].epochs.sum()) * len(c[1]) for tk, c in zip(tickets, mine))
    kernel = "scalar" if precision == "float64" else "auto"
    for ticket, (state, *_), (ref, inputs, upstream, targets, call_spec) in zip(tickets, mine, theirs):
        want = nn.train(ref, inputs, upstream, targets, call_spec, kernel=kernel)
        for name in ("epochs", "error", "converged"):
            np.testing.assert_array_equal(getattr(got[ticket], name), getattr(want, name), err_msg=name)
        assert state.params.tobytes() == ref.params.tobytes()
        assert state.velocity.tobytes() == ref.velocity.tobytes()
    assert len({int(e) for r in got.values() for e in r.epochs}) > 3  # jobs stopped at different epochs
    with pytest.raises(ValueError, match="rule"):  # another rule is refused by name
        other = spec.model_copy(update={"learning_rate": 0.2})
        engine.submit(
            nn.NetworkState.init(np.random.default_rng(0), 3, other),
            np.zeros((1, 2)),
            None,
            np.zeros((1, 3)),
            spec=other,
        )
    assert rule_key(spec) == engine.key
    narrow = nn.TrainingEngine(spec, 2, inputs=2)
    with pytest.raises(ValueError, match="inputs"):
        dep = spec.model_copy(update={"structure": "dependent"})
        narrow.submit(
            nn.NetworkState.init(np.random.default_rng(0), 3, dep),
            np.zeros((1, 2)),
            np.zeros((1, 3)),
            np.zeros((1, 3)),
            spec=dep,
        )


CROSS = {
    "robot.joints": 3,
    "training.size": 5,
    "network.max_iterations": 1200,
    "training.test_targets": 8,
    "network.hidden": [4, 4],
}


@pytest.mark.parametrize("precision", ["float64", "float32-fma"])
def test_runs_of_several_protocols_and_cells_share_one_engine_as_each_alone(precision):
    """nn-independent, nn-dependent and nn-seeded runs at 3 joints and a 2-joint nn-dependent run (another
    cell, narrower jobs) in one stream through 3 slots (a slot whose run ends takes the next: more jobs than
    slots): one engine per rule serves them all, its jobs padded to the widest, and every run's numbers
    equal the run executed alone."""
    from motionlearn.study.batched import Job, execute_many, network_widths

    jobs = []
    for protocol in ("nn-independent", "nn-dependent", "nn-seeded"):
        spec = ExperimentSpec.model_validate(
            {"protocol": protocol, "runs": 2, "seed": 7, "set": {**CROSS, "network.precision": precision}}
        )
        cells = plan(spec)
        jobs += [Job(spec, 0, r, cells, tag=(protocol, 0, r)) for r in range(2)]
    # another cell: the 2-joint robot of nn-dependent (narrower jobs in the same engine)
    spec2 = ExperimentSpec.model_validate(
        {
            "protocol": "nn-dependent",
            "runs": 1,
            "seed": 9,
            "set": {**CROSS, "robot.joints": 2, "network.precision": precision},
        }
    )
    jobs.append(Job(spec2, 0, 0, plan(spec2), tag=("two-joints", 0, 0)))
    widths = network_widths(jobs)
    assert list(widths.values()) == [4]  # one rule; the dependent 3-joint nets' 4 inputs are the widest
    stats: dict = {}
    ended = []
    results = execute_many(jobs, slots=3, widths=widths, stats=stats, on_run_done=lambda job, _r: ended.append(job.key))
    assert stats["engines"] == 1 and stats["engine_calls"] > 0
    assert 0 < stats["engine_updates"] <= stats["engine_lane_steps"]
    assert set(stats["updates"]) == {(p, (4, 4)) for p in ("nn-independent", "nn-dependent", "nn-seeded")}
    assert sum(stats["updates"].values()) == stats["engine_updates"]
    assert list(results) == [job.key for job in jobs] and sorted(ended) == sorted(results)
    for job in jobs:
        _same(results[job.key], execute_run(job.spec, job.cell_index, job.run_index, cells=job.cells))
    assert len({results[job.key].artifacts["weights"] for job in jobs}) == len(jobs)


@pytest.mark.parametrize("workers", [1, 2])
def test_run_study_one_queue_for_every_protocol_equals_each_run_alone(workers):
    """runner.run_study: the runs of two nn protocols and a protocol that never trains in one queue read by
    ``workers`` processes of 2 slots each: every outcome's summary and run equal the experiment run
    alone, an outcome is announced once as its last run ends, and each process had one engine."""
    from motionlearn.study.runner import run_experiment, run_study

    specs = [
        ExperimentSpec.model_validate({"protocol": p, "runs": 2, "seed": 3, "set": CROSS})
        for p in ("nn-independent", "nn-dependent")
    ]
    specs.append(ExperimentSpec.model_validate({"protocol": "step-response", "runs": 1, "seed": 3}))
    announced, progress, stats = [], [], []
    outcomes = run_study(
        specs,
        workers=workers,
        slots=2,
        stats=stats,
        on_run_done=lambda i, done, total: progress.append((i, done, total)),
        on_experiment_done=lambda i, outcome: announced.append((i, len(outcome.results))),
    )
    assert sorted(announced) == [(i, len(o.results)) for i, o in enumerate(outcomes)]
    assert len(stats) == workers and all(s["engines"] <= 1 for s in stats) and sum(s["engines"] for s in stats) >= 1
    for i, (spec, outcome) in enumerate(zip(specs, outcomes)):
        alone = run_experiment(spec, workers=1)
        assert outcome.spec == spec and outcome.summary == alone.summary and outcome.wall_seconds > 0
        assert sorted(outcome.results) == sorted(alone.results)
        for key in alone.results:
            _same(outcome.results[key], alone.results[key])
        mine = [done for j, done, _ in progress if j == i]
        assert mine == list(range(1, len(alone.results) + 1))
