"""``motionlearn serve`` / ``api`` freeze the heap of start-up before they serve (services.cli.serving._freeze_heap):
a full collection while serving then walks only what was made since, instead of every object start-up made
(130-290 ms of held GIL in the served process, measured with bench.loop_probe's ``collect``)."""

from __future__ import annotations

import gc

import uvicorn

from services.cli import serving as cli
from services.settings import Settings


def test_uvicorn_runs_with_the_start_up_heap_frozen(monkeypatch):
    seen = {}

    def run(server, *args, **kwargs):  # uvicorn's serving, as it starts
        seen.update(frozen=gc.get_freeze_count(), collectable=len(gc.get_objects()))

    monkeypatch.setattr(uvicorn.Server, "run", run)
    gc.unfreeze()
    gc.collect()  # what earlier tests in this process left to collect is not this test's
    before = len(gc.get_objects())
    garbage = 50_000
    gc.disable()  # the cycles stay until a collection the serving start makes
    try:
        for _ in range(garbage):  # cycles only a collection frees
            cycle: list = []
            cycle.append(cycle)
        del cycle
        cli._run_uvicorn(object(), Settings(), "warning")
    finally:
        gc.enable()
        gc.unfreeze()
    assert 0.9 * before <= seen["frozen"] < before + garbage / 2  # a collection first: the cycles are not kept
    assert seen["collectable"] < 0.01 * seen["frozen"]  # what a full collection still walks
