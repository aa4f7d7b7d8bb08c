"""What holds the API process's event loop: ``motionlearn`` with a loop-lag probe, for diagnosis only.

Run: ``.venv/bin/python -m bench.loop_probe serve --port 8000 ...`` (any ``motionlearn`` command line: the
loop's ticker and watchdog run where uvicorn serves, the collector and store timings in any process), or
``python -m bench.poll --probe PATH``, which starts its services so. Not a test and never on by default: nothing of the project imports it.

What it records, as JSON lines in ``$MOTIONLEARN_LOOP_PROBE`` (default ``loop-probe.jsonl`` in the working folder),
with ``t`` the ``time.perf_counter()`` of the event:

- ``lag``: an asyncio task sleeps 5 ms and notes each wake-up later than ``LAG_MS`` (the loop was held);
- ``stall``: a watchdog thread, every 10 ms, notes when the loop's last tick is older than ``STALL_MS`` and then
  dumps every thread's stack (``sys._current_frames()``), at most every 50 ms of the stall; ``watchdog_late``: the
  watchdog's own oversleep (past ~20 ms it could not run either: another thread held the GIL, or no CPU);
- ``stamp``, ``write``: commit-stamp readings (services/store/stamp.py) and write sessions that took long;
- ``gc``: each collection of ``gc.callbacks`` longer than ``GC_MS`` (generation, ms, objects collected);
- ``collect``: with ``$MOTIONLEARN_LOOP_PROBE_COLLECT`` (seconds, comma-separated), a full collection timed on
  the loop, as the process is and with its start-up heap unfrozen (``Probe.collect``);
- ``start``: the GIL's switch interval (``$MOTIONLEARN_LOOP_PROBE_SWITCH`` sets it, for an experiment);
- ``summary`` at exit: collections per generation and their total time.
"""

from __future__ import annotations

import asyncio
import gc
import json
import os
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

LAG_MS = 20.0
STALL_MS = 50.0
GC_MS = 5.0
SLOW_READ_MS = 5.0
SLOW_WRITE_MS = 5.0
WATCHDOG_PERIOD = 0.010
COLLECT_ENV = "MOTIONLEARN_LOOP_PROBE_COLLECT"
SWITCH_ENV = "MOTIONLEARN_LOOP_PROBE_SWITCH"
"""An experiment: ``sys.setswitchinterval`` of the probed process to this many seconds (Python's default: 0.005)."""
"""Seconds after serving starts (comma-separated) at which the loop runs a full collection, timed (``collect``)."""
TICK = 0.005


class Probe:
    def __init__(self, path: Path) -> None:
        self.out = path.open("a", buffering=1)
        self.lock = threading.Lock()
        self.tick = time.perf_counter()
        self.gc_start: dict[int, float] = {}
        self.gc_counts = [0, 0, 0]
        self.gc_ms = [0.0, 0.0, 0.0]
        self.started = time.perf_counter()
        self.serving = threading.Event()
        self.full_reads = 0

    def write(self, kind: str, **fields: Any) -> None:
        line = json.dumps({"kind": kind, "t": round(time.perf_counter(), 4), **fields})
        with self.lock:
            self.out.write(line + "\n")

    # -- gc
    def on_gc(self, phase: str, info: dict[str, Any]) -> None:
        generation = info["generation"]
        if phase == "start":
            self.gc_start[generation] = time.perf_counter()
            return
        ms = 1e3 * (time.perf_counter() - self.gc_start.pop(generation, time.perf_counter()))
        self.gc_counts[generation] += 1
        self.gc_ms[generation] += ms
        if ms >= GC_MS:
            self.write(
                "gc",
                generation=generation,
                ms=round(ms, 2),
                collected=info["collected"],
                thread=threading.current_thread().name,
            )

    # -- the loop
    def collect(self) -> None:
        """``collect``: a full collection on the loop as the process is (its start-up heap frozen or not), then,
        if frozen, one with that heap unfrozen (the cost without ``gc.freeze()``, at the same moment), refrozen."""
        frozen = gc.get_freeze_count()
        start = time.perf_counter()
        gc.collect()
        as_is = 1e3 * (time.perf_counter() - start)
        unfrozen = None
        if frozen:
            gc.unfreeze()
            start = time.perf_counter()
            gc.collect()
            unfrozen = round(1e3 * (time.perf_counter() - start), 1)
            gc.freeze()
        self.write("collect", ms=round(as_is, 1), frozen=frozen, unfrozen_ms=unfrozen)

    async def ticker(self) -> None:
        collect_at = sorted(self.serving_from + float(t) for t in os.environ.get(COLLECT_ENV, "").split(",") if t)
        while True:
            if collect_at and time.perf_counter() >= collect_at[0]:
                collect_at.pop(0)
                self.collect()
                self.tick = time.perf_counter()
            before = time.perf_counter()
            await asyncio.sleep(TICK)
            now = time.perf_counter()
            self.tick = now
            lag = 1e3 * (now - before - TICK)
            if lag >= LAG_MS:
                self.write("lag", ms=round(lag, 1), since=round(before, 4))

    def watchdog(self) -> None:
        dumped_at = 0.0
        stall_from = None
        while self.serving.is_set():
            before = time.perf_counter()
            time.sleep(WATCHDOG_PERIOD)
            now = time.perf_counter()
            late = 1e3 * (now - before - WATCHDOG_PERIOD)
            if late >= 20.0:
                self.write("watchdog_late", ms=round(late, 1))
            age = 1e3 * (now - self.tick)
            if age < STALL_MS:
                if stall_from is not None:
                    self.write("stall_end", ms=round(1e3 * (now - stall_from), 1))
                stall_from = None
                continue
            if stall_from is None:
                stall_from = self.tick
            if now - dumped_at >= 0.05:
                dumped_at = now
                self.write("stall", age_ms=round(age, 1), stacks=stacks())

    def start(self) -> asyncio.Task[None]:
        """The ticker on the running loop and the watchdog thread; ``stop()`` ends both."""
        self.tick = self.serving_from = time.perf_counter()
        task = asyncio.get_running_loop().create_task(self.ticker())
        self.serving.set()
        threading.Thread(target=self.watchdog, name="loop-probe", daemon=True).start()
        self._task = task
        return task

    def stop(self) -> None:
        self.serving.clear()
        self._task.cancel()

    def summary(self) -> None:
        self.write(
            "summary",
            seconds=round(time.perf_counter() - self.started, 1),
            gc_counts=self.gc_counts,
            gc_ms=[round(v, 1) for v in self.gc_ms],
            gc_threshold=list(gc.get_threshold()),
            gc_frozen=gc.get_freeze_count(),
            gc_tracked=len(gc.get_objects()),
            get_experiment_calls=self.full_reads,
        )


def stacks() -> dict[str, list[str]]:
    names = {t.ident: t.name for t in threading.enumerate()}
    out = {}
    for ident, frame in sys._current_frames().items():
        if names.get(ident) == "loop-probe":
            continue
        lines = traceback.format_stack(frame)[-12:]
        out[f"{names.get(ident, '?')}:{ident}"] = [line.strip().replace("\n", " | ") for line in lines]
    return out


def _time_store(probe: Probe) -> None:
    """``stamp`` / ``write``: each commit-stamp reading over ``SLOW_READ_MS``, each write session over
    ``SLOW_WRITE_MS`` (thread, the store method that wrote: the caller's frame)."""
    from services.store import db, stamp

    read = stamp.CommitStamp.read

    def timed_read(self: Any) -> int | None:
        start = time.perf_counter()
        try:
            return read(self)
        finally:
            ms = 1e3 * (time.perf_counter() - start)
            if ms >= SLOW_READ_MS:
                probe.write("stamp", ms=round(ms, 2), since=round(start, 4), thread=threading.current_thread().name)

    write_session = db.Database.write_session

    @contextmanager
    def timed_write(self: Any) -> Iterator[Any]:
        caller = sys._getframe(2).f_code.co_name
        start = time.perf_counter()
        try:
            with write_session(self) as session:
                yield session
        finally:
            ms = 1e3 * (time.perf_counter() - start)
            if ms >= SLOW_WRITE_MS:
                probe.write(
                    "write",
                    ms=round(ms, 2),
                    since=round(start, 4),
                    caller=caller,
                    thread=threading.current_thread().name,
                )

    from services.store.sqlalchemy_store import SqlAlchemyStore

    get_experiment = SqlAlchemyStore.get_experiment

    def timed_get(self: Any, experiment_id: str, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return get_experiment(self, experiment_id, **kwargs)
        finally:
            ms = 1e3 * (time.perf_counter() - start)
            probe.full_reads += 1
            if ms >= SLOW_READ_MS:
                probe.write(
                    "get_experiment", ms=round(ms, 2), since=round(start, 4), thread=threading.current_thread().name
                )

    SqlAlchemyStore.get_experiment = timed_get  # type: ignore[method-assign]
    stamp.CommitStamp.read = timed_read  # type: ignore[method-assign]
    db.Database.write_session = timed_write  # type: ignore[method-assign]


def install() -> Probe:
    probe = Probe(Path(os.environ.get("MOTIONLEARN_LOOP_PROBE", "loop-probe.jsonl")))
    if os.environ.get(SWITCH_ENV):  # an experiment: the GIL's switch interval of the served process
        sys.setswitchinterval(float(os.environ[SWITCH_ENV]))
    probe.write("start", switch_interval=sys.getswitchinterval())
    gc.callbacks.append(probe.on_gc)
    _time_store(probe)
    import atexit

    import uvicorn

    serve = uvicorn.Server.serve

    async def probed_serve(self: Any, sockets: Any = None) -> None:
        probe.start()
        try:
            await serve(self, sockets)
        finally:
            probe.stop()  # the shutdown that follows (Ray's) is not the loop's

    uvicorn.Server.serve = probed_serve  # type: ignore[method-assign]
    atexit.register(probe.summary)
    return probe


if __name__ == "__main__":
    install()
    from services.cli.main import main

    sys.argv[0] = "motionlearn"
    main()
