"""nn-adaptive (MODEL.md section 7): training stops drawing new targets once the seeded loop's threshold has
converged. Checked against the rule written out by hand, and against the fixed run of the same seed: every
random draw is shared up to the stop, so the stopped run's records are the fixed run's first ones, bit for
bit, and a resumed run equals an uninterrupted one."""

from __future__ import annotations

import numpy as np
import pytest

from motionlearn.study.experiment import plan
from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.core.seeding import run_seed_sequence
from motionlearn.core.spec import ExperimentSpec, RunConfig
from motionlearn.core.paths import SpecError, apply_overrides
from motionlearn.learning.training import TrainingProcess, run_training, threshold_converged

SMALL = {
    "robot.joints": 2,
    "network.hidden": [4, 4],
    "network.structure": "dependent",
    "network.max_iterations": 300,
    "training.size": 14,
    "training.test_targets": 5,
    "haea.generations": 6,
    "haea.population": 8,
    "haea.bits": 4,
    "haea.f_min": -0.08,
}


def config(**extra) -> RunConfig:
    return apply_overrides(RunConfig(), {**SMALL, **extra})


def rng(run: int = 0) -> np.random.Generator:
    return np.random.default_rng(run_seed_sequence(3, run))


@pytest.mark.parametrize(
    "history, window, tolerance, expected",
    [
        ([10.0] * 9, 10, 0.05, False),  # fewer targets than the window
        ([10.0] * 10, 10, 0.05, True),
        ([50.0] + [10.0] * 10, 10, 0.05, True),  # only the last window counts
        ([10.0] * 9 + [10.6], 10, 0.05, False),  # range 0.6 > 0.05 x mean 10.06
        ([10.0] * 9 + [10.6], 10, 0.06, True),  # 0.6 <= 0.06 x 10.06 = 0.604
        ([0.0] * 4, 4, 0.05, True),  # a threshold at 0 throughout
        ([0.0, 0.0, 0.0, 1.0], 4, 0.5, False),  # range 1 > 0.5 x 0.25
    ],
)
def test_the_stopping_rule_by_hand(history, window, tolerance, expected):
    assert threshold_converged(history, window, tolerance) is expected


def test_a_stopped_run_is_the_fixed_run_cut_short():
    fixed = run_training(config(), rng(), seeded=True)
    stopped = run_training(
        config(**{"training.stop": "threshold-converged", "training.stop_window": 3, "training.stop_tolerance": 0.5}),
        rng(),
        seeded=True,
    )
    n = stopped.metrics["new_targets"]
    assert stopped.metrics["stopped_early"] == 1.0 and 3 <= n < SMALL["training.size"]
    assert "stopped_early" not in fixed.metrics and fixed.metrics["new_targets"] == SMALL["training.size"]
    a, b = fixed.records["trained"], stopped.records["trained"]
    cut = next(i for i, r in enumerate(b) if r.get("stopped"))
    assert [r["source"] for r in b[: cut + 1]].count("new") == n
    strip = lambda r: {k: v for k, v in r.items() if k != "stopped"}  # noqa: E731
    assert [strip(r) for r in b[: cut + 1]] == a[: cut + 1]  # the same draws, bit for bit
    assert all(r["source"] == "queue" for r in b[cut + 1 :])  # then only the queued targets
    hist = stopped.histories["threshold"][: cut + 1]
    assert threshold_converged(hist, 3, 0.5) and not any(
        threshold_converged(hist[:i], 3, 0.5) for i in range(1, cut + 1)
    )
    assert stopped.metrics["targets_tried"] == len(b) < len(a)


def test_a_resumed_run_keeps_its_stop():
    cfg = config(**{"training.stop": "threshold-converged", "training.stop_window": 3, "training.stop_tolerance": 0.5})
    whole = run_training(cfg, rng(1), seeded=True)
    proc = TrainingProcess.start(cfg, rng(1), seeded=True)
    while proc.counters.stopped_at is None and not proc.done:
        proc.step()
    resumed = run_training(cfg, rng(99), seeded=True, checkpoint=proc.to_bytes())  # rng ignored on resume
    assert resumed.metrics == whole.metrics
    assert resumed.records == whole.records


def test_the_protocol_pairs_each_dof_with_its_fixed_cell():
    cells = plan(ExperimentSpec(protocol="nn-adaptive", runs=2))
    assert [(c.config.robot.joints, c.config.training.stop) for c in cells] == [
        (2, "fixed"),
        (2, "threshold-converged"),
        (3, "fixed"),
        (3, "threshold-converged"),
    ]
    seeded = {c.label: c.config for c in plan(ExperimentSpec(protocol="nn-seeded", runs=2))}
    # the fixed cells are nn-seeded's cells exactly (the baseline on the same seeds)
    for cell in cells[::2]:
        twin = next(cfg for cfg in seeded.values() if cfg.robot.joints == cell.config.robot.joints)
        assert cell.config == twin
    assert "stopped_early" in PROTOCOLS["nn-adaptive"].metrics


@pytest.mark.parametrize("protocol", ["nn-capacity", "nn-independent", "nn-dependent"])
def test_loops_without_a_threshold_refuse_the_stop_before_any_work(protocol):
    with pytest.raises(SpecError) as err:
        plan(ExperimentSpec(protocol=protocol, runs=1, set={"training.stop": "threshold-converged"}))
    assert err.value.path == "training.stop"
    with pytest.raises(ValueError, match="training.stop"):
        TrainingProcess.start(config(**{"training.stop": "threshold-converged"}), rng(), seeded=False)
