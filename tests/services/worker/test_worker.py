"""The queue worker on a real local Ray cluster (2 CPUs, started once) with a real SQLite store.

Test protocols come from tests/worker_protocols.py, which the Ray workers import
through the plugin hook MOTIONLEARN_EXTRA_PROTOCOLS.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import services.worker  # noqa: E402,F401  (arranges Ray's environment: before Ray is imported)

ray = pytest.importorskip("ray")

import tests.worker_protocols as wp  # noqa: E402  (registers the _test-* protocols here)
from motionlearn.study.experiment import execute_run, plan  # noqa: E402
from motionlearn.core.spec import ExperimentSpec  # noqa: E402
from services.settings import Settings  # noqa: E402
from services.store.abstract_store import CANCELLED, FAILED, QUEUED, RUNNING, SUCCEEDED  # noqa: E402
from services.worker import ray_runner  # noqa: E402
from services.worker.queue_worker import QueueWorker  # noqa: E402

EXTRA = "tests.worker_protocols"


@pytest.fixture(scope="module")
def touch_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("touch")


@pytest.fixture(scope="module")
def ray_cluster(touch_dir):
    """One local Ray for the module; env vars set before it starts are inherited by its workers."""
    saved = {k: os.environ.get(k) for k in (ray_runner.EXTRA_PROTOCOLS_ENV, wp.TOUCH_DIR_ENV)}
    os.environ[ray_runner.EXTRA_PROTOCOLS_ENV] = EXTRA
    os.environ[wp.TOUCH_DIR_ENV] = str(touch_dir)
    # the training in this process' session: at the lowest autogroup priority (the default) a loaded shared
    # machine starves it past these tests' timeouts; the session mechanism has its own cluster (test below)
    started = ray_runner.connect(Settings(ray_num_cpus=2, ray_address=None, worker_session=False))
    assert ray_runner.cluster_cpus() >= 1
    yield
    if started:
        ray.shutdown()
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def make_settings(tmp_path, **overrides) -> Settings:
    values = dict(
        data_dir=tmp_path,
        lease_seconds=10.0,
        heartbeat_seconds=0.2,
        max_attempts=3,
        retry_backoff_seconds=0.05,
        poll_seconds=0.05,
    )
    values.update(overrides)
    return Settings(**values)


@pytest.fixture(scope="module")
def settings(tmp_path_factory):
    return make_settings(tmp_path_factory.mktemp("db"))


def _migrated_store(settings):
    """A store on a freshly migrated SQLite file, closed after the module."""
    from services.store.migrate import upgrade
    from services.store.sqlalchemy_store import SqlAlchemyStore

    upgrade(settings.db_url)
    store = SqlAlchemyStore(settings.db_url)
    yield store
    store.close()


@pytest.fixture(scope="module")
def store(settings):
    yield from _migrated_store(settings)


@pytest.fixture(scope="module")
def worker(ray_cluster, store, settings):
    """One worker for the module (its progress board actor starts once); every test leaves it idle."""
    worker = QueueWorker(store, settings)
    yield worker
    assert worker.in_flight == 0


def submit(store, settings, **spec_fields):
    spec = ExperimentSpec(**spec_fields)
    info, created = store.create_experiment(spec, len(plan(spec)), max_attempts=settings.max_attempts)
    assert created
    return spec, info


def wait_until(predicate, timeout, interval=0.05, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _settled(touched: list[Path]) -> dict[str, str] | None:
    """The touch files' contents if none changed in 0.6 s (a live ``_test-sleep`` task rewrites its own
    every ``sim.dt``), else None."""

    def snapshot():
        return {p.name: p.read_text() for p in touched}

    before = snapshot()
    time.sleep(0.6)
    return before if snapshot() == before else None


def canonical(data) -> str:
    return json.dumps(data, sort_keys=True, allow_nan=True)


# ------------------------------------------------------------------ tests


def test_task_imports_the_project_and_plugins(ray_cluster):
    @ray.remote(num_cpus=1)
    def probe():
        import motionlearn
        from motionlearn.study.protocols.registry import PROTOCOLS

        return motionlearn.__file__, "_test-sleep" in PROTOCOLS

    path, registered = ray.get(probe.remote())
    assert Path(path).resolve().is_relative_to(ROOT)
    assert registered


def test_training_processes_run_below_the_api_priority(ray_cluster):
    """The local cluster's worker processes run Settings().worker_nice (15) nicer than this process (clamped at
    19, Linux's lowest priority): training yields the cores to the API (docs/benchmarks.md, bench.poll)."""

    @ray.remote(num_cpus=1)
    def nice_value():
        return os.nice(0)

    values = set(ray.get([nice_value.remote() for _ in range(4)]))
    assert values == {min(19, os.nice(0) + Settings().worker_nice)}, (values, os.nice(0))
    assert Settings().worker_nice == 15


SESSION_PROBE = """
import json, os
import services.worker
import ray
from services.settings import Settings
from services.worker import ray_runner, session
ray_runner.connect(Settings(ray_num_cpus=1, ray_address=None))   # the defaults: worker_session true
probe = ray.remote(num_cpus=1)(lambda: (os.getpid(), session.where()))
print(json.dumps({"driver": session.where(), "tasks": ray.get([probe.remote() for _ in range(2)])}))
ray.shutdown()
"""


def test_training_processes_are_a_session_of_their_own_at_the_lowest_autogroup_priority(tmp_path):
    """Under autogroup scheduling a nice value orders processes of one session only: with the default settings
    each local worker process is a session (an autogroup) of its own, at autogroup nice 19
    (services/worker/session.py), read from /proc. A local Ray of its own, in a child process (the module's
    cluster runs with worker_session=False)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MOTIONLEARN_") and k != "RAY_ADDRESS"}
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run(
        [sys.executable, "-c", SESSION_PROBE], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-2000:]
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    (driver_session, driver_autogroup) = seen["driver"]
    for pid, (sid, autogroup) in seen["tasks"]:
        assert sid == pid != driver_session  # a session leader: setsid() in the setup hook
        if driver_autogroup is not None:  # a kernel with autogroups: the session's own, at the lowest priority
            assert autogroup != driver_autogroup and autogroup.endswith(" nice 19"), (autogroup, driver_autogroup)
    assert Settings().worker_session


@pytest.mark.parametrize(
    "fields",
    [
        dict(protocol="_test-compute", runs=3, seed=11),
        dict(protocol="step-response", runs=1, seed=0),
        dict(protocol="haea-convergence", runs=3, seed=4, set={"haea.generations": 5}),
    ],
    ids=lambda f: f["protocol"],
)
def test_experiment_succeeds_with_results_equal_to_direct_execution(worker, settings, store, fields):
    from motionlearn.study.protocols.registry import PROTOCOLS

    if fields["protocol"] not in PROTOCOLS:
        pytest.skip(f"protocol {fields['protocol']} not written yet")
    spec, info = submit(store, settings, **fields)
    assert worker.run_until_idle(timeout=30)

    cells = len(plan(spec))
    expected = [(c, r) for c in range(cells) for r in range(spec.runs)]
    exp = store.get_experiment(info.id)
    assert exp.status == SUCCEEDED
    assert (exp.runs_total, exp.runs_succeeded, exp.runs_failed) == (len(expected), len(expected), 0)
    runs = store.list_runs(info.id)
    assert sorted((r.cell_index, r.run_index) for r in runs) == expected
    for run in runs:
        assert run.status == SUCCEEDED and run.attempt == 1, run
        stored = store.get_result(run.id)
        assert stored is not None and stored.run.id == run.id
        direct = execute_run(spec, run.cell_index, run.run_index)
        assert canonical(stored.result.to_json()) == canonical(direct.to_json())
        assert sorted(stored.artifact_digests) == sorted(direct.artifacts)
        for name, data in direct.artifacts.items():
            assert store.get_artifact(run.id, name)[0] == data
    assert sorted(store.experiment_results(info.id)) == expected


def test_poison_run_is_retried_then_fails_without_blocking_the_queue(worker, settings, store):
    spec, info = submit(store, settings, protocol="_test-poison", runs=5, seed=3)
    failed_before = worker.failed_attempts
    assert worker.run_until_idle(timeout=30)

    runs = {r.run_index: r for r in store.list_runs(info.id)}
    poison = runs.pop(0)
    assert poison.status == FAILED
    assert poison.attempt == settings.max_attempts
    assert "RuntimeError: poison run cell=0 run=0" in poison.error
    assert "Traceback" in poison.error and "_poison_inner" in poison.error  # the traceback's tail
    for run in runs.values():
        assert run.status == SUCCEEDED and run.attempt == 1
        assert store.get_result(run.id) is not None
    assert store.get_result(poison.id) is None
    assert worker.failed_attempts - failed_before == settings.max_attempts
    exp = store.get_experiment(info.id)
    assert exp.runs_succeeded == 4 and exp.runs_failed == 1 and exp.runs_done == 5


def test_progress_of_a_running_task_reaches_the_store(worker, settings, store):
    spec, info = submit(store, settings, protocol="_test-sleep", runs=1, seed=5, set={"sim.t": 3.0, "sim.dt": 0.05})
    thread, stop = worker.start_in_thread()
    try:
        run_id = wait_until(
            lambda: next((r.id for r in store.list_runs(info.id) if r.status == "running"), None),
            10,
            what="the run to start",
        )
        seen = wait_until(lambda: store.get_run(run_id).progress or None, 10, what="progress")
        assert seen["total"] == 60 and 0 < seen["done"] < 30 and seen["phase"] == "sleeping"
        later = wait_until(
            lambda: (p := store.get_run(run_id).progress)["done"] > seen["done"] and p, 5, what="more progress"
        )
        assert later["done"] > seen["done"]
        assert store.get_experiment(info.id).progress  # summed over running runs
        wait_until(lambda: store.get_experiment(info.id).status == SUCCEEDED, 15, what="success")
    finally:
        stop.set()
        thread.join(10)
    assert not thread.is_alive()


def test_cancel_stops_running_tasks(worker, settings, store, touch_dir):
    spec, info = submit(store, settings, protocol="_test-sleep", runs=3, seed=77, set={"sim.t": 30.0, "sim.dt": 0.1})
    thread, stop = worker.start_in_thread()
    try:
        wait_until(
            lambda: sum(bool(r.progress) for r in store.list_runs(info.id)) == 2,
            15,
            what="two runs in flight with progress",
        )
        assert worker.in_flight == 2  # 2 CPUs: the third run waits in the queue
        t0 = time.monotonic()
        store.cancel_experiment(info.id)
        wait_until(lambda: worker.in_flight == 0, 5, what="the worker to drop the cancelled tasks")
        wait_until(lambda: store.get_experiment(info.id).status == CANCELLED, 5, what="cancelled")
        assert time.monotonic() - t0 < 5
        touched = sorted(touch_dir.glob("77-*"))
        assert len(touched) == 2

        steps = wait_until(lambda: _settled(touched), 5, interval=0, what="the killed tasks' files to stop changing")
        assert all(int(v or 0) < 300 for v in steps.values()), steps  # none ran to its end
        assert time.monotonic() - t0 < 8
        runs = store.list_runs(info.id)
        assert all(r.status == CANCELLED for r in runs), [r.status for r in runs]
        assert all(store.get_result(r.id) is None for r in runs)
        time.sleep(0.3)
        assert worker.in_flight == 0  # nothing more was claimed
    finally:
        stop.set()
        thread.join(10)
    assert not thread.is_alive()


def test_graceful_stop_hands_the_run_back_and_the_next_attempt_resumes(worker, settings, store):
    spec, info = submit(store, settings, protocol="_test-sleep", runs=1, seed=9, set={"sim.t": 3.0, "sim.dt": 0.05})
    thread, stop = worker.start_in_thread()
    try:
        run_id = wait_until(
            lambda: next((r.id for r in store.list_runs(info.id) if r.progress and r.progress["done"] >= 10), None),
            15,
            what="progress past step 10",
        )
    finally:
        stop.set()
        thread.join(10)
    assert not thread.is_alive() and worker.in_flight == 0
    run = store.get_run(run_id)
    assert run.status == QUEUED  # back in the queue at once, not after the lease expires

    assert worker.run_until_idle(timeout=30)  # the same worker, restarted, claims the next attempt
    run = store.get_run(run_id)
    assert run.status == SUCCEEDED
    metrics = store.get_result(run_id).result.metrics
    assert metrics["resumed_from"] >= 10  # the stored checkpoint was handed to the next attempt
    assert metrics["resumed_from"] + metrics["steps"] == 60


# ------------------------------------------------------------------ batches: several runs of a cell in one task

SMALL_NN = {
    "robot.joints": 2,
    "training.size": 4,
    "network.max_iterations": 400,
    "training.test_targets": 5,
    "network.hidden": [4, 4],
}


@pytest.fixture(scope="module")
def batch_settings(tmp_path_factory):
    return make_settings(tmp_path_factory.mktemp("batchdb"), lease_seconds=2.0, batch_runs=0)


@pytest.fixture(scope="module")
def batch_store(batch_settings):
    yield from _migrated_store(batch_settings)


@pytest.mark.parametrize("batch_runs", [0, 3])
def test_batched_tasks_store_what_each_run_gives_alone(ray_cluster, batch_settings, batch_store, batch_runs):
    settings = batch_settings.model_copy(update={"batch_runs": batch_runs})
    worker = QueueWorker(batch_store, settings)
    nn_spec, nn_info = submit(batch_store, settings, protocol="nn-seeded", runs=3, seed=21, set=SMALL_NN)
    poison_spec, poison_info = submit(batch_store, settings, protocol="_test-poison", runs=5, seed=22)
    assert worker.run_until_idle(timeout=600)  # the first batch tasks compile the engine's kernels
    assert worker.in_flight == 0
    # 10 run attempts (3 nn, 5 poison, 2 retries of poison run 0). Tasks: 0 gives a claim ceil(n / 2 CPUs)
    # of the n unfinished compatible runs (held and queued): nn [0 1] [2]; poison [0 1 2] [3 4], or [0 1 2]
    # [3] [4] when the instant first poison task has ended before the next claim (n = 2 left for 2 CPUs);
    # 3 gives 3 each (nn [0 1 2], poison [0 1 2] [3 4]); a retry goes alone, or with batch-mates still
    # queued when it is back. Unbatched, it would be 10 tasks.
    assert worker.tasks_submitted <= {0: 2 + 3 + 2, 3: 1 + 2 + 2}[batch_runs]
    for spec, info in ((nn_spec, nn_info), (poison_spec, poison_info)):
        for run in batch_store.list_runs(info.id):
            if spec.protocol == "_test-poison" and run.run_index == 0:  # fails alone, the others succeed
                assert run.status == FAILED and run.attempt == settings.max_attempts
                assert "RuntimeError: poison run cell=0 run=0" in run.error
                continue
            assert run.status == SUCCEEDED and run.attempt == 1, run
            direct = execute_run(spec, run.cell_index, run.run_index)
            assert canonical(batch_store.get_result(run.id).result.to_json()) == canonical(direct.to_json())
            for name, data in direct.artifacts.items():
                assert batch_store.get_artifact(run.id, name)[0] == data  # the weights, byte for byte
    assert batch_store.get_experiment(nn_info.id).status == SUCCEEDED


def _sql(settings, query, *params):
    import sqlite3

    conn = sqlite3.connect(settings.db_url.removeprefix("sqlite:///"), timeout=30)
    try:
        with conn:
            return conn.execute(query, params).fetchall()
    finally:
        conn.close()


def test_a_run_that_loses_its_lease_leaves_its_batch_mates_running(ray_cluster, batch_settings, batch_store):
    worker = QueueWorker(batch_store, batch_settings.model_copy(update={"batch_runs": 2}))
    spec, info = submit(
        batch_store, batch_settings, protocol="_test-sleep", runs=2, seed=31, set={"sim.t": 3.0, "sim.dt": 0.05}
    )
    thread, stop = worker.start_in_thread()
    try:
        runs = wait_until(
            lambda: (
                (rs := batch_store.list_runs(info.id))
                and all((r.progress or {}).get("done", 0) >= 5 for r in rs)
                and rs
            ),
            90,
            what="both runs of the batch going",
        )
        assert worker.tasks_submitted == 1 and worker.in_flight == 2
        lost, mate = runs[1], runs[0]
        _sql(batch_settings, "UPDATE runs SET owner = 'someone-else' WHERE id = ?", lost.id)  # its lease is gone
        wait_until(lambda: worker.in_flight == 1, 10, what="the worker to let the lost run go")
        done = wait_until(
            lambda: (r := batch_store.get_run(mate.id)).status == SUCCEEDED and r,
            30,
            what="the batch-mate to finish in the same task",
        )
        assert done.attempt == 1 and batch_store.get_result(mate.id).result.metrics == {
            "resumed_from": 0.0,
            "steps": 60.0,
        }
        # nothing more is written for the lost attempt; its lease (2 s) runs out and the worker takes the
        # run again (attempt 2), resuming from the checkpoint attempt 1 had stored
        again = wait_until(
            lambda: (r := batch_store.get_run(lost.id)).status == SUCCEEDED and r,
            60,
            what="the lost run to be requeued and finished",
        )
    finally:
        stop.set()
        thread.join(10)
    assert not thread.is_alive()
    assert again.attempt == 2 and again.owner == worker.owner
    metrics = batch_store.get_result(lost.id).result.metrics
    assert metrics["resumed_from"] >= 5 and metrics["resumed_from"] + metrics["steps"] == 60
    assert _sql(batch_settings, "SELECT count(*) FROM run_results WHERE run_id IN (?, ?)", lost.id, mate.id) == [(2,)]


def test_cancel_and_graceful_stop_end_a_batch_task(ray_cluster, batch_settings, batch_store, touch_dir):
    worker = QueueWorker(batch_store, batch_settings)  # batch_runs 0: 3 runs / 2 CPUs -> tasks of 2 and 1
    spec, info = submit(
        batch_store, batch_settings, protocol="_test-sleep", runs=3, seed=78, set={"sim.t": 30.0, "sim.dt": 0.1}
    )
    thread, stop = worker.start_in_thread()
    try:
        wait_until(
            lambda: sum(bool(r.progress) for r in batch_store.list_runs(info.id)) == 3,
            90,
            what="three runs in flight in two tasks",
        )
        assert worker.tasks_submitted == 2 and worker.in_flight == 3
        batch_store.cancel_experiment(info.id)
        wait_until(lambda: worker.in_flight == 0, 10, what="the worker to drop the cancelled runs")
        touched = sorted(touch_dir.glob("78-*"))
        assert len(touched) == 3
        steps = wait_until(lambda: _settled(touched), 5, interval=0, what="the cancelled tasks to stop")
        assert all(int(v or 0) < 300 for v in steps.values()), steps
        assert all(r.status == CANCELLED for r in batch_store.list_runs(info.id))

        spec, info = submit(
            batch_store, batch_settings, protocol="_test-sleep", runs=2, seed=79, set={"sim.t": 3.0, "sim.dt": 0.05}
        )
        wait_until(
            lambda: all((r.progress or {}).get("done", 0) >= 10 for r in batch_store.list_runs(info.id)),
            60,
            what="a batch of two past step 10",
        )
    finally:
        stop.set()
        thread.join(10)
    assert not thread.is_alive() and worker.in_flight == 0
    assert all(r.status == QUEUED for r in batch_store.list_runs(info.id))  # both handed back at once
    assert worker.run_until_idle(timeout=90)
    for run in batch_store.list_runs(info.id):
        metrics = batch_store.get_result(run.id).result.metrics
        assert run.attempt == 2 and metrics["resumed_from"] >= 10, (run, metrics)  # each from its own checkpoint
        assert metrics["resumed_from"] + metrics["steps"] == 60


# ------------------------------------------------------------------ batches across cells, protocols and experiments


def test_one_batch_task_trains_runs_of_several_protocols_and_cells_each_as_alone(
    ray_cluster, batch_settings, batch_store
):
    worker = QueueWorker(batch_store, batch_settings.model_copy(update={"batch_runs": 8}))
    submitted = [
        submit(batch_store, batch_settings, protocol="nn-seeded", runs=2, seed=41, set=SMALL_NN),
        submit(
            batch_store,
            batch_settings,
            protocol="nn-independent",
            runs=2,
            seed=42,
            set=SMALL_NN,
            sweep={"training.size": [4, 5]},
        ),  # another protocol, two cells, inputs of another width
        submit(
            batch_store,
            batch_settings,
            protocol="nn-seeded",
            runs=1,
            seed=43,
            set={**SMALL_NN, "network.hidden": [3, 3]},
        ),  # another network: never in the others' task
    ]
    assert worker.run_until_idle(timeout=600)
    # 7 runs, at most 8 a task: the 6 runs of one rule (3 cells, 2 protocols) in one task, the [3, 3] in another
    assert worker.tasks_submitted == 2
    runs = {info.id: batch_store.list_runs(info.id) for _, info in submitted}
    claimed = [{r.started_at for r in runs[info.id]} for _, info in submitted]
    assert len(claimed[0] | claimed[1]) == 1 and claimed[2].isdisjoint(claimed[0])  # one claim each
    for spec, info in submitted:
        assert batch_store.get_experiment(info.id).status == SUCCEEDED
        for run in runs[info.id]:
            assert run.status == SUCCEEDED and run.attempt == 1, run
            direct = execute_run(spec, run.cell_index, run.run_index)
            assert canonical(batch_store.get_result(run.id).result.to_json()) == canonical(direct.to_json())
            for name, data in direct.artifacts.items():
                assert batch_store.get_artifact(run.id, name)[0] == data  # the weights, byte for byte


def test_a_spec_the_worker_cannot_plan_is_claimed_alone_and_holds_up_no_claim(tmp_path):
    from services.store.migrate import upgrade
    from services.store.sqlalchemy_store import SqlAlchemyStore

    settings = make_settings(tmp_path, batch_runs=8)
    upgrade(settings.db_url)
    store = SqlAlchemyStore(settings.db_url)
    try:
        bad, _ = store.create_experiment(ExperimentSpec(protocol="_no-such-protocol", runs=2), 1)
        good, _ = store.create_experiment(ExperimentSpec(protocol="nn-seeded", runs=2, set=SMALL_NN), 1)
        worker = QueueWorker(store, settings)
        # its runs fail in their task (as alone); the queue behind them is claimed as usual
        assert [(c.experiment_id, c.run_index) for c in worker._claim_batch()] == [(bad.id, 0), (bad.id, 1)]
        assert [(c.experiment_id, c.run_index) for c in worker._claim_batch()] == [(good.id, 0), (good.id, 1)]
    finally:
        store.close()


def test_a_lease_expiring_mid_batch_requeues_only_the_unfinished_runs(ray_cluster, batch_settings, batch_store):
    worker = QueueWorker(batch_store, batch_settings.model_copy(update={"batch_runs": 4}))  # lease: 2 s
    _, short = submit(
        batch_store, batch_settings, protocol="_test-sleep", runs=1, seed=51, set={"sim.t": 0.5, "sim.dt": 0.05}
    )
    _, long = submit(
        batch_store, batch_settings, protocol="_test-sleep", runs=1, seed=52, set={"sim.t": 6.0, "sim.dt": 0.05}
    )
    (done,), (going,) = batch_store.list_runs(short.id), batch_store.list_runs(long.id)
    worker._start()
    # the worker's loop, stepped here: once this loop stops, the worker is as dead as a killed process
    deadline = time.monotonic() + 90
    while not (
        batch_store.get_run(done.id).status == SUCCEEDED
        and (batch_store.get_run(going.id).progress or {}).get("done", 0) >= 5
    ):
        assert time.monotonic() < deadline, "the short run to be stored while the long one trains on"
        worker._step(claiming=True, stop_event=None)
    assert worker.tasks_submitted == 1 and worker.in_flight == 1  # one task: its first run stored as it ended
    assert batch_store.get_run(going.id).status == RUNNING
    for ref in list(worker._tasks):  # the worker's process dies, and its embedded Ray with it
        ray.cancel(ref, force=True)
    time.sleep(batch_settings.lease_seconds + 0.2)
    assert batch_store.requeue_expired() == 1  # only the unfinished run goes back to the queue
    assert batch_store.get_run(done.id).status == SUCCEEDED
    assert batch_store.get_result(done.id).result.metrics == {"resumed_from": 0.0, "steps": 10.0}
    assert batch_store.get_run(going.id).status == QUEUED
    again = QueueWorker(batch_store, batch_settings.model_copy(update={"batch_runs": 4}))
    assert again.run_until_idle(timeout=90)
    run = batch_store.get_run(going.id)
    metrics = batch_store.get_result(going.id).result.metrics
    assert run.status == SUCCEEDED and run.attempt == 2 and run.owner == again.owner
    assert metrics["resumed_from"] >= 5 and metrics["resumed_from"] + metrics["steps"] == 120  # from its checkpoint
    assert _sql(batch_settings, "SELECT count(*) FROM run_results WHERE run_id IN (?, ?)", done.id, going.id) == [(2,)]


def test_actor_pool_problem_gives_the_same_haea_search(ray_cluster):
    import numpy as np

    from motionlearn.search.fitness import ReachProblem
    from motionlearn.search.haea import run_haea
    from motionlearn.core.spec import RunConfig
    from motionlearn.core.paths import apply_overrides
    from services.worker.actor_pool import ActorPoolProblem

    cfg = apply_overrides(RunConfig(), {"haea.evaluation": "simulate", "haea.generations": 6, "haea.f_min": None})
    local = ReachProblem(cfg, [100.0, 60.0])
    with ActorPoolProblem(ReachProblem(cfg, [100.0, 60.0]), num_actors=2, num_cpus_per_actor=0) as pool:
        genomes = np.random.default_rng(0).integers(0, 2, size=(13, local.genome_length), dtype=np.uint8)
        assert np.array_equal(pool.evaluate(genomes), local.evaluate(genomes))
        a = run_haea(pool, cfg.haea, np.random.default_rng(5))
        b = run_haea(local, cfg.haea, np.random.default_rng(5))
        assert pool.evaluations == b.evaluations + 13
        assert "d_T" in pool.details(a.best_genome[None, :])  # other attributes: the local copy's
    assert a.best_fitness == b.best_fitness and a.generations == b.generations
    assert a.history == b.history
    assert np.array_equal(a.population, b.population) and np.array_equal(a.fitness, b.fitness)


def test_a_run_task_splits_costly_populations_over_actors_with_the_same_numbers(ray_cluster):
    """population_actors = 2: haea-robots with the simulate evaluator searches on two actors (worth it by the
    break-even rule), the table evaluator and noisy measurements stay in the run's process; every number is
    the local run's."""
    import numpy as np

    from motionlearn.study.experiment import execute_run
    from motionlearn.search.fitness import ReachProblem
    from motionlearn.core.spec import ExperimentSpec, RunConfig
    from motionlearn.core.paths import apply_overrides
    from services.worker.actor_pool import PooledProblem, population_wrapper, worth_splitting
    from services.worker.ray_runner import execute_task

    simulate = apply_overrides(RunConfig(), {"haea.evaluation": "simulate", "haea.population": 200})
    target = np.array([90.0, 40.0])
    assert worth_splitting(ReachProblem(simulate, target), simulate, 2)
    assert not worth_splitting(ReachProblem(RunConfig(), target), RunConfig(), 2)  # microseconds a generation
    small = apply_overrides(RunConfig(), {"haea.evaluation": "simulate"})  # P 12: the round trip dominates
    assert not worth_splitting(ReachProblem(small, target), small, 2)
    noisy = ReachProblem(simulate, target, measure=lambda d: d)
    assert not worth_splitting(noisy, simulate, 2) and not worth_splitting(ReachProblem(simulate, target), simulate, 1)
    wrap, close = population_wrapper(2)
    try:
        assert isinstance(wrap(ReachProblem(simulate, target), simulate), PooledProblem)
        assert isinstance(wrap(ReachProblem(RunConfig(), target), RunConfig()), ReachProblem)
    finally:
        close()

    spec = ExperimentSpec(
        protocol="haea-robots",
        runs=1,
        seed=4,
        set={"haea.evaluation": "simulate", "haea.population": 200, "targets.count": 2, "haea.generations": 5},
    )
    status, result, _ = execute_task(spec, 0, 0, None, None, ("r", 1), population_actors=2)
    assert status == "ok", result
    local = execute_run(spec, 0, 0)
    assert result.metrics == local.metrics and result.records == local.records and result.groups == local.groups
