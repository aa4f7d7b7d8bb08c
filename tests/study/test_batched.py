"""Runs of a cell trained together (motionlearn.study.batched) give exactly the runs executed alone."""

from __future__ import annotations

import math

import pytest

from motionlearn.study.batched import execute_runs
from motionlearn.study.experiment import execute_run, plan
from motionlearn.core.spec import ExperimentSpec

SMALL = {"robot.joints": 3, "training.size": 6, "network.max_iterations": 1500, "training.test_targets": 10,
         "network.hidden": [4, 4]}


def _same(a, b) -> None:
    assert a.metrics.keys() == b.metrics.keys()
    for name, value in a.metrics.items():   # NaN (a run that kept no sample has no neighbour jump) equals NaN
        other = b.metrics[name]
        both_nan = isinstance(value, float) and isinstance(other, float) and math.isnan(value) and math.isnan(other)
        assert both_nan or value == other, (name, value, other)
    assert a.histories == b.histories
    assert a.records == b.records
    assert a.groups == b.groups
    assert a.artifacts.keys() == b.artifacts.keys()
    for name in a.artifacts:
        assert a.artifacts[name] == b.artifacts[name], name  # weights: byte for byte


@pytest.mark.parametrize("protocol, extra, engine", [
    ("nn-independent", {}, True),
    ("nn-dependent", {}, True),
    ("nn-seeded", {}, True),
    ("nn-independent", {"network.momentum": 0.25, "network.update_order": "library"}, True),
    ("nn-independent", {"network.precision": "float32"}, True),
    ("nn-dependent", {"network.preset": "neuroph-2.5", "network.output": "gaussian",   # the library's options
                      "network.init_rule": "nguyen-widrow"}, True),
    ("nn-independent", {"network.momentum": 0.25, "network.momentum_memory": "jump-every-call"}, True),
    ("nn-dependent", {"network.dependent_inputs": "network"}, False),  # chaining: trained call by call
    ("nn-independent", {"network.error_measure": "after-epoch"}, False),  # not an engine case either
])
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
    alone = {r: execute_run(spec, 0, r, cells=cells, save_checkpoint=saved.append if r == 1 else None)
             for r in range(3)}
    assert len(saved) >= 3
    progress = {r: [] for r in range(3)}
    saves = {r: [] for r in range(3)}
    results = execute_runs(
        spec, 0, range(3), cells=cells, checkpoints={1: saved[len(saved) // 2]},
        progress={r: (lambda d, t, info, r=r: progress[r].append(d)) for r in range(3)},
        save_checkpoint={r: saves[r].append for r in range(3)},
    )
    for r in range(3):
        _same(results[r], alone[r])
        assert progress[r] and saves[r]
    assert len(saves[1]) < len(saved)                      # run 1 went on from the middle
    assert saves[1][-1] == saved[-1]                       # ...to the same last state
    assert progress[1][0] > progress[0][0]


@pytest.mark.parametrize("workers, batch", [(1, 3), (2, 0)])
def test_run_experiment_batched_equals_unbatched(workers, batch):
    from motionlearn.study.runner import run_experiment

    spec = ExperimentSpec.model_validate({"protocol": "nn-capacity", "runs": 3, "seed": 5,
                                          "set": {k: v for k, v in SMALL.items() if k != "network.hidden"}})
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

    args = ["run", "nn-independent", "--runs", "2", "--workers", "1", "--json",
            *[f"--set={k}={json.dumps(v) if isinstance(v, list) else v}" for k, v in SMALL.items()]]
    plain = CliRunner().invoke(app, args)
    together = CliRunner().invoke(app, [*args, "--batch", "0"])
    assert plain.exit_code == 0 and together.exit_code == 0, plain.output + together.output
    assert json.loads(together.stdout)["summary"] == json.loads(plain.stdout)["summary"]
    bad = CliRunner().invoke(app, [*args, "--batch", "-1"])
    assert bad.exit_code == 2 and "--batch" in bad.output
