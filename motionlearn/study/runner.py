"""Run a whole experiment on this machine: every (cell, run) across a process pool.

The service runs the same ``execute_run`` on Ray; this is the local path of
``motionlearn run``. Results depend only on the spec, never on the pool size.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, as_completed, wait
from dataclasses import dataclass
from typing import Any, Callable

from motionlearn.study.estimate import cell_estimate
from motionlearn.study.experiment import execute_run, plan, summarize
from motionlearn.study.protocols.registry import get_protocol, load_plugins
from motionlearn.core.results import Cell, ProgressFn, RunResult
from motionlearn.core.spec import ExperimentSpec


RunProgressFn = Callable[[int, int, dict[str, Any]], None]
"""on_run_progress(cell, run, progress): one run's progress as it comes; ``FINISHED`` once it has ended."""
FINISHED = {"finished": True}


@dataclass
class ExperimentOutcome:
    spec: ExperimentSpec
    cells: list[Cell]
    results: dict[tuple[int, int], RunResult]
    summary: dict
    wall_seconds: float


@functools.lru_cache(maxsize=8)
def _plan_cached(spec_json: str) -> tuple[ExperimentSpec, list[Cell]]:
    spec = ExperimentSpec.model_validate_json(spec_json)
    return spec, plan(spec)


def _run_task(spec_json: str, cell_index: int, run_index: int,
              reports: Any = None) -> tuple[int, int, RunResult, float]:
    """``reports``: a queue that gets ``(cell_index, run_index, progress)`` at each of the run's progress calls."""
    spec, cells = _plan_cached(spec_json)
    start, began = time.perf_counter(), time.time()
    progress = None if reports is None else (  # with the run's start: the pace leaves out the pool's start-up
        lambda done, total, info: reports.put((cell_index, run_index,
                                               {**_progress_dict(done, total, info), "run_started": began})))
    result = execute_run(spec, cell_index, run_index, cells=cells, progress=progress)
    return cell_index, run_index, result, time.perf_counter() - start


def _progress_dict(done: int, total: int, info: dict[str, Any]) -> dict[str, Any]:
    """A progress call as the dict ``training_progress.run_fraction`` reads (the store keeps the same)."""
    return {**info, "done": done, "total": total}


def _run_batch_task(spec_json: str, cell_index: int, run_indices: tuple[int, ...],
                    finished: Any = None) -> tuple[int, dict[int, RunResult]]:
    """``finished``: a queue that gets ``(cell_index, run_index)`` as each run ends (progress)."""
    from motionlearn.study.batched import execute_runs  # start-up time: the batched engine loads numba's kernels

    spec, cells = _plan_cached(spec_json)
    on_run_done = None if finished is None else (lambda run_index, _result: finished.put((cell_index, run_index)))
    return cell_index, execute_runs(spec, cell_index, run_indices, cells=cells, on_run_done=on_run_done)


def _init_worker() -> None:
    load_plugins()  # a spawned process registers the plug-in protocols of MOTIONLEARN_EXTRA_PROTOCOLS again
    # One process per core: keep each single-threaded so processes do not oversubscribe the cores.
    try:
        import torch  # start-up time: torch only in the pool's processes

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def run_experiment(
    spec: ExperimentSpec,
    *,
    workers: int | None = None,
    on_run_done: Callable[[int, int], None] | None = None,
    progress: ProgressFn | None = None,
    batch: int = 1,
    on_run_progress: RunProgressFn | None = None,
) -> ExperimentOutcome:
    """Execute every run of ``spec`` and summarize. ``workers=1`` runs in this process (with in-run progress).

    ``on_run_progress(cell, run, progress)``: each run's progress as it comes (a dict with ``done``, ``total``
    and the protocol's keys), from this process or the pool's (not from batched runs, which report only their
    ends).

    ``batch`` > 1: each task carries up to that many runs of one cell, trained together in one
    process (``motionlearn.study.batched``: the same results, the networks' SIMD lanes kept full);
    0 picks ceil(runs / workers), so that each process gets one batch per cell.
    """
    start = time.perf_counter()
    cells = plan(spec)
    tasks = [(c.index, r) for c in cells for r in range(spec.runs)]
    workers = min(workers or default_workers(), len(tasks))
    if batch < 0:
        raise ValueError(f"batch must be 0 (auto) or a positive number of runs, got {batch}")
    if batch == 0:
        batch = -(-spec.runs // max(1, workers))
    if batch > 1:
        return _run_batched(spec, cells, workers, batch, on_run_done, start, on_run_progress)
    results: dict[tuple[int, int], RunResult] = {}
    done = 0
    if workers <= 1:
        for cell_index, run_index in tasks:
            def both(d: int, t: int, info: dict[str, Any], c: int = cell_index, r: int = run_index) -> None:
                if progress:
                    progress(d, t, info)
                if on_run_progress:
                    on_run_progress(c, r, _progress_dict(d, t, info))

            results[(cell_index, run_index)] = execute_run(spec, cell_index, run_index, cells=cells,
                                                           progress=both if progress or on_run_progress else None)
            done += 1
            if on_run_progress:
                on_run_progress(cell_index, run_index, dict(FINISHED))
            if on_run_done:
                on_run_done(done, len(tasks))
    elif on_run_progress is None:
        spec_json = spec.model_dump_json()
        ctx = multiprocessing.get_context("spawn")  # fork is unsafe once torch/numba threads exist
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool:
            futures = [pool.submit(_run_task, spec_json, c, r)
                       for c, r in _longest_first(spec, cells, tasks, lambda task: 1)]
            for fut in as_completed(futures):
                cell_index, run_index, result, _ = fut.result()
                results[(cell_index, run_index)] = result
                done += 1
                if on_run_done:
                    on_run_done(done, len(tasks))
    else:
        _run_pool_reporting(spec, cells, tasks, workers, results, on_run_done, on_run_progress)
    summary = summarize(spec, results, cells)
    return ExperimentOutcome(spec, cells, results, summary, time.perf_counter() - start)


def _run_pool_reporting(spec: ExperimentSpec, cells: list[Cell], tasks: list[tuple[int, int]], workers: int,
                        results: dict[tuple[int, int], RunResult], on_run_done: Callable[[int, int], None] | None,
                        on_run_progress: RunProgressFn) -> None:
    """The pool's runs, each reporting its progress through a manager queue (drained every 0.5 s, so that a
    local run's ETA starts at its first finished target rather than its first finished run)."""
    spec_json = spec.model_dump_json()
    ctx = multiprocessing.get_context("spawn")  # fork is unsafe once torch/numba threads exist
    with ctx.Manager() as manager, ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                                       initializer=_init_worker) as pool:
        reports = manager.Queue()
        pending = {pool.submit(_run_task, spec_json, c, r, reports)
                   for c, r in _longest_first(spec, cells, tasks, lambda task: 1)}
        done = 0
        while pending:
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            while not reports.empty():
                on_run_progress(*reports.get())
            for fut in finished:
                cell_index, run_index, result, _ = fut.result()
                results[(cell_index, run_index)] = result
                done += 1
                on_run_progress(cell_index, run_index, dict(FINISHED))
                if on_run_done:
                    on_run_done(done, len(tasks))


def _longest_first(spec: ExperimentSpec, cells: list[Cell], items: list, size: Callable[[Any], int]) -> list:
    """``items`` (cell index first) ordered by their worst-case cost (``budget``), longest first: the
    pool's last tasks are then short ones, so that its processes end together instead of one core
    idling through a long cell's tail (LPT scheduling). Results do not depend on the order."""
    protocol = get_protocol(spec.protocol)
    cost = {c.index: cell_estimate(protocol, c).seconds for c in cells}
    return sorted(items, key=lambda item: cost[item[0]] * size(item), reverse=True)


def _run_batched(spec: ExperimentSpec, cells: list[Cell], workers: int, batch: int,
                 on_run_done: Callable[[int, int], None] | None, start: float,
                 on_run_progress: RunProgressFn | None = None) -> ExperimentOutcome:
    chunks = [(c.index, tuple(range(first, min(spec.runs, first + batch))))
              for c in cells for first in range(0, spec.runs, batch)]
    chunks = _longest_first(spec, cells, chunks, lambda chunk: len(chunk[1]))
    total = len(cells) * spec.runs
    results: dict[tuple[int, int], RunResult] = {}
    spec_json = spec.model_dump_json()
    workers = min(workers, len(chunks))
    if workers <= 1:
        ended = []

        class _Finished:  # the queue's put() in this process: report each run as it ends
            @staticmethod
            def put(item: tuple[int, int]) -> None:
                ended.append(item)
                if on_run_progress:
                    on_run_progress(*item, dict(FINISHED))
                if on_run_done:
                    on_run_done(len(ended), total)

        for c, runs in chunks:
            cell_index, by_run = _run_batch_task(spec_json, c, runs, _Finished)
            results.update({(cell_index, r): res for r, res in by_run.items()})
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Manager() as manager, ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                                           initializer=_init_worker) as pool:
            finished = manager.Queue()  # runs end one by one inside a batch: the bar follows them
            pending = {pool.submit(_run_batch_task, spec_json, c, runs, finished) for c, runs in chunks}
            ended = 0
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                while not finished.empty():
                    item = finished.get()
                    ended += 1
                    if on_run_progress:
                        on_run_progress(*item, dict(FINISHED))
                    if on_run_done:
                        on_run_done(ended, total)
                for fut in done:
                    cell_index, by_run = fut.result()
                    results.update({(cell_index, r): res for r, res in by_run.items()})
    summary = summarize(spec, results, cells)
    return ExperimentOutcome(spec, cells, results, summary, time.perf_counter() - start)
