"""Run a whole experiment on this machine: every (cell, run) across a process pool.

The service runs the same ``execute_run`` on Ray; this is the local path of
``motionlearn run``. Results depend only on the spec, never on the pool size.

``run_study`` (``run_experiment``'s ``batch=0``, and ``motionlearn reproduce --local``'s default):
every run of several experiments in one queue, grouped by network rule, the costliest group first and
the longest cells first inside one (LPT), read by one process per
core; each process keeps ``STREAM_SLOTS`` runs in flight (``batched.execute_many``) and its networks
in one engine per network rule, so runs of every cell and protocol with the same networks refill
each other's lanes until the study's last runs. Each run's numbers are the ones it gets alone.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import sys
import queue as queue_module
import threading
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


def _run_task(
    spec_json: str, cell_index: int, run_index: int, reports: Any = None
) -> tuple[int, int, RunResult, float]:
    """``reports``: a queue that gets ``(cell_index, run_index, progress)`` at each of the run's progress calls."""
    spec, cells = _plan_cached(spec_json)
    start, began = time.perf_counter(), time.time()
    progress = (
        None
        if reports is None
        # with the run's start: the pace leaves out the pool's start-up
        else (
            lambda done, total, info: reports.put(
                (cell_index, run_index, {**_progress_dict(done, total, info), "run_started": began})
            )
        )
    )
    result = execute_run(spec, cell_index, run_index, cells=cells, progress=progress)
    return cell_index, run_index, result, time.perf_counter() - start


def _progress_dict(done: int, total: int, info: dict[str, Any]) -> dict[str, Any]:
    """A progress call as the dict ``motionlearn.study.progress.run_fraction`` reads (the store keeps the same)."""
    return {**info, "done": done, "total": total}


def _run_batch_task(
    spec_json: str, cell_index: int, run_indices: tuple[int, ...], finished: Any = None
) -> tuple[int, dict[int, RunResult], dict[str, Any]]:
    """``finished``: a queue that gets ``(cell_index, run_index)`` as each run ends (progress). Returns the
    results and ``execute_runs``' stats with the batch's ``cpu_seconds``."""
    from motionlearn.study.batched import execute_runs  # start-up time: the batched engine loads numba's kernels

    spec, cells = _plan_cached(spec_json)
    on_run_done = None if finished is None else (lambda run_index, _result: finished.put((cell_index, run_index)))
    stats: dict[str, Any] = {}
    cpu = time.process_time()
    results = execute_runs(spec, cell_index, run_indices, cells=cells, on_run_done=on_run_done, stats=stats)
    stats["cpu_seconds"] = time.process_time() - cpu
    return cell_index, results, stats


def _init_worker() -> None:
    load_plugins()  # a spawned process registers the plug-in protocols of MOTIONLEARN_EXTRA_PROTOCOLS again
    # One process per core: keep each single-threaded so processes do not oversubscribe the cores. Of what a
    # run loads only torch (the torch-batch trainer) is threaded; it reads OMP_NUM_THREADS when first
    # imported, as Ray does for its workers (to a task's CPUs). Importing torch here to set its threads cost
    # every pool process 1.9 s of CPU, and no run of the other trainers imports it.
    if "torch" in sys.modules:  # pragma: no cover (a spawned process has not imported it)
        sys.modules["torch"].set_num_threads(1)
    os.environ["OMP_NUM_THREADS"] = "1"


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
    stats: list[dict[str, Any]] | None = None,
) -> ExperimentOutcome:
    """Execute every run of ``spec`` and summarize. ``workers=1`` runs in this process (with in-run progress).

    ``on_run_progress(cell, run, progress)``: each run's progress as it comes (a dict with ``done``, ``total``
    and the protocol's keys), from this process or the pool's (not from batched runs, which report only their
    ends).

    ``batch`` > 1: each task carries up to that many runs of one cell, trained together in one
    process (``motionlearn.study.batched``: the same results, the networks' SIMD lanes kept full);
    0: ``run_study`` (every run in one queue, each process keeping ``STREAM_SLOTS`` in flight).
    ``stats`` (if given; batched only): each task's ``execute_runs`` / ``execute_many`` stats.
    """
    start = time.perf_counter()
    if batch < 0:
        raise ValueError(f"batch must be 0 (auto) or a positive number of runs, got {batch}")
    if batch == 0:
        return run_study(
            [spec],
            workers=workers,
            stats=stats,
            on_run_done=None if on_run_done is None else lambda _i, done, total: on_run_done(done, total),
        )[0]
    cells = plan(spec)
    tasks = [(c.index, r) for c in cells for r in range(spec.runs)]
    workers = min(workers or default_workers(), len(tasks))
    if batch > 1:
        return _run_batched(spec, cells, workers, batch, on_run_done, start, on_run_progress, stats)
    results: dict[tuple[int, int], RunResult] = {}
    done = 0
    if workers <= 1:
        for cell_index, run_index in tasks:

            def both(d: int, t: int, info: dict[str, Any], c: int = cell_index, r: int = run_index) -> None:
                if progress:
                    progress(d, t, info)
                if on_run_progress:
                    on_run_progress(c, r, _progress_dict(d, t, info))

            results[(cell_index, run_index)] = execute_run(
                spec, cell_index, run_index, cells=cells, progress=both if progress or on_run_progress else None
            )
            done += 1
            if on_run_progress:
                on_run_progress(cell_index, run_index, dict(FINISHED))
            if on_run_done:
                on_run_done(done, len(tasks))
    elif on_run_progress is None:
        spec_json = spec.model_dump_json()
        ctx = multiprocessing.get_context("spawn")  # fork is unsafe once torch/numba threads exist
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool:
            futures = [
                pool.submit(_run_task, spec_json, c, r) for c, r in _longest_first(spec, cells, tasks, lambda task: 1)
            ]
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


def _run_pool_reporting(
    spec: ExperimentSpec,
    cells: list[Cell],
    tasks: list[tuple[int, int]],
    workers: int,
    results: dict[tuple[int, int], RunResult],
    on_run_done: Callable[[int, int], None] | None,
    on_run_progress: RunProgressFn,
) -> None:
    """The pool's runs, each reporting its progress through a manager queue (drained every 0.5 s, so that a
    local run's ETA starts at its first finished target rather than its first finished run)."""
    spec_json = spec.model_dump_json()
    ctx = multiprocessing.get_context("spawn")  # fork is unsafe once torch/numba threads exist
    with (
        ctx.Manager() as manager,
        ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool,
    ):
        reports = manager.Queue()
        pending = {
            pool.submit(_run_task, spec_json, c, r, reports)
            for c, r in _longest_first(spec, cells, tasks, lambda task: 1)
        }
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


def _run_batched(
    spec: ExperimentSpec,
    cells: list[Cell],
    workers: int,
    batch: int,
    on_run_done: Callable[[int, int], None] | None,
    start: float,
    on_run_progress: RunProgressFn | None = None,
    stats: list[dict[str, Any]] | None = None,
) -> ExperimentOutcome:
    chunks = [
        (c.index, tuple(range(first, min(spec.runs, first + batch))))
        for c in cells
        for first in range(0, spec.runs, batch)
    ]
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
            cell_index, by_run, task_stats = _run_batch_task(spec_json, c, runs, _Finished)
            if stats is not None:
                stats.append(task_stats)
            results.update({(cell_index, r): res for r, res in by_run.items()})
    else:
        ctx = multiprocessing.get_context("spawn")
        with (
            ctx.Manager() as manager,
            ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool,
        ):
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
                    cell_index, by_run, task_stats = fut.result()
                    if stats is not None:
                        stats.append(task_stats)
                    results.update({(cell_index, r): res for r, res in by_run.items()})
    summary = summarize(spec, results, cells)
    return ExperimentOutcome(spec, cells, results, summary, time.perf_counter() - start)


STREAM_SLOTS = 16
"""Runs a ``run_study`` process keeps in flight: with 4 lanes and 1-4 joints per call, 16 runs keep an engine's
queue longer than its lanes through the long single-joint calls (the per-cell batches they replace held
ceil(30 / 2) = 15 runs)."""


def _stream_task(specs_json: tuple[str, ...], jobs: Any, finished: Any, slots: int) -> dict[str, Any]:
    """One process of ``run_study``: runs from the shared ``jobs`` queue until it is empty, each result put
    on ``finished`` as ``(spec index, cell, run, result, start, end)`` (seconds since the epoch)."""
    from motionlearn.study.batched import Job, execute_many, network_widths  # start-up time: numba's kernels

    planned = [_plan_cached(text) for text in specs_json]
    widths = network_widths(Job(spec, c.index, 0, cells) for spec, cells in planned for c in cells)
    started: dict[tuple, float] = {}

    def stream():
        while True:
            try:
                i, cell_index, run_index = jobs.get_nowait()
            except queue_module.Empty:
                return
            started[(i, cell_index, run_index)] = time.time()
            spec, cells = planned[i]
            yield Job(spec, cell_index, run_index, cells, tag=(i, cell_index, run_index))

    def done(job: Any, result: RunResult) -> None:
        finished.put((*job.key, result, started[job.key], time.time()))

    stats: dict[str, Any] = {}
    cpu = time.process_time()
    execute_many(stream(), slots=slots, widths=widths, on_run_done=done, stats=stats)
    stats["cpu_seconds"] = time.process_time() - cpu
    return stats


def _by_network(
    planned: list[tuple[ExperimentSpec, list[Cell]]],
    order: list[tuple[int, int, int]],
    costs: dict[tuple[int, int], float],
) -> list[tuple[int, int, int]]:
    """``order`` (longest first) grouped by network rule (``nn.engine.rule_key``; runs that never train: one
    group), the costliest group first: a process's slots then hold runs of one engine, whose lanes stay full,
    and the study's last runs are the cheapest group's (LPT across the groups). Results do not depend on it."""
    from motionlearn.learning.nn.engine import engine_supports, rule_key  # start-up time: numba only for a study

    def group(job: tuple[int, int, int]) -> Any:
        network = planned[job[0]][1][job[1]].config.network
        return rule_key(network) if engine_supports(network) else None

    totals: dict[Any, float] = {}
    for job in order:
        totals[group(job)] = totals.get(group(job), 0.0) + costs[job[:2]]
    rank = {g: n for n, g in enumerate(sorted(totals, key=lambda g: totals[g], reverse=True))}
    return sorted(order, key=lambda job: rank[group(job)])  # stable: longest first inside a group


def run_study(
    specs: list[ExperimentSpec],
    *,
    workers: int | None = None,
    slots: int = STREAM_SLOTS,
    on_run_done: Callable[[int, int, int], None] | None = None,
    on_experiment_done: Callable[[int, ExperimentOutcome], None] | None = None,
    stats: list[dict[str, Any]] | None = None,
) -> list[ExperimentOutcome]:
    """Every run of ``specs`` in one queue (module doc); an outcome per spec, in order.

    ``on_run_done(spec index, its runs done, its runs)`` as runs end; ``on_experiment_done(spec index,
    outcome)`` as an experiment's last run ends (its ``wall_seconds``: its first run's start to its last
    run's end). ``stats`` (if given) receives each process's ``execute_many`` stats and ``cpu_seconds``.
    ``workers=1`` runs in this process. An exception in a run is raised once the others have finished.
    """
    planned = [(spec, plan(spec)) for spec in specs]
    costs = {
        (i, c.index): cell_estimate(get_protocol(spec.protocol), c).seconds
        for i, (spec, cells) in enumerate(planned)
        for c in cells
    }
    order = sorted(
        ((i, c.index, r) for i, (spec, cells) in enumerate(planned) for c in cells for r in range(spec.runs)),
        key=lambda job: costs[job[:2]],
        reverse=True,
    )  # LPT over the whole study (stable: run order)
    order = _by_network(planned, order, costs)
    totals = [len(cells) * spec.runs for spec, cells in planned]
    results: list[dict[tuple[int, int], RunResult]] = [{} for _ in planned]
    spans: list[list[float]] = [[float("inf"), float("-inf")] for _ in planned]
    outcomes: dict[int, ExperimentOutcome] = {}
    specs_json = tuple(spec.model_dump_json() for spec, _ in planned)
    workers = max(1, min(workers or default_workers(), len(order) or 1))

    def arrived(i: int, cell_index: int, run_index: int, result: RunResult, t0: float, t1: float) -> None:
        results[i][(cell_index, run_index)] = result
        spans[i] = [min(spans[i][0], t0), max(spans[i][1], t1)]
        if on_run_done is not None:
            on_run_done(i, len(results[i]), totals[i])
        if len(results[i]) == totals[i]:
            spec, cells = planned[i]
            outcomes[i] = ExperimentOutcome(
                spec, cells, results[i], summarize(spec, results[i], cells), spans[i][1] - spans[i][0]
            )
            if on_experiment_done is not None:
                on_experiment_done(i, outcomes[i])

    lock = threading.Lock()

    class _Put:  # the finished queue's put() in this process (called from the runs' threads)
        @staticmethod
        def put(item: tuple) -> None:
            with lock:
                arrived(*item)

    if workers <= 1:
        local: queue_module.Queue = queue_module.Queue()
        for job in order:
            local.put(job)
        one = _stream_task(specs_json, local, _Put, slots)
        if stats is not None:
            stats.append(one)
    else:
        ctx = multiprocessing.get_context("spawn")
        with (
            ctx.Manager() as manager,
            ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool,
        ):
            jobs, finished = manager.Queue(), manager.Queue()
            for job in order:
                jobs.put(job)
            pending = {pool.submit(_stream_task, specs_json, jobs, finished, slots) for _ in range(workers)}
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                while True:
                    try:
                        item = finished.get_nowait()
                    except queue_module.Empty:
                        break
                    arrived(*item)
                for fut in done:
                    one = fut.result()
                    if stats is not None:
                        stats.append(one)
            while True:  # what the last processes put before they returned
                try:
                    arrived(*finished.get_nowait())
                except queue_module.Empty:
                    break
    return [outcomes[i] for i in range(len(planned))]
