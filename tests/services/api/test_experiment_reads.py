"""GET /experiments/{id}'s store reads (services/api/experiment_reads.py): the requests that read one commit stamp
share one store read, a commit between two requests is seen by the second, and only the event loop reads the
commit stamp. A real store on a real SQLite file; "the worker" is a second store on it (its own connections).
The store's reads are held at a gate, after their snapshot, so that what is shared is known; no timing."""

from __future__ import annotations

import asyncio
import shutil
import threading
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from motionlearn.core.spec import ExperimentSpec
from services.api.experiment_reads import ExperimentReads
from services.store.abstract_store import NotFound
from services.store.sqlalchemy_store import SqlAlchemyStore

SPEC = ExperimentSpec(protocol="haea-grid", runs=2, seed=7)


@pytest.fixture
def store(tmp_path, migrated_db) -> Iterator[SqlAlchemyStore]:
    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    s = SqlAlchemyStore(f"sqlite:///{tmp_path / 'motionlearn.sqlite'}")
    yield s
    s.close()


@pytest.fixture
def worker(store) -> Iterator[SqlAlchemyStore]:
    w = SqlAlchemyStore(store.db.url)
    yield w
    w.close()


class Gate:
    """Wraps ``store.get_experiment``: each call reads (its snapshot taken), is counted, then waits for ``open``."""

    def __init__(self, store: SqlAlchemyStore) -> None:
        self.calls: list[Any] = []  # the stamp each read was given
        self.open = threading.Event()
        read = store.get_experiment

        def gated(experiment_id: str, **kwargs: Any) -> Any:
            try:
                info = read(experiment_id, **kwargs)
            finally:
                self.calls.append(kwargs.get("stamp", "none given"))
            assert self.open.wait(10), "the gate was never opened"
            return info

        store.get_experiment = gated  # type: ignore[method-assign]


async def until(condition: Callable[[], bool], timeout: float = 10.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not condition():
        assert loop.time() < deadline, "timed out"
        await asyncio.sleep(0.002)


def test_concurrent_requests_for_one_experiment_do_one_store_read(store):
    info, _ = store.create_experiment(SPEC, 1)
    gate = Gate(store)
    reads = ExperimentReads()

    async def main() -> list[Any]:
        tasks = [asyncio.create_task(reads.current(store, info.id)) for _ in range(20)]
        await until(lambda: len(gate.calls) == 1)  # the first request's read is done, held at the gate
        await asyncio.sleep(0.05)  # every request has read the stamp by now
        assert all(not t.done() for t in tasks) and reads.in_flight() == 1
        gate.open.set()
        return await asyncio.gather(*tasks)

    got = asyncio.run(main())
    assert len(gate.calls) == 1 and isinstance(gate.calls[0], int)  # the loop's reading, passed in
    assert all(g is got[0] for g in got) and got[0].version == info.version
    assert reads.in_flight() == 0 and reads.started == 1
    assert store.unchanged_experiment(info.id) is got[0]  # cached with that reading: the next one answers alone


def test_a_commit_between_two_requests_is_seen_by_the_second(store, worker):
    info, _ = store.create_experiment(SPEC, 1)
    gate = Gate(store)
    reads = ExperimentReads()

    async def main() -> tuple[Any, Any]:
        first = asyncio.create_task(reads.current(store, info.id))
        await until(lambda: len(gate.calls) == 1)  # its snapshot is taken: the claim below is not in it
        assert worker.claim_run("w", 30) is not None  # a commit of another connection while the first waits
        second = asyncio.create_task(reads.current(store, info.id))
        await until(lambda: len(gate.calls) == 2)  # the second did not wait for the first's read
        gate.open.set()
        return await first, await second

    a, b = asyncio.run(main())
    assert a.runs_running == 0 and a.version == info.version  # the first arrived before the commit
    assert b.runs_running == 1 and b.version > a.version
    assert gate.calls[0] != gate.calls[1]


def test_a_request_that_leaves_does_not_take_the_read_from_the_others(store):
    info, _ = store.create_experiment(SPEC, 1)
    gate = Gate(store)
    reads = ExperimentReads()

    async def main() -> Any:
        leaving = asyncio.create_task(reads.current(store, info.id))  # it started the read
        staying = asyncio.create_task(reads.current(store, info.id))
        await until(lambda: len(gate.calls) == 1)
        await asyncio.sleep(0.02)
        leaving.cancel()  # a client that disconnects
        gate.open.set()
        with pytest.raises(asyncio.CancelledError):
            await leaving
        return await staying

    assert asyncio.run(main()).id == info.id
    assert reads.started == 1 and reads.in_flight() == 0


def test_an_unknown_experiment_is_not_found_by_every_waiter(store):
    gate = Gate(store)
    gate.open.set()
    reads = ExperimentReads()

    async def main() -> list[Any]:
        return await asyncio.gather(*(reads.current(store, "0" * 12) for _ in range(5)), return_exceptions=True)

    assert all(isinstance(r, NotFound) for r in asyncio.run(main()))
    assert reads.in_flight() == 0


def test_only_the_event_loop_reads_the_commit_stamp(store, worker):
    info, _ = store.create_experiment(SPEC, 1)
    readers: set[int] = set()
    read = store._stamp.read

    def recorded() -> int | None:
        readers.add(threading.get_ident())
        return read()

    store._stamp.read = recorded  # type: ignore[method-assign]
    reads = ExperimentReads()

    async def main() -> list[Any]:
        seen = [await reads.current(store, info.id)]
        claim = worker.claim_run("w", 30)
        seen += await asyncio.gather(*(reads.current(store, info.id) for _ in range(5)))
        assert worker.heartbeat(claim, 30, progress={"work_done": 1, "work_total": 4})
        seen.append(await reads.current(store, info.id))
        return seen

    seen = asyncio.run(main())
    assert readers == {threading.get_ident()}  # asyncio.run's loop runs in this thread
    assert [s.version for s in seen] == sorted(s.version for s in seen) and seen[-1].progress["work_done"] == 1
    assert reads.started == 3  # one read per commit stamp: the first, after the claim, after the heartbeat


def test_without_a_stamp_each_request_reads_alone(store):
    """A store that proves nothing (an in-memory database, a stamp that could not be read): no sharing."""
    info, _ = store.create_experiment(SPEC, 1)
    store.commit_stamp = lambda: None  # type: ignore[method-assign]
    gate = Gate(store)
    gate.open.set()
    reads = ExperimentReads()

    async def main() -> list[Any]:
        return await asyncio.gather(*(reads.current(store, info.id) for _ in range(4)))

    assert all(i.id == info.id for i in asyncio.run(main()))
    assert gate.calls == [None] * 4 and reads.started == 4
