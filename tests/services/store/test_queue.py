"""The queue on a real SQLite file: atomic claims across threads and processes, leases, fencing, retries."""

from __future__ import annotations

import multiprocessing
import threading
import time
from collections import Counter

import pytest

from motionlearn.core.results import RunResult
from motionlearn.core.spec import ExperimentSpec
from services.store import migrate
from services.store.abstract_store import FAILED, QUEUED, RUNNING, SUCCEEDED, StaleLease
from services.store.queue_ops import PROGRESS_NOTE
from services.store.sqlalchemy_store import SqlAlchemyStore

PROTOCOL = "store-test"


@pytest.fixture
def url(tmp_path):
    # The store needs no protocol code: a spec names its protocol, plan() alone looks it up.
    db_url = f"sqlite:///{tmp_path / 'queue.sqlite'}"
    migrate.upgrade(db_url)
    return db_url


@pytest.fixture
def store(url):
    s = SqlAlchemyStore(url)
    yield s
    s.close()


def spec(runs: int, name: str | None = None) -> ExperimentSpec:
    return ExperimentSpec(protocol=PROTOCOL, runs=runs, name=name)


def by_name(spec: ExperimentSpec, cell_index: int) -> str | None:
    """A batch key for ``claim_compatible``: the experiment's name (``none``: None, batched by cell only)."""
    return None if spec.name == "none" else spec.name


def drain(
    store: SqlAlchemyStore, owner: str, start: threading.Event | None = None, batch: int | str = 1
) -> list[tuple[str, int]]:
    """Claim (``batch`` at a time; ``"mixed"``: ``claim_compatible`` of 3, any cell) and complete runs until
    the queue is empty; the (run_id, attempt) pairs."""
    if start is not None:
        start.wait()
    got = []
    while claims := (
        store.claim_compatible(owner, 30, 3, by_name) if batch == "mixed" else store.claim_runs(owner, 30, int(batch))
    ):
        if batch != "mixed":
            assert len({(c.experiment_id, c.cell_index) for c in claims}) == 1  # a batch: one cell
        for claim in claims:
            got.append((claim.run_id, claim.attempt))
            store.complete_run(claim, RunResult(metrics={"x": 1.0}), 0.0)
    return got


def _drain_in_process(url: str, owner: str, barrier, out, batch: int | str = 1) -> None:
    """A separate process with its own engine (spawned: nothing inherited from the parent's pool)."""
    store = SqlAlchemyStore(url)
    try:
        barrier.wait(timeout=60)
        out.put((owner, drain(store, owner, batch=batch)))
    finally:
        store.close()


# ---------------------------------------------------------------- claims


def test_claim_order_and_lease(store):
    first, _ = store.create_experiment(spec(runs=2), 2)
    later, _ = store.create_experiment(spec(runs=1), 1)
    claims = [store.claim_run("w", 30) for _ in range(5)]
    assert [(c.experiment_id, c.cell_index, c.run_index) for c in claims[:5] if c] == [
        (first.id, 0, 0),
        (first.id, 0, 1),
        (first.id, 1, 0),
        (first.id, 1, 1),
        (later.id, 0, 0),
    ]
    claim = claims[0]
    assert claim.owner == "w" and claim.attempt == 1 and claim.checkpoint is None and claim.spec == spec(runs=2)
    assert claim.lease_expires_at.tzinfo is not None
    run = store.get_run(claim.run_id)
    assert run.status == RUNNING and run.owner == "w" and run.lease_expires_at == claim.lease_expires_at
    assert store.claim_run("w", 30) is None


def test_claim_runs_takes_a_batch_of_one_cell(store):
    first, _ = store.create_experiment(spec(runs=3), 2)
    later, _ = store.create_experiment(spec(runs=2), 1)

    def where(claims):
        return [(c.experiment_id, c.cell_index, c.run_index) for c in claims]

    with pytest.raises(ValueError, match="limit"):
        store.claim_runs("w", 30, 0)
    a = store.claim_runs("w", 30, 9, split=2)  # ceil(3 runs / 2) = 2 a batch
    assert where(a) == [(first.id, 0, 0), (first.id, 0, 1)]
    assert a[0].lease_expires_at == a[1].lease_expires_at and a[0].spec == a[1].spec == spec(runs=3)
    assert store.get_run(a[0].run_id).started_at == store.get_run(a[1].run_id).started_at
    assert all(store.get_run(c.run_id).status == RUNNING and store.get_run(c.run_id).owner == "w" for c in a)
    assert where(store.claim_runs("w", 30, 5)) == [(first.id, 0, 2)]  # never past the cell
    # a run backing off is not a batch-mate; filters pick the experiment and cell of the first one too
    b = store.claim_runs("w", 30, 1, experiment_id=first.id, cell_index=1)
    assert where(b) == [(first.id, 1, 0)]
    assert store.fail_run(b[0], "crash", retry_delay=30.0) == QUEUED
    assert store.claim_runs("w", 30, 5, experiment_id=later.id, cell_index=1) == []
    assert where(store.claim_runs("w", 30, 5, experiment_id=first.id)) == [(first.id, 1, 1), (first.id, 1, 2)]
    with pytest.raises(ValueError, match="split"):
        store.claim_runs("w", 30, 5, split=0)
    c = store.claim_runs("w", 30, 5, split=2)  # ceil(2 runs / 2) = 1 a batch
    assert where(c) == [(later.id, 0, 0)]
    c += store.claim_runs("w", 30, 5)
    assert where(c) == [(later.id, 0, 0), (later.id, 0, 1)] and all(x.attempt == 1 for x in c)
    assert store.claim_runs("w", 30, 5) == []  # only the backing-off run is left
    assert store.get_experiment(first.id).status == RUNNING


def test_claim_compatible_takes_runs_of_any_experiment_and_cell_with_the_first_ones_key(store):
    a, _ = store.create_experiment(spec(runs=2, name="k1"), 1)
    b, _ = store.create_experiment(spec(runs=2, name="k2"), 1)
    c, _ = store.create_experiment(spec(runs=1, name="k1"), 2)
    d, _ = store.create_experiment(spec(runs=2, name="none"), 2)  # key None: batched with its own cell only

    def where(claims):
        return [(c.experiment_id, c.cell_index, c.run_index) for c in claims]

    with pytest.raises(ValueError, match="limit"):
        store.claim_compatible("w", 30, 0, by_name)
    with pytest.raises(ValueError, match="split"):
        store.claim_compatible("w", 30, 5, by_name, split=0)
    first = store.claim_compatible("w", 30, 9, by_name)  # the oldest, then its key's runs in queue order
    assert where(first) == [(a.id, 0, 0), (a.id, 0, 1), (c.id, 0, 0), (c.id, 1, 0)]
    assert {x.spec.name for x in first} == {"k1"} and all(x.attempt == 1 and x.owner == "w" for x in first)
    assert [store.get_experiment(e.id).status for e in (a, b, c, d)] == [RUNNING, QUEUED, RUNNING, QUEUED]
    # each run keeps its own lease: one completes, one fails and backs off, one loses its lease
    store.complete_run(first[0], RunResult(metrics={"x": 1.0}), 0.0)
    assert store.fail_run(first[1], "crash", retry_delay=30.0) == QUEUED
    assert store.heartbeat(first[2], 30) and not store.heartbeat(first[1], 30)
    with pytest.raises(StaleLease):
        store.complete_run(first[1], RunResult(metrics={"x": 1.0}), 0.0)
    assert where(store.claim_compatible("w", 30, 9, by_name)) == [(b.id, 0, 0), (b.id, 0, 1)]  # never another key
    assert where(store.claim_compatible("w", 30, 9, by_name, split=2)) == [(d.id, 0, 0)]  # ceil(2 of cell 0 / 2)
    assert where(store.claim_compatible("w", 30, 9, by_name)) == [(d.id, 0, 1)]  # never past a None-key cell
    assert where(store.claim_compatible("w", 30, 9, by_name)) == [(d.id, 1, 0), (d.id, 1, 1)]
    assert store.claim_compatible("w", 30, 9, by_name) == []  # only the backing-off run is left
    assert store.get_run(first[0].run_id).status == SUCCEEDED and store.get_run(first[1].run_id).status == QUEUED
    # split counts the unfinished compatible runs, the held ones too: two CPUs get 3 and 2 of 5
    e, _ = store.create_experiment(spec(runs=3, name="k3"), 1)
    f, _ = store.create_experiment(spec(runs=2, name="k3"), 1)
    assert where(store.claim_compatible("w", 30, 9, by_name, split=2)) == [(e.id, 0, 0), (e.id, 0, 1), (e.id, 0, 2)]
    assert where(store.claim_compatible("w", 30, 9, by_name, split=2)) == [(f.id, 0, 0), (f.id, 0, 1)]


def test_claim_compatible_with_the_workers_key_batches_the_same_network_only(store):
    from motionlearn.study.batched import batch_key
    from motionlearn.study.experiment import plan

    def rule(spec: ExperimentSpec, cell_index: int):
        return batch_key(plan(spec)[cell_index])

    small = {"robot.joints": 2, "training.size": 4, "network.max_iterations": 400, "network.hidden": [4, 4]}
    seeded = ExperimentSpec(protocol="nn-seeded", runs=2, seed=1, set=small)
    other = ExperimentSpec(protocol="nn-seeded", runs=2, seed=2, set={**small, "network.hidden": [3, 3]})
    independent = ExperimentSpec(protocol="nn-independent", runs=2, seed=3, set=small)  # inputs of another width
    wide = ExperimentSpec(protocol="nn-independent", runs=1, seed=4, set=small, sweep={"training.size": [4, 5]})
    infos = [store.create_experiment(s, len(plan(s)))[0] for s in (seeded, other, independent, wide)]
    claims = store.claim_compatible("w", 30, 64, rule)
    assert [(c.experiment_id, c.cell_index, c.run_index) for c in claims] == [
        (infos[0].id, 0, 0),
        (infos[0].id, 0, 1),
        (infos[2].id, 0, 0),
        (infos[2].id, 0, 1),
        (infos[3].id, 0, 0),
        (infos[3].id, 1, 0),
    ]  # two protocols, three cells, one rule; not the [3, 3] runs
    assert [c.spec for c in claims[::2]] == [seeded, independent, wide]
    rest = store.claim_compatible("w", 30, 64, rule)
    assert {c.experiment_id for c in rest} == {infos[1].id} and len(rest) == 2


def test_claim_compatible_leases_expire_per_run(store):
    a, _ = store.create_experiment(spec(runs=2, name="k"), 1)
    b, _ = store.create_experiment(spec(runs=1, name="k"), 1)
    claims = store.claim_compatible("w", 0.2, 9, by_name)
    assert len(claims) == 3
    store.complete_run(claims[2], RunResult(metrics={"x": 2.0}), 0.0)  # one run of the batch ended and is stored
    time.sleep(0.3)
    assert store.requeue_expired() == 2  # the worker died: only the unfinished runs go back
    assert [r.status for r in store.list_runs(a.id)] == [QUEUED, QUEUED]
    assert store.get_run(claims[2].run_id).status == SUCCEEDED
    assert store.get_result(claims[2].run_id).result.metrics == {"x": 2.0}
    with pytest.raises(StaleLease):
        store.complete_run(claims[0], RunResult(metrics={"x": 1.0}), 0.0)  # the dead holder is fenced
    again = store.claim_compatible("w2", 30, 9, by_name)
    assert [(c.run_id, c.attempt) for c in again] == [(claims[0].run_id, 2), (claims[1].run_id, 2)]
    assert store.get_experiment(b.id).status == SUCCEEDED


@pytest.mark.parametrize("batch", [1, 3, "mixed"])
def test_concurrent_claimers_threads_and_processes(url, store, batch):
    info, _ = store.create_experiment(spec(runs=50, name="k"), 4)  # 200 runs
    ctx = multiprocessing.get_context("spawn")
    barrier, out = ctx.Barrier(3), ctx.Queue()
    procs = [ctx.Process(target=_drain_in_process, args=(url, f"proc{i}", barrier, out, batch)) for i in range(2)]
    for p in procs:
        p.start()
    start = threading.Event()
    results: dict[str, list[tuple[str, int]]] = {}
    threads = [
        threading.Thread(target=lambda o=f"thread{i}": results.__setitem__(o, drain(store, o, start, batch)))
        for i in range(8)
    ]
    for t in threads:
        t.start()
    barrier.wait(timeout=60)  # the processes are up: everybody starts together
    start.set()
    for t in threads:
        t.join(timeout=60)
    for _ in procs:
        owner, got = out.get(timeout=60)
        results[owner] = got
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    claimed = [run_id for got in results.values() for run_id, _ in got]
    assert len(claimed) == 200 and len(set(claimed)) == 200  # never the same run twice, every run once
    assert all(attempt == 1 for got in results.values() for _, attempt in got)
    assert sum(1 for got in results.values() if got) >= 2
    runs = store.list_runs(info.id)
    assert Counter(r.status for r in runs) == {SUCCEEDED: 200}
    assert {r.id: r.owner for r in runs} == {run_id: owner for owner, got in results.items() for run_id, _ in got}
    assert store.get_experiment(info.id).status == SUCCEEDED


def test_no_database_is_locked_under_concurrent_writers_and_readers(store):
    info, _ = store.create_experiment(spec(runs=1000), 1)
    errors: list[BaseException] = []
    latency: list[float] = []
    ops = Counter()
    stop = time.monotonic() + 3.0

    def timed(kind: str, fn) -> None:
        t0 = time.monotonic()
        try:
            fn()
        except BaseException as exc:  # noqa: BLE001 - any error fails the test
            errors.append(exc)
        latency.append(time.monotonic() - t0)
        ops[kind] += 1

    def writer(owner: str) -> None:
        while time.monotonic() < stop and not errors:
            claim = store.claim_run(owner, 30)
            if claim is None:
                return
            timed("heartbeat", lambda: store.heartbeat(claim, 30, {"done": 1, "total": 2}))
            timed("checkpoint", lambda: store.save_checkpoint(claim, b"x" * 10_000))
            timed(
                "complete",
                lambda: store.complete_run(
                    claim, RunResult(metrics={"x": 1.0}, artifacts={"weights": b"w" * 50_000}), 0.1
                ),
            )

    def reader() -> None:
        while time.monotonic() < stop and not errors:
            timed("get", lambda: store.get_experiment(info.id))
            timed("list", lambda: store.list_experiments(limit=10))

    threads = [threading.Thread(target=writer, args=(f"w{i}",)) for i in range(4)]
    threads += [threading.Thread(target=reader) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert not errors, errors[:3]
    assert ops["complete"] > 10 and ops["get"] > 10
    assert max(latency) < 5.0
    done = store.get_experiment(info.id)
    assert done.runs_succeeded == ops["complete"] and done.runs_running == 0


# ---------------------------------------------------------------- leases and fencing


def test_expired_lease_is_reclaimed_and_the_stale_attempt_fenced(store):
    store.create_experiment(spec(runs=1), 1)
    old = store.claim_run("dead-worker", 0.05)
    store.save_checkpoint(old, b"from attempt 1")
    time.sleep(0.1)
    new = store.claim_run("live-worker", 30)  # the claim itself requeues the expired lease
    assert new is not None and new.run_id == old.run_id and new.attempt == 2
    assert new.checkpoint == b"from attempt 1"  # the new attempt resumes
    assert store.get_run(new.run_id).error.startswith("the lease of dead-worker expired on attempt 1 of 3")
    assert store.heartbeat(old, 30, {"done": 9}) is False
    for stale in (
        lambda: store.save_checkpoint(old, b"late"),
        lambda: store.fail_run(old, "late"),
        lambda: store.complete_run(old, RunResult(metrics={"x": 0.0}), 1.0),
        lambda: store.release_run(old),
    ):
        with pytest.raises(StaleLease):
            stale()
    assert store.heartbeat(new, 30)
    store.complete_run(new, RunResult(metrics={"x": 2.0}), 1.0)
    stored = store.get_result(new.run_id)
    assert stored.result.metrics == {"x": 2.0} and stored.run.attempt == 2 and stored.run.owner == "live-worker"


def test_requeue_expired(store):
    store.create_experiment(spec(runs=2), 1, max_attempts=2)
    short, long = store.claim_run("a", 0.05), store.claim_run("b", 30)
    time.sleep(0.1)
    assert store.requeue_expired() == 1
    run = store.get_run(short.run_id)
    assert run.status == QUEUED and run.owner is None and run.attempt == 1
    assert store.get_run(long.run_id).status == RUNNING
    again = store.claim_run("c", 0.05)
    assert again.run_id == short.run_id and again.attempt == 2
    time.sleep(0.1)
    assert store.requeue_expired() == 1  # the cap is reached: failed
    run = store.get_run(short.run_id)
    assert run.status == FAILED and run.attempt == 2 and "expired on attempt 2 of 2" in run.error


def test_retries_stop_at_the_cap(store):
    info, _ = store.create_experiment(spec(runs=1), 1, max_attempts=3)
    statuses = []
    for attempt in (1, 2, 3):
        claim = store.claim_run("w", 30)
        assert claim.attempt == attempt
        statuses.append(store.fail_run(claim, f"ValueError: attempt {attempt}\ntraceback..."))
    assert statuses == [QUEUED, QUEUED, FAILED]
    assert store.claim_run("w", 30) is None
    run = store.get_run(claim.run_id)
    assert run.status == FAILED and run.attempt == 3 and run.error.startswith("ValueError: attempt 3")
    exp = store.get_experiment(info.id)
    assert exp.status == FAILED and exp.runs_failed == 1
    assert exp.error == f"1 of 1 runs failed; first, {run.id}: ValueError: attempt 3"


def test_retry_delay_and_a_poison_run_does_not_block_the_others(store):
    info, _ = store.create_experiment(spec(runs=4), 1, max_attempts=3)
    poison = store.claim_run("w", 30)
    # a back-off long enough that the other three runs are surely claimed first, even on a loaded machine
    assert store.fail_run(poison, "crash", retry_delay=3.0) == QUEUED
    assert store.get_run(poison.run_id).not_before is not None
    order = []
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        claim = store.claim_run("w", 30)
        if claim is None:
            if store.get_experiment(info.id).runs_done == 4:
                break
            time.sleep(0.02)
            continue
        order.append(claim.run_id)
        if claim.run_id == poison.run_id:
            store.fail_run(claim, "crash", retry_delay=0.3)
        else:
            store.complete_run(claim, RunResult(metrics={"x": 1.0}), 0.0)
    assert order[:3] == [r.id for r in store.list_runs(info.id)[1:]]  # the others ran while it backed off
    assert order[3:] == [poison.run_id, poison.run_id]
    exp = store.get_experiment(info.id)
    assert (exp.status, exp.runs_succeeded, exp.runs_failed) == (FAILED, 3, 1)
    assert store.get_run(poison.run_id).attempt == 3


def test_an_attempt_that_checkpointed_is_not_counted(store):
    """A long run that keeps getting further (a checkpoint each attempt) is not failed by crashes,
    by lease loss or by an error; an attempt that saved nothing new still counts."""
    store.create_experiment(spec(runs=1), 1, max_attempts=2)
    for attempt in range(1, 6):  # five losses, each after progress: more than max_attempts
        claim = store.claim_run(f"worker-{attempt}", 0.05 if attempt % 2 else 30)
        assert claim.attempt == attempt and claim.checkpoint == (
            None if attempt == 1 else f"step {attempt - 1}".encode()
        )
        store.save_checkpoint(claim, f"step {attempt}".encode())
        if attempt % 2:
            time.sleep(0.1)  # the lease expires: found by the next claim
        else:
            assert store.fail_run(claim, "worker crashed") == QUEUED
            assert store.get_run(claim.run_id).error.endswith(PROGRESS_NOTE)
    claim = store.claim_run("worker-6", 30)
    run = store.get_run(claim.run_id)
    assert run.attempt == 6 and run.max_attempts == 2 + 5  # every lost attempt was refunded
    assert "expired on attempt 5" in run.error and run.error.endswith(PROGRESS_NOTE)
    # from here it fails at the same point every time, saving nothing new: attempts count again
    assert store.fail_run(claim, "same error") == QUEUED  # attempt 6 of 7
    claim = store.claim_run("worker-7", 30)
    assert claim.attempt == 7 and claim.checkpoint == b"step 5"
    assert store.fail_run(claim, "same error") == FAILED
    assert store.get_run(claim.run_id).status == FAILED and store.claim_run("w", 30) is None


def test_release_run_hands_back_without_using_an_attempt(store):
    store.create_experiment(spec(runs=1), 1, max_attempts=1)
    claim = store.claim_run("stopping-worker", 30)
    store.save_checkpoint(claim, b"halfway")
    assert store.release_run(claim) == QUEUED
    run = store.get_run(claim.run_id)
    assert (run.status, run.attempt, run.max_attempts, run.owner) == (QUEUED, 1, 2, None)
    again = store.claim_run("next-worker", 30)
    assert again.attempt == 2 and again.checkpoint == b"halfway"
    assert store.heartbeat(claim, 30) is False
    with pytest.raises(StaleLease):
        store.release_run(claim)
