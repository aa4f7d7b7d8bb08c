"""The queue worker on a real local Ray cluster (2 CPUs, started once) with a real SQLite store.

Test protocols come from tests/worker_protocols.py, which the Ray workers import
through the plugin hook MOTIONLEARN_EXTRA_PROTOCOLS.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

ray = pytest.importorskip("ray")

import tests.worker_protocols as wp  # noqa: E402  (registers the _test-* protocols here)
from motionlearn.protocols.base import execute_run, plan  # noqa: E402
from motionlearn.spec import ExperimentSpec  # noqa: E402
from services.settings import Settings  # noqa: E402
from services.store.abstract_store import CANCELLED, FAILED, QUEUED, SUCCEEDED  # noqa: E402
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
    started = ray_runner.connect(Settings(ray_num_cpus=2, ray_address=None))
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
        data_dir=tmp_path, lease_seconds=10.0, heartbeat_seconds=0.2, max_attempts=3,
        retry_backoff_seconds=0.05, poll_seconds=0.05,
    )
    values.update(overrides)
    return Settings(**values)


@pytest.fixture(scope="module")
def settings(tmp_path_factory):
    return make_settings(tmp_path_factory.mktemp("db"))


@pytest.fixture(scope="module")
def store(settings):
    from services.store.migrate import upgrade
    from services.store.sqlalchemy_store import SqlAlchemyStore

    upgrade(settings.db_url)
    store = SqlAlchemyStore(settings.db_url)
    yield store
    store.close()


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


def canonical(data) -> str:
    return json.dumps(data, sort_keys=True, allow_nan=True)


# ------------------------------------------------------------------ tests


def test_task_imports_the_project_and_plugins(ray_cluster):
    @ray.remote(num_cpus=1)
    def probe():
        import motionlearn
        from motionlearn.protocols import PROTOCOLS

        return motionlearn.__file__, "_test-sleep" in PROTOCOLS

    path, registered = ray.get(probe.remote())
    assert Path(path).resolve().is_relative_to(ROOT)
    assert registered


@pytest.mark.parametrize("fields", [
    dict(protocol="_test-compute", runs=3, seed=11),
    dict(protocol="step-response", runs=1, seed=0),
    dict(protocol="haea-convergence", runs=3, seed=4, set={"haea.generations": 5}),
], ids=lambda f: f["protocol"])
def test_experiment_succeeds_with_results_equal_to_direct_execution(worker, settings, store, fields):
    from motionlearn.protocols import PROTOCOLS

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
    assert "Traceback" in poison.error and "_poison_inner" in poison.error   # the traceback's tail
    for run in runs.values():
        assert run.status == SUCCEEDED and run.attempt == 1
        assert store.get_result(run.id) is not None
    assert store.get_result(poison.id) is None
    assert worker.failed_attempts - failed_before == settings.max_attempts
    exp = store.get_experiment(info.id)
    assert exp.runs_succeeded == 4 and exp.runs_failed == 1 and exp.runs_done == 5


def test_progress_of_a_running_task_reaches_the_store(worker, settings, store):
    spec, info = submit(store, settings, protocol="_test-sleep", runs=1, seed=5,
                        set={"sim.t": 3.0, "sim.dt": 0.05})
    thread, stop = worker.start_in_thread()
    try:
        run_id = wait_until(lambda: next((r.id for r in store.list_runs(info.id) if r.status == "running"), None),
                            10, what="the run to start")
        seen = wait_until(lambda: store.get_run(run_id).progress or None, 10, what="progress")
        assert seen["total"] == 60 and 0 < seen["done"] < 30 and seen["phase"] == "sleeping"
        later = wait_until(lambda: (p := store.get_run(run_id).progress)["done"] > seen["done"] and p,
                           5, what="more progress")
        assert later["done"] > seen["done"]
        assert store.get_experiment(info.id).progress   # summed over running runs
        wait_until(lambda: store.get_experiment(info.id).status == SUCCEEDED, 15, what="success")
    finally:
        stop.set()
        thread.join(10)
    assert not thread.is_alive()


def test_cancel_stops_running_tasks(worker, settings, store, touch_dir):
    spec, info = submit(store, settings, protocol="_test-sleep", runs=3, seed=77,
                        set={"sim.t": 30.0, "sim.dt": 0.1})
    thread, stop = worker.start_in_thread()
    try:
        wait_until(lambda: sum(bool(r.progress) for r in store.list_runs(info.id)) == 2, 15,
                   what="two runs in flight with progress")
        assert worker.in_flight == 2     # 2 CPUs: the third run waits in the queue
        t0 = time.monotonic()
        store.cancel_experiment(info.id)
        wait_until(lambda: worker.in_flight == 0, 5, what="the worker to drop the cancelled tasks")
        wait_until(lambda: store.get_experiment(info.id).status == CANCELLED, 5, what="cancelled")
        assert time.monotonic() - t0 < 5
        touched = sorted(touch_dir.glob("77-*"))
        assert len(touched) == 2

        def snapshot():
            return {p.name: p.read_text() for p in touched}

        def stopped_changing():   # a live task rewrites its file every 0.1 s
            before = snapshot()
            time.sleep(0.6)
            return before if snapshot() == before else None

        steps = wait_until(stopped_changing, 5, interval=0, what="the killed tasks' files to stop changing")
        assert all(int(v or 0) < 300 for v in steps.values()), steps   # none ran to its end
        assert time.monotonic() - t0 < 8
        runs = store.list_runs(info.id)
        assert all(r.status == CANCELLED for r in runs), [r.status for r in runs]
        assert all(store.get_result(r.id) is None for r in runs)
        time.sleep(0.3)
        assert worker.in_flight == 0     # nothing more was claimed
    finally:
        stop.set()
        thread.join(10)
    assert not thread.is_alive()


def test_graceful_stop_hands_the_run_back_and_the_next_attempt_resumes(worker, settings, store):
    spec, info = submit(store, settings, protocol="_test-sleep", runs=1, seed=9,
                        set={"sim.t": 3.0, "sim.dt": 0.05})
    thread, stop = worker.start_in_thread()
    try:
        run_id = wait_until(lambda: next((r.id for r in store.list_runs(info.id)
                                          if r.progress and r.progress["done"] >= 10), None),
                            15, what="progress past step 10")
    finally:
        stop.set()
        thread.join(10)
    assert not thread.is_alive() and worker.in_flight == 0
    run = store.get_run(run_id)
    assert run.status == QUEUED       # back in the queue at once, not after the lease expires

    assert worker.run_until_idle(timeout=30)   # the same worker, restarted, claims the next attempt
    run = store.get_run(run_id)
    assert run.status == SUCCEEDED
    metrics = store.get_result(run_id).result.metrics
    assert metrics["resumed_from"] >= 10          # the stored checkpoint was handed to the next attempt
    assert metrics["resumed_from"] + metrics["steps"] == 60


def test_actor_pool_problem_gives_the_same_haea_search(ray_cluster):
    import numpy as np

    from motionlearn.fitness import ReachProblem
    from motionlearn.haea import run_haea
    from motionlearn.spec import RunConfig, apply_overrides
    from services.worker.actor_pool import ActorPoolProblem

    cfg = apply_overrides(RunConfig(), {"haea.evaluation": "simulate", "haea.generations": 6, "haea.f_min": None})
    local = ReachProblem(cfg, [100.0, 60.0])
    with ActorPoolProblem(ReachProblem(cfg, [100.0, 60.0]), num_actors=2, num_cpus_per_actor=0) as pool:
        genomes = np.random.default_rng(0).integers(0, 2, size=(13, local.genome_length), dtype=np.uint8)
        assert np.array_equal(pool.evaluate(genomes), local.evaluate(genomes))
        a = run_haea(pool, cfg.haea, np.random.default_rng(5))
        b = run_haea(local, cfg.haea, np.random.default_rng(5))
        assert pool.evaluations == b.evaluations + 13
        assert "d_T" in pool.details(a.best_genome[None, :])   # other attributes: the local copy's
    assert a.best_fitness == b.best_fitness and a.generations == b.generations
    assert a.history == b.history
    assert np.array_equal(a.population, b.population) and np.array_equal(a.fitness, b.fitness)
