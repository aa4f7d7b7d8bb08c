"""GET /experiments/{id}'s reads of the store, from the event loop: one stamp reader, one refresh per experiment.

After each commit of the worker, every status poll of the experiment misses the store's cache until one read has
refreshed it. At 200 pollers a few polls arrive during each 5-30 ms read, and each used to start a read of its
own in the thread pool: several threads wanting the GIL at once, and the event loop waiting for it in its
commit-stamp read or its ``sock.send`` (docs/benchmarks-service.md, runs 4 and 6). Now:

- only the loop reads the commit stamp (``AbstractStore.commit_stamp``), after the request arrived, and hands
  that reading to ``get_experiment``. The thread's snapshot begins after the reading, so the reading is still
  the proof the cache keeps. No thread takes the stamp connection's lock any more, so the loop never waits for
  it;
- a read in flight for (experiment, stamp) is shared: a request that reads the same stamp waits for that read
  instead of starting its own.

Why a shared answer is never stale: the flight's stamp s was read before its snapshot began. A request that
also reads s, after it arrived, proves that nothing committed between the flight's reading and its own. So
every commit from before its arrival came before the flight's reading and is in the snapshot. A request that
reads another stamp (a commit in between) starts a flight of its own. A reading of None proves nothing, and
that request reads alone.
"""

from __future__ import annotations

import asyncio
from functools import partial

from fastapi.concurrency import run_in_threadpool

from services.store.abstract_store import AbstractStore, ExperimentInfo

FlightKey = tuple[int, str, int]
"""(id of the store, experiment id, commit stamp): the store is held by the flight, so its id stays its own."""


class ExperimentReads:
    """``await reads.current(store, experiment_id)``: the experiment as of a moment after the call began. Called
    on the event loop only (no lock)."""

    def __init__(self) -> None:
        self._flights: dict[FlightKey, asyncio.Future[ExperimentInfo]] = {}
        self.started = 0
        """Flights started (store reads in the thread pool, None stamps included): for tests and benchmarks."""

    async def current(self, store: AbstractStore, experiment_id: str) -> ExperimentInfo:
        stamp = store.commit_stamp()  # after the request arrived: any commit before that is before this reading
        if stamp is None:
            self.started += 1
            return await run_in_threadpool(partial(store.get_experiment, experiment_id, stamp=None))
        info = store.unchanged_experiment(experiment_id, stamp)  # no commit since the info's snapshot
        if info is not None:
            return info
        key = (id(store), experiment_id, stamp)
        flight = self._flights.get(key)
        if flight is None:
            self.started += 1
            flight = asyncio.ensure_future(run_in_threadpool(partial(store.get_experiment, experiment_id, stamp=stamp)))
            self._flights[key] = flight
            flight.add_done_callback(partial(self._landed, key))
        return await asyncio.shield(flight)  # a waiter that goes away (a client disconnects) leaves it to the others

    def in_flight(self) -> int:
        return len(self._flights)

    def _landed(self, key: FlightKey, flight: asyncio.Future[ExperimentInfo]) -> None:
        if self._flights.get(key) is flight:
            del self._flights[key]
        if not flight.cancelled():
            flight.exception()  # retrieved: a NotFound that no waiter is left for is not logged as lost
