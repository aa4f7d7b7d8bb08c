"""SqlAlchemyStore on a real SQLite file: experiments, results, cancel, terminal states, versions, backup."""

from __future__ import annotations

import hashlib
import sqlite3
import threading
import time
from datetime import timezone

import pytest
from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError

from motionlearn.core.results import RunResult
from motionlearn.core.spec import ExperimentSpec
from services.store import migrate
from services.store.abstract_store import (
    CANCELLED,
    FAILED,
    QUEUED,
    RUNNING,
    SUCCEEDED,
    NotFound,
    StaleLease,
    list_position,
)
from services.store.dbmodels import Experiment, RunResultRow
from services.store.sqlalchemy_store import SqlAlchemyStore
from tests.reliability.reliability_harness import write_locked

PROTOCOL = "store-test"


@pytest.fixture
def store(tmp_path):
    # The store needs no protocol code: a spec names its protocol, plan() alone looks it up.
    url = f"sqlite:///{tmp_path / 'db' / 'store.sqlite'}"
    migrate.upgrade(url)
    s = SqlAlchemyStore(url)
    yield s
    s.close()


def spec(runs: int = 2, **kw) -> ExperimentSpec:
    return ExperimentSpec(protocol=PROTOCOL, runs=runs, **kw)


def result(x: float = 1.0, **artifacts: bytes) -> RunResult:
    return RunResult(
        metrics={"x": x},
        groups=[{"key": {"target": 0}, "metrics": {"x": x}}],
        histories={"fitness": [0.1, 0.2]},
        records={"targets": [{"i": 0}]},
        artifacts=artifacts,
    )


# ---------------------------------------------------------------- experiments


def test_create_makes_cells_times_runs_rows(store):
    info, created = store.create_experiment(spec(runs=3, name="demo"), cells=2)
    assert created and info.status == QUEUED and info.version == 1
    assert (info.runs_total, info.runs_queued, info.runs_done) == (6, 6, 0)
    assert info.spec == spec(runs=3, name="demo")
    assert info.created_at.tzinfo is timezone.utc
    runs = store.list_runs(info.id)
    assert [(r.cell_index, r.run_index) for r in runs] == [(c, r) for c in range(2) for r in range(3)]
    assert all(r.status == QUEUED and r.attempt == 0 and r.max_attempts == 3 for r in runs)
    assert store.get_run(runs[0].id) == runs[0]


def test_idempotency_key(store):
    first, created = store.create_experiment(spec(), 2, idempotency_key="abc")
    again, created_again = store.create_experiment(spec(), 2, idempotency_key="abc")
    assert created and not created_again and again.id == first.id
    with pytest.raises(ValueError, match="already used for experiment .* different spec"):
        store.create_experiment(spec(runs=5), 2, idempotency_key="abc")
    with pytest.raises(ValueError):
        store.create_experiment(spec(), 3, idempotency_key="abc")
    assert store.list_experiments()[1] == 1
    other, created_other = store.create_experiment(spec(), 2, idempotency_key="other")
    assert created_other and other.id != first.id


def test_invalid_create_arguments(store):
    with pytest.raises(ValueError):
        store.create_experiment(spec(), 0)
    with pytest.raises(ValueError):
        store.create_experiment(spec(), 1, max_attempts=0)


def test_not_found(store):
    for call in (
        lambda: store.get_experiment("nope"),
        lambda: store.get_run("nope"),
        lambda: store.list_runs("nope"),
        lambda: store.cancel_experiment("nope"),
        lambda: store.get_result("nope"),
        lambda: store.wait_for_change("nope", 1, 0.0),
        lambda: store.experiment_results("nope"),
    ):
        with pytest.raises(NotFound, match="nope"):
            call()


def test_list_pagination_and_filter(store):
    ids = [store.create_experiment(spec(runs=1), 1)[0].id for _ in range(5)]
    page, total = store.list_experiments(limit=2)
    assert total == 5 and [e.id for e in page] == ids[::-1][:2]  # newest first
    page, _ = store.list_experiments(limit=2, offset=4)
    assert [e.id for e in page] == [ids[0]]
    store.cancel_experiment(ids[1])
    page, total = store.list_experiments(status=CANCELLED)
    assert total == 1 and page[0].id == ids[1]
    assert store.list_experiments(status=QUEUED)[1] == 4
    with pytest.raises(ValueError):
        store.list_experiments(status="bogus")


@pytest.mark.parametrize("descending", [True, False])
@pytest.mark.parametrize("sort", ["created", "name"])
def test_keyset_pages_break_ties_by_creation_time_then_id(store, sort, descending):
    """Experiments created in the same microsecond, some with the same name: walking by ``after`` (the last
    one's list_position) gives each once, in the order of a Python sort of (key, created_at, id)."""
    names = ["b", "a", "b", None, "A", "b", "c", "a"]
    infos = [store.create_experiment(spec(runs=1, name=name), 1)[0] for name in names]
    tied = [infos[k].id for k in (0, 2, 3, 4, 5)]  # the three "b" among them: only the id orders those
    with store.db.write_session() as s:
        s.execute(update(Experiment).where(Experiment.id.in_(tied)).values(created_at=infos[2].created_at))
    infos = [store.get_experiment(i.id) for i in infos]
    # the reference: ties newest first then by id descending, whatever the key's direction
    by_tie = sorted(infos, key=lambda i: (i.created_at, i.id), reverse=True)
    key = (lambda i: (i.name or "").lower()) if sort == "name" else (lambda i: i.created_at)
    reference = [i.id for i in sorted(by_tie, key=key, reverse=descending)]  # stable: ties stay as by_tie
    seen, after = [], None
    while True:
        page, total = store.list_experiments(limit=2, sort=sort, descending=descending, after=after)
        assert total == len(names)
        if not page:
            break
        seen += [i.id for i in page]
        after = list_position(page[-1], sort)
    assert seen == reference


def test_heartbeats_of_many_runs_in_one_call(store):
    """``heartbeats``: each beat as ``heartbeat`` would answer it (a lost lease: False, its run untouched),
    every lease extended, the new progress stored, and each experiment whose progress changed bumped once
    however many of its runs changed; a beat without progress (or with the same) bumps nothing."""
    from datetime import timedelta

    first, _ = store.create_experiment(spec(runs=3), 1)
    second, _ = store.create_experiment(spec(runs=1), 1)
    a, b, c = (store.claim_run("w", 30) for _ in range(3))
    d = store.claim_run("w", 30)
    assert {a.experiment_id, b.experiment_id, c.experiment_id} == {first.id} and d.experiment_id == second.id
    store.complete_run(c, result(), 1.0)  # c no longer holds a lease
    versions = [store.get_experiment(e).version for e in (first.id, second.id)]
    before = {r.id: r.lease_expires_at for r in store.list_runs(first.id) + store.list_runs(second.id)}
    assert store.heartbeats([], 30) == []
    alive = store.heartbeats(
        [
            (a, {"targets_done": 1, "targets_total": 4}),
            (b, {"targets_done": 2, "targets_total": 4}),
            (c, {"x": 1}),
            (d, None),
        ],
        300,
    )
    assert alive == [True, True, False, True]
    got = store.get_experiment(first.id)
    assert got.progress == {"targets_done": 3, "targets_total": 8} and got.version == versions[0] + 1
    assert store.get_experiment(second.id).version == versions[1]  # d: the lease only
    runs = {r.id: r for r in store.list_runs(first.id) + store.list_runs(second.id)}
    for claim in (a, b, d):
        assert runs[claim.run_id].lease_expires_at > before[claim.run_id] + timedelta(seconds=200)
    assert runs[c.run_id].status == SUCCEEDED
    assert store.heartbeats([(a, {"targets_done": 1, "targets_total": 4})], 30) == [True]  # unchanged: no bump
    assert store.get_experiment(first.id).version == got.version


def test_progress_summed_over_running_runs_and_version(store):
    info, _ = store.create_experiment(spec(runs=3), 1)
    a, b = store.claim_run("w", 30), store.claim_run("w", 30)
    running = store.get_experiment(info.id)
    assert running.status == RUNNING and running.runs_running == 2 and running.version > info.version
    assert store.heartbeat(a, 30, {"targets_done": 3, "targets_total": 80, "phase": "train"})
    v1 = store.get_experiment(info.id).version
    assert store.heartbeat(b, 30, {"targets_done": 5, "targets_total": 80})
    got = store.get_experiment(info.id)
    assert got.progress == {"targets_done": 8, "targets_total": 160} and got.version == v1 + 1
    assert store.heartbeat(b, 30, {"targets_done": 5, "targets_total": 80})  # same progress: no new version
    assert store.heartbeat(b, 30)
    assert store.get_experiment(info.id).version == got.version
    store.complete_run(a, result(), 1.0)
    done = store.get_experiment(info.id)
    assert done.progress == {"targets_done": 5, "targets_total": 80} and done.runs_succeeded == 1
    assert done.version > got.version


def test_get_experiment_cache_follows_changes_made_by_another_store(store):
    """The API's store caches an experiment's info by version; a worker in another process (another
    store on the same file) changes it: the next read sees the change, never a stale count."""
    worker = SqlAlchemyStore(store.db.url)
    try:
        info, _ = store.create_experiment(spec(runs=2), 1)
        first = store.get_experiment(info.id)
        assert store.get_experiment(info.id) is first  # unchanged: the cached object
        claim = worker.claim_run("w", 30)
        running = store.get_experiment(info.id)
        assert running is not first and running.runs_running == 1 and running.version > first.version
        assert worker.heartbeat(claim, 30, {"targets_done": 2, "targets_total": 9})
        assert store.get_experiment(info.id).progress == {"targets_done": 2, "targets_total": 9}
        worker.complete_run(claim, result(), 1.0)
        done = store.get_experiment(info.id)
        assert done.runs_succeeded == 1 and done.runs_running == 0 and done.progress == {}
        worker.cancel_experiment(info.id)
        assert store.get_experiment(info.id).status == CANCELLED
        # every read equals an uncached one
        fresh = SqlAlchemyStore(store.db.url)
        try:
            assert fresh.get_experiment(info.id) == store.get_experiment(info.id)
        finally:
            fresh.close()
        with pytest.raises(NotFound, match="nope"):
            store.get_experiment("nope")
    finally:
        worker.close()


def test_a_stamp_passed_in_is_the_proof_kept_with_the_info(store):
    """get_experiment(stamp=r): r, read by the caller before the call (the API's event loop), is what
    unchanged_experiment compares; a reading taken before a commit proves nothing after it, even where the
    snapshot already saw the commit."""
    worker = SqlAlchemyStore(store.db.url)
    try:
        info, _ = store.create_experiment(spec(runs=2), 1)
        before = store.commit_stamp()
        assert before is not None and store.commit_stamp() == before  # nothing committed in between
        assert worker.claim_run("w", 30) is not None
        got = store.get_experiment(info.id, stamp=before)
        assert got.runs_running == 1  # the snapshot is after the reading
        assert store.unchanged_experiment(info.id, before) is got
        assert store.unchanged_experiment(info.id) is None  # the claim committed after that reading
        now = store.commit_stamp()
        assert now != before and store.get_experiment(info.id, stamp=now) is got  # same version: restamped
        assert store.unchanged_experiment(info.id) is got and store.unchanged_experiment(info.id, now) is got
        assert store.get_experiment(info.id, stamp=None) is got
        assert store.unchanged_experiment(info.id) is None  # a None reading proves nothing
    finally:
        worker.close()


def test_started_at_is_the_first_start_over_every_cell_and_status(store):
    """ExperimentInfo.started_at: the earliest started_at of its runs, whichever cell and status they are in now
    (the minimum of each (cell, status) group's, one query), UTC; None before a run has started."""
    info, _ = store.create_experiment(spec(runs=2), 2)
    assert store.get_experiment(info.id).started_at is None
    first = store.claim_run("w", 30)
    time.sleep(0.01)
    assert all(store.claim_run("w", 30) is not None for _ in range(3))  # the other three, later
    store.complete_run(first, result(), 1.0)  # the first start is now in a succeeded group
    runs = store.list_runs(info.id)
    starts = [r.started_at for r in runs if r.started_at is not None]
    assert len(starts) == 4 and len({(r.cell_index, r.status) for r in runs}) >= 3
    got = store.get_experiment(info.id).started_at
    assert got == min(starts) == store.get_run(first.run_id).started_at and got.tzinfo is not None
    assert got.utcoffset().total_seconds() == 0


def test_wait_for_change(store):
    info, _ = store.create_experiment(spec(runs=1), 1)
    t0 = time.monotonic()
    same = store.wait_for_change(info.id, info.version, 0.2)
    assert same.version == info.version and 0.15 < time.monotonic() - t0 < 2
    threading.Timer(0.2, lambda: store.claim_run("w", 30)).start()
    t0 = time.monotonic()
    changed = store.wait_for_change(info.id, info.version, 10)
    assert changed.version > info.version and changed.status == RUNNING and time.monotonic() - t0 < 2
    assert store.wait_for_change(info.id, 999, 10).version == changed.version  # differs already: at once


def test_many_long_polls_share_one_reader(store):
    """30 waiters on two experiments cost about one version query per tick, not one each; a change
    wakes exactly the waiters of that experiment; a change made by another store is seen too."""
    from sqlalchemy import event

    a, _ = store.create_experiment(spec(runs=1), 1)
    b, _ = store.create_experiment(spec(runs=1), 1)
    statements = []
    event.listen(store.db.engine, "before_cursor_execute", lambda *args: statements.append(args[2]))
    results: dict[int, tuple[str, int, float]] = {}

    def waiter(i: int, info) -> None:
        t0 = time.monotonic()
        got = store.wait_for_change(info.id, info.version, 3.0)
        results[i] = (got.id, got.version, time.monotonic() - t0)

    threads = [threading.Thread(target=waiter, args=(i, a if i < 20 else b)) for i in range(30)]
    for t in threads:
        t.start()
    time.sleep(1.0)
    queries_in_one_second = sum("experiments.version" in q for q in statements)
    worker = SqlAlchemyStore(store.db.url)
    try:
        worker.claim_run("w", 30)  # the oldest queued run: experiment a's
    finally:
        worker.close()
    for t in threads:
        t.join()
    # the old way was 30 waiters x 20 polls a second = 600 version reads; the shared reader does ~20
    ticks = 1.0 / store.poll_seconds
    assert 30 <= len(statements) and queries_in_one_second <= 30 + 2 * ticks, queries_in_one_second
    woken = [results[i] for i in range(20)]
    assert all(v > a.version and dt < 2.5 for _, v, dt in woken), woken
    idle = [results[i] for i in range(20, 30)]
    assert all(v == b.version and 2.9 < dt < 4.5 for _, v, dt in idle), idle  # timed out, unchanged


# ---------------------------------------------------------------- results


def test_complete_writes_result_and_artifacts(store):
    info, _ = store.create_experiment(spec(runs=1), 2)
    first = store.claim_run("w", 30)
    store.save_checkpoint(first, b"state")
    store.complete_run(
        first, result(2.0, weights=b"\x00\x01", **{"fig.png": b"png"}), 1.25, formats={"fig.png": "image/png"}
    )
    stored = store.get_result(first.run_id)
    assert stored.result.metrics == {"x": 2.0} and stored.result.histories == {"fitness": [0.1, 0.2]}
    assert stored.result.groups[0]["key"] == {"target": 0} and stored.result.records["targets"] == [{"i": 0}]
    assert stored.result.artifacts == {"weights": b"\x00\x01", "fig.png": b"png"}
    assert stored.artifact_formats == {"weights": "torch-state-dict", "fig.png": "image/png"}
    data, sha, fmt = store.get_artifact(first.run_id, "weights")
    assert data == b"\x00\x01" and fmt == "torch-state-dict"
    assert sha == hashlib.sha256(b"\x00\x01").hexdigest() == stored.artifact_digests["weights"]
    with pytest.raises(NotFound, match="no artifact 'nope'"):
        store.get_artifact(first.run_id, "nope")
    run = stored.run
    assert run.status == SUCCEEDED and run.wall_seconds == 1.25 and run.finished_at.tzinfo is timezone.utc
    second = store.claim_run("w", 30)
    assert store.get_result(second.run_id) is None
    store.complete_run(second, result(4.0), 1.0)
    results = store.experiment_results(info.id)
    assert {k: r.metrics["x"] for k, r in results.items()} == {(0, 0): 2.0, (1, 0): 4.0}
    assert results[(0, 0)].artifacts == {}
    assert store.experiment_results(info.id, with_artifacts=True)[(0, 0)].artifacts["weights"] == b"\x00\x01"
    assert store.get_experiment(info.id).status == SUCCEEDED


def test_exactly_one_result_row(store):
    store.create_experiment(spec(runs=1), 1)
    claim = store.claim_run("w", 30)
    store.complete_run(claim, result(1.0, weights=b"w"), 1.0)
    store.complete_run(claim, result(9.0, weights=b"other"), 2.0)  # a retried call: no-op
    assert store.get_result(claim.run_id).result.metrics == {"x": 1.0}
    with store.db.read_session() as s:
        assert s.scalar(select(func.count()).select_from(RunResultRow)) == 1
    with pytest.raises(IntegrityError), store.db.write_session() as s:  # the schema itself forbids a second row
        s.add(
            RunResultRow(
                run_id=claim.run_id,
                metrics={},
                groups=[],
                histories={},
                records={},
                created_at=store.get_run(claim.run_id).finished_at,
            )
        )


def test_numpy_values_are_stored_as_json(store):
    np = pytest.importorskip("numpy")
    store.create_experiment(spec(runs=1), 1)
    claim = store.claim_run("w", 30)
    assert store.heartbeat(claim, 30, {"done": np.int64(3)})
    store.complete_run(claim, RunResult(metrics={"x": np.float64(0.5)}, histories={"h": np.arange(3)}), 1.0)
    stored = store.get_result(claim.run_id).result
    assert stored.metrics == {"x": 0.5} and stored.histories == {"h": [0, 1, 2]}


# ---------------------------------------------------------------- cancel and terminal states


def test_cancel_queued_runs(store):
    info, _ = store.create_experiment(spec(runs=3), 1)
    cancelled = store.cancel_experiment(info.id)
    assert cancelled.status == CANCELLED and cancelled.runs_cancelled == 3 and cancelled.finished_at is not None
    assert cancelled.version > info.version
    assert store.claim_run("w", 30) is None
    assert store.cancel_experiment(info.id).version == cancelled.version  # again: nothing changes


def test_cancel_running_runs(store):
    info, _ = store.create_experiment(spec(runs=2), 1)
    claim = store.claim_run("w", 30)
    cancelled = store.cancel_experiment(info.id)
    assert cancelled.status == CANCELLED and cancelled.runs_running == 0 and cancelled.runs_cancelled == 2
    run = store.get_run(claim.run_id)
    assert run.status == CANCELLED and run.cancel_requested and run.lease_expires_at is None
    assert store.cancelled_run_ids([claim.run_id, "unknown"]) == {claim.run_id}
    assert store.heartbeat(claim, 30) is False  # the worker stops the task
    for late in (
        lambda: store.complete_run(claim, result(), 1.0),
        lambda: store.fail_run(claim, "x"),
        lambda: store.save_checkpoint(claim, b"c"),
        lambda: store.release_run(claim),
    ):
        with pytest.raises(StaleLease):
            late()
    assert store.get_run(claim.run_id).status == CANCELLED
    assert store.get_experiment(info.id).status == CANCELLED


def test_terminal_states_are_never_left(store):
    info, _ = store.create_experiment(spec(runs=3), 1, max_attempts=1)
    ok, bad, gone = store.claim_run("w", 30), store.claim_run("w", 30), store.claim_run("w", 0.05)
    store.complete_run(ok, result(), 1.0)
    assert store.fail_run(bad, "boom") == FAILED
    time.sleep(0.1)
    assert store.requeue_expired() == 1  # gone's lease expired at the cap: failed
    statuses = {r.id: r.status for r in store.list_runs(info.id)}
    assert statuses == {ok.run_id: SUCCEEDED, bad.run_id: FAILED, gone.run_id: FAILED}
    exp = store.get_experiment(info.id)
    assert exp.status == FAILED and exp.error.startswith("2 of 3 runs failed; first, ")
    for claim in (ok, bad, gone):  # every write of any earlier claim is refused
        assert store.heartbeat(claim, 30) is False
        for late in (
            lambda: store.fail_run(claim, "again"),
            lambda: store.save_checkpoint(claim, b"c"),
            lambda: store.release_run(claim),
        ):
            with pytest.raises(StaleLease):
                late()
    for claim in (bad, gone):
        with pytest.raises(StaleLease):
            store.complete_run(claim, result(), 1.0)
    assert store.claim_run("w", 30) is None
    assert store.requeue_expired() == 0
    assert store.cancel_experiment(info.id).status == FAILED  # a finished experiment stays as it is
    assert {r.id: r.status for r in store.list_runs(info.id)} == statuses
    assert store.get_experiment(info.id).version == exp.version


# ---------------------------------------------------------------- the file


def test_pragmas_and_begin_immediate(store):
    with store.db.engine.connect() as conn:
        pragmas = {
            p: conn.exec_driver_sql(f"PRAGMA {p}").scalar()
            for p in ("journal_mode", "foreign_keys", "synchronous", "busy_timeout")
        }
    assert pragmas == {"journal_mode": "wal", "foreign_keys": 1, "synchronous": 1, "busy_timeout": 30000}
    path = migrate.sqlite_path(store.db.url)

    def can_write_now() -> bool:
        return not write_locked(path)

    with store.db.write_session() as s:
        s.execute(select(func.count()).select_from(RunResultRow))  # a read: the write lock is held already
        assert not can_write_now()
    with store.db.read_session() as s:
        s.execute(select(func.count()).select_from(RunResultRow))
        assert can_write_now()  # readers never block writers (WAL)
    assert can_write_now()


def test_backup_is_a_readable_copy(store, tmp_path):
    info, _ = store.create_experiment(spec(runs=2), 2)
    store.complete_run(store.claim_run("w", 30), result(3.0, weights=b"w"), 1.0)
    copy = migrate.backup(store.db.url, tmp_path / "backups" / "copy.sqlite")
    url = f"sqlite:///{copy}"
    assert migrate.check_schema(url) == migrate.head_revision()
    other = SqlAlchemyStore(url)
    try:
        assert other.get_experiment(info.id).runs_succeeded == 1
        assert [r.status for r in other.list_runs(info.id)] == [r.status for r in store.list_runs(info.id)]
        assert other.get_artifact(f"{info.id}-c0-r0", "weights")[0] == b"w"
    finally:
        other.close()
    with sqlite3.connect(copy) as raw:
        assert raw.execute("PRAGMA integrity_check").fetchone() == ("ok",)


def test_a_locked_database_is_the_stores_own_transient_error(tmp_path):
    """A write that cannot get SQLite's lock leaves as StoreUnavailable (the store's error type, what the
    worker retries on), not as the driver's OperationalError; once the lock is gone the same write succeeds."""
    from sqlalchemy import text

    from services.store.abstract_store import StoreUnavailable
    from services.store.db import Database
    from services.worker.queue_worker import _transient

    path = tmp_path / "locked.sqlite"
    url = f"sqlite:///{path}"
    migrate.upgrade(url)
    db = Database(url, busy_timeout=0.2)
    holder = sqlite3.connect(path, isolation_level=None)
    try:
        holder.execute("BEGIN EXCLUSIVE")
        with pytest.raises(StoreUnavailable, match="locked") as caught:
            with db.write_session() as s:
                s.execute(text("UPDATE experiments SET notes = 'x'"))
        assert _transient(caught.value) and not _transient(ValueError("a bad result"))
        holder.execute("ROLLBACK")
        with db.write_session() as s:
            s.execute(text("UPDATE experiments SET notes = 'x'"))
    finally:
        holder.close()
        db.dispose()
