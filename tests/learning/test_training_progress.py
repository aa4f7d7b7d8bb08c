"""A training run's share of work (motionlearn.learning.progress) and the experiment's work-weighted
progress (services.api.progress): the presentations done against an independent count of every training
call, the estimate to go by hand, the cell weights by hand, and the store's per-cell counts on a real
SQLite file."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np
import pytest

from motionlearn.learning import nn
from motionlearn.core.results import RunResult
from motionlearn.core.spec import ExperimentSpec, RunConfig
from motionlearn.core.paths import apply_overrides
from motionlearn.learning.training import run_training
from motionlearn.learning.progress import presentations, progress_words, training_work
from motionlearn.study.progress import cell_weights
from services.api.progress import eta, work_fraction
from services.store import migrate
from services.store.abstract_store import CellRuns, ExperimentInfo

TINY = {
    "robot.joints": 2,
    "network.hidden": [3, 3],
    "training.size": 6,
    "training.test_targets": 10,
    "network.max_iterations": 60,
    "network.learning_rate": 0.05,
}


def test_work_done_is_every_training_calls_epochs_times_its_set_and_the_share_ends_at_one():
    cfg = apply_overrides(RunConfig(), TINY)
    counted: list[float] = []  # the second count: every call's epochs (summed over joints) x its set's size

    def counting_train(state, inputs, upstream, targets, spec):
        report = nn.train(state, inputs, upstream, targets, spec)
        counted.append((counted[-1] if counted else 0.0) + float(np.sum(report.epochs)) * inputs.shape[0])
        return report

    calls: list[dict] = []
    from motionlearn.learning.training import TrainingProcess

    proc = TrainingProcess.start(cfg, np.random.default_rng(4))
    proc.train_fn = counting_train
    while not proc.done:
        proc.step()
        w = proc.work()
        calls.append({"done": w.done, "total": w.total, "calls": len(counted), "count": counted[-1]})
    outcomes = [r["outcome"] for r in proc.trained_records]
    assert "accepted" in outcomes and "queued" in outcomes  # both kinds of target, and retries
    assert any(r["source"] == "queue" for r in proc.trained_records)
    for c in calls:
        assert c["done"] == pytest.approx(c["count"], rel=1e-12)  # exact, after every target
        assert c["total"] >= c["done"]
    assert calls[-1]["done"] == calls[-1]["total"]  # nothing left: the share is 1
    assert all(a["done"] <= b["done"] for a, b in zip(calls, calls[1:]))


def test_the_run_reports_its_work_with_its_progress():
    cfg = apply_overrides(RunConfig(), TINY)
    seen: list[dict] = []
    res = run_training(cfg, np.random.default_rng(4), progress=lambda **kw: seen.append(kw))
    assert len(seen) == len(res.records["trained"])
    assert seen[-1]["work_done"] == seen[-1]["work_total"] > 0
    assert sum(presentations(r)[0] for r in res.records["trained"]) == seen[-1]["work_done"]


def _record(source, epochs, ts_size, retrain=None):
    r = {"source": source, "epochs": epochs, "ts_size": ts_size}
    if retrain is not None:
        r["retrain_epochs"] = retrain
    return r


def test_the_estimate_to_go_by_hand():
    # 2 joints, I_NN 100. New targets: accepted on 1 sample (10+10 epochs), failed on 2 samples (100+40, then
    # retrained on 1: 5+5), accepted on 2 samples (20+20).
    records = [_record("new", [10, 10], 1), _record("new", [100, 40], 1, [5, 5]), _record("new", [20, 20], 2)]
    assert presentations(records[1]) == (140 * 2 + 10 * 1, 2.0)
    done = 20 * 1 + 290 + 40 * 2
    # rate_new = 390 presentations / (1 + 2 + 2) samples = 78; a = 2/3; no retry yet: a retry costs what the
    # failed new target cost per sample, 290 / 2 = 145. The pool (queue 1 + (1/3) * 2) is not empty, so the
    # queue fills its limit: the 1 queued + 3 queueings left = 4 retries, each on ts_end + 1 = 2 + 4/3 + 1.
    # k = 2 new targets left at ts = 2: the first meets 2 + 1 samples, the second 2 + 2/3 + 1.
    w = training_work(records, ts=2, new_left=2, queue=1, queue_left=3, joints=2, max_iterations=100)
    to_go = 78 * (3 + (2 + 2 / 3 + 1)) + 145 * 4 * (2 + 4 / 3 + 1)
    assert w.done == done and w.total == pytest.approx(done + to_go)
    # an empty queue and a pool of (1/3) * 1 expected failures: a third of the limit's 3 queueings
    w = training_work(records, ts=2, new_left=1, queue=0, queue_left=3, joints=2, max_iterations=100)
    assert w.total == pytest.approx(done + 78 * 3 + 145 * 3 * (1 / 3) * (2 + 2 / 3 + 1))
    # no failure yet (a = 1): no retry expected
    accepted = [records[0], records[2]]
    w = training_work(accepted, ts=2, new_left=2, queue=0, queue_left=3, joints=2, max_iterations=100)
    assert w.total == pytest.approx(w.done + 100 / 3 * (2 * 2 + 1 + 2))
    # before any target: the worst case per sample (a call and its retraining at I_NN epochs per joint)
    first = training_work([], ts=0, new_left=1, queue=0, queue_left=2, joints=2, max_iterations=100)
    assert first.done == 0 and first.total == 400.0 * 1 and first.fraction == 0.0
    # a retry seen: its own rate and failure share; every retry failed, so the whole limit is expected
    retried = records + [_record("queue", [100, 100], 2, [100, 100])]
    w = training_work(retried, ts=2, new_left=0, queue=1, queue_left=2, joints=2, max_iterations=100)
    assert w.total == pytest.approx(w.done + (200 * 3 + 200 * 2) / 3 * 3 * (2 + 1))
    assert training_work(retried, ts=2, new_left=0, queue=0, queue_left=2, joints=2, max_iterations=100).fraction == 1


def test_progress_words():
    assert (
        progress_words({"queue": 3, "ts": 40, "work_done": 25.0, "work_total": 100.0})
        == "training set 40, retraining queue 3, work 25%"
    )
    assert progress_words({"work_done": 5, "work_total": 0, "lane_use": 0.5}) == "lane use 0.5"


def test_cell_weights_by_hand():
    worst = {0: 100.0, 1: 400.0, 2: 900.0}
    cells = [CellRuns(0, 10, 10, 0.0, 20.0), CellRuns(1, 10, 4, 2.0, 100.0), CellRuns(2, 10, 0, 0.0, None)]
    # measured: 20 s and 100 s; ratios 0.2 and 0.25, median 0.225; cell 2 has none: 900 * 0.225
    assert cell_weights(cells, worst) == pytest.approx({0: 20.0, 1: 100.0, 2: 202.5})
    # nothing measured: the worst cases as they are
    fresh = [CellRuns(0, 4, 0, 0.5, None), CellRuns(1, 4, 0, 0.0, None)]
    assert cell_weights(fresh, worst) == {0: 100.0, 1: 400.0}
    # no estimate for a cell that has no measurement: every cell alike
    assert cell_weights(fresh, {0: 100.0}) == {0: 1.0, 1: 1.0}
    # a cell whose running runs project 60 s: that, and it scales the others' worst cases (60 / 400)
    projecting = [CellRuns(0, 4, 0, 0.0, None), CellRuns(1, 4, 0, 1.5, None, 60.0)]
    assert cell_weights(projecting, worst) == pytest.approx({0: 15.0, 1: 60.0})
    # a measured mean wins over a projection
    assert cell_weights([CellRuns(0, 4, 2, 0.5, 20.0, 90.0)], worst) == {0: 20.0}


def test_work_fraction_weighs_cells_and_the_eta_follows(tmp_path):
    from services.store.sqlalchemy_store import SqlAlchemyStore

    url = f"sqlite:///{tmp_path / 'db.sqlite'}"
    migrate.upgrade(url)
    store = SqlAlchemyStore(url)
    try:
        spec = ExperimentSpec.model_validate(
            {
                "protocol": "haea-robots",
                "runs": 2,
                "seed": 0,
                "sweep": {"robot.joints": [2, 3]},
                "set": {"targets.count": 2},
            }
        )
        info, _ = store.create_experiment(spec, 2, max_attempts=1)
        claims = [store.claim_run("w", 30) for _ in range(4)]
        by_cell = {}
        for claim in claims:
            by_cell.setdefault(claim.cell_index, []).append(claim)
        store.heartbeat(by_cell[1][0], 30, {"work_done": 40.0, "work_total": 100.0, "done": 9, "total": 10})
        got = store.get_experiment(info.id)
        assert [(c.cell, c.runs, c.done, c.mean_seconds, c.projected_seconds) for c in got.cells] == [
            (0, 2, 0, None, None),
            (1, 2, 0, None, None),
        ]  # 40 % done: too early to project its duration
        assert got.cells[1].running_fraction == pytest.approx(0.4)  # the work, not the 9 of 10 targets
        # nothing finished or projected: the cells weigh their worst cases
        from motionlearn.study.estimate import estimate

        worst = {c.cell: c.seconds for c in estimate(spec).cells}
        expected = worst[1] * 0.4 / (2 * worst[0] + 2 * worst[1])
        assert work_fraction(got) == pytest.approx(expected)
        t0 = got.started_at
        later = ExperimentInfo(**{**got.__dict__, "updated_at": t0 + timedelta(seconds=100)})
        assert eta(later, work_fraction(later)) == t0 + timedelta(seconds=100 / expected)
        # 60 % done: the run's duration is projected, elapsed (to the experiment's updated_at) / 0.6
        store.heartbeat(by_cell[1][0], 30, {"work_done": 72.0, "work_total": 120.0, "done": 9, "total": 10})
        got = store.get_experiment(info.id)
        started = store.get_run(by_cell[1][0].run_id).started_at
        projected = (got.updated_at - started).total_seconds() / 0.6
        assert got.cells[1].projected_seconds == pytest.approx(projected)
        # both runs of cell 0 succeed in 3 s and 5 s, one of cell 1 fails: cell 0 weighs its mean, 4 s; cell 1
        # its running run's projection
        store.complete_run(by_cell[0][0], RunResult(metrics={"x": 1.0}), 3.0)
        store.complete_run(by_cell[0][1], RunResult(metrics={"x": 1.0}), 5.0)
        store.fail_run(by_cell[1][1], "boom")  # max_attempts 1: failed for good
        got = store.get_experiment(info.id)
        assert [(c.cell, c.runs, c.done, c.mean_seconds) for c in got.cells] == [(0, 2, 2, 4.0), (1, 2, 1, None)]
        w1 = got.cells[1].projected_seconds
        assert w1 == pytest.approx((got.updated_at - started).total_seconds() / 0.6)
        assert work_fraction(got) == pytest.approx((4.0 * 2 + w1 * 1.6) / (4.0 * 2 + w1 * 2))
    finally:
        store.close()


def test_an_info_without_cells_counts_runs_alike():
    t0 = datetime(2026, 12, 1, tzinfo=timezone.utc)
    info = ExperimentInfo(
        id="0123456789ab",
        spec=ExperimentSpec.model_construct(protocol="haea-robots", runs=4),
        status="running",
        created_at=t0,
        updated_at=t0,
        finished_at=None,
        runs_total=4,
        runs_done=1,
        runs_succeeded=1,
        runs_failed=0,
        runs_running=1,
        progress={},
        version=1,
        running_fraction=0.5,
    )
    assert work_fraction(info) == pytest.approx(1.5 / 4)


def test_the_study_bar_reads_the_apis_work_and_says_the_runs_share():
    from services.studies.driver import _fraction_running, _running_text

    body = {
        "status": "running",
        "progress": {
            "runs_done": 2,
            "runs_total": 10,
            "runs_running": 4,
            "work_fraction": 0.35,
            "running": {"done": 300, "total": 320, "queue": 20, "ts": 200, "work_done": 1.0e6, "work_total": 4.0e6},
        },
    }
    assert _fraction_running(body) == pytest.approx(3.5)  # the API's figure, not 2 + 4 * 300 / 320
    assert _running_text(body) == "2/10 runs, 4 running (in-run 300/320 targets, work 25%)"
    old_server = {
        "status": "running",
        "progress": {"runs_done": 2, "runs_total": 10, "runs_running": 4, "running": {"done": 160, "total": 320}},
    }
    assert _fraction_running(old_server) == pytest.approx(2 + 4 * 0.5)
    assert _running_text(old_server) == "2/10 runs, 4 running (in-run 160/320 targets)"


def test_experiment_progress_weighs_cells_counts_ended_runs_and_paces_from_the_first_run_start():
    """A local run's share and time to go (motionlearn run's progress line), against numbers worked by hand:
    cell 0 (weight 1, 2 runs) and cell 1 (weight 3, 2 runs), total 8."""
    from motionlearn.study.progress import ExperimentProgress, run_fraction, seconds_to_go

    assert run_fraction({"work_done": 3, "work_total": 12, "done": 1, "total": 2}) == 0.25  # work before targets
    assert run_fraction({"targets_done": 1, "targets_total": 4}) == 0.25 and run_fraction({}) == 0.0
    assert seconds_to_go(10.0, 0.25) == 30.0 and seconds_to_go(10.0, 0.0) is None and seconds_to_go(5.0, 1.0) == 0.0
    tracker = ExperimentProgress({0: 2, 1: 2}, {0: 1.0, 1: 3.0}, started=1000.0)
    assert tracker.words(1010.0) == "0/4 runs, 0% of the work"  # no time to go before any work is done
    tracker.update(1, 0, {"done": 1, "total": 2, "run_started": 1004.0})  # the pool started it 4 s late
    assert tracker.fraction == 1.5 / 8 and tracker.runs_done == 0
    assert tracker.words(1010.0) == "0/4 runs, 19% of the work, about 26 s to go"  # 6 s for 3/16: 26 s more
    tracker.update(1, 0, {"done": 2, "total": 2})  # all its targets: still running (its search, its end)
    tracker.update(1, 0, {"finished": True})
    tracker.update(0, 1, {"finished": True})
    assert tracker.runs_done == 2 and tracker.fraction == 4 / 8
    tracker.update(1, 0, {"done": 0, "total": 2})  # a late report of an ended run changes nothing
    assert tracker.fraction == 4 / 8 and tracker.words(1016.0).endswith("about 12 s to go")
