"""Many runs in one process, their networks trained in the lanes of shared kernels.

Training is 93-99 % of an nn run (``bench.profile_study``), and inside one run the joints'
networks stop at different times: a joint that cannot learn a sample trains alone for up to
I_NN epochs while the others wait, so the SIMD lanes are 35 % used in the 3-DOF dependent and
seeded runs. Here runs go side by side, each in a thread, and every ``train`` call they make goes
to a shared ``nn.TrainingEngine``: one per network rule (``nn.engine.rule_key``: hidden sizes and
the rule's parameters), whatever the run's cell or protocol, so runs of several cells and
protocols whose networks share a shape refill each other's lanes (the jobs' inputs padded to the
widest, which changes no number). The engine gives each call exactly what ``nn.train`` gives
(float64: bit for bit, tested), so every run's result is the one ``execute_run`` gives alone: this
changes the speed, never a number, and a run's seed still comes from the experiment seed and its
index.

``execute_many`` runs a stream of jobs (any experiment, cell and run) in a fixed number of thread
slots: a slot whose run ends takes the next job, so the lanes stay full until the stream's last
runs (``runner.run_study`` feeds one stream per core from a whole study). ``execute_runs`` is the
runs of one cell, all at once.

Scheduling: an engine is advanced only while every live run is blocked in a ``train`` call
(the rest of a run, HAEA and the simulator, is 1-7 % of it), so no engine is touched by two
threads and the lanes hold every run's joints; with several engines, the one with the most calls
waiting goes. Runs of protocols that never train just run in their threads. Threads share one
core: use one process per core (``runner``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from motionlearn.learning import nn
from motionlearn.study.experiment import execute_run, plan
from motionlearn.learning.nn import NetworkState, TrainReport
from motionlearn.learning.nn.engine import call_width, engine_supports, rule_key
from motionlearn.core.results import Cell, ProgressFn, RunResult
from motionlearn.core.spec import ExperimentSpec, MlpNetworkSpec


class SharedTrainer:
    """``train`` for many threads at once (``nn.train``'s signature and results), one engine per network rule.

    ``widths``: per ``rule_key``, the input width its engine's jobs are padded to (the widest call of the
    runs to come: then one engine holds them all); a call wider than its rule's engine gets one more engine.
    """

    def __init__(self, widths: Mapping[tuple, int] | None = None) -> None:
        self.widths = dict(widths or {})
        self.engines: list[nn.TrainingEngine] = []
        self._cv = threading.Condition()
        self._live = 0  # runs that have not finished
        self._unserved = 0  # runs blocked in train() whose call is not done yet
        self._reports: dict[tuple[int, int], TrainReport] = {}  # (engine, ticket) -> report
        self._error: BaseException | None = None
        self.calls = 0
        self.updates: dict[tuple[str, tuple[int, ...]], int] = {}  # pattern updates in the engines, per (tag, hidden)

    def _engine_for(self, state: NetworkState, spec: MlpNetworkSpec) -> int:
        for i, engine in enumerate(self.engines):
            if engine.accepts(spec, state.joints):
                return i
        width = max(call_width(state.joints, spec), self.widths.get(rule_key(spec), 0))
        self.engines.append(nn.TrainingEngine(spec, state.joints, inputs=width))
        return len(self.engines) - 1

    def train(self, state: NetworkState, inputs, upstream, targets, spec: MlpNetworkSpec, tag: str = "") -> TrainReport:
        if not engine_supports(spec):  # trained call by call, as alone
            return nn.train(state, inputs, upstream, targets, spec)
        with self._cv:
            if self._error is not None:
                raise RuntimeError("the shared trainer failed") from self._error
            index = self._engine_for(state, spec)
            key = (index, self.engines[index].submit(state, inputs, upstream, targets, spec=spec))
            self.calls += 1
            self._unserved += 1
            self._cv.notify_all()
            while key not in self._reports:
                if self._error is not None:
                    raise RuntimeError("the shared trainer failed") from self._error
                self._cv.wait()
            report = self._reports.pop(key)
            where = (tag, self.engines[index].hidden)
            self.updates[where] = self.updates.get(where, 0) + int(report.epochs.sum()) * int(np.shape(inputs)[0])
            return report

    def join(self) -> None:
        with self._cv:
            self._live += 1

    def leave(self) -> None:
        with self._cv:
            self._live -= 1
            self._cv.notify_all()

    def drive(self) -> None:
        """Advance an engine whenever every live run waits on one; returns when no run is live."""
        with self._cv:
            while True:
                while self._live and self._unserved < self._live:
                    self._cv.wait()
                if not self._live:
                    return
                waiting = [(engine.waiting, i) for i, engine in enumerate(self.engines) if engine.waiting]
                if not waiting:  # pragma: no cover - an invariant (a run blocked in train() has a call in an engine)
                    raise RuntimeError("SharedTrainer: runs wait but no engine has a call")
                index = max(waiting)[1]
                try:
                    done = self.engines[index].advance()
                except BaseException as exc:  # wake every run with the error rather than hang them
                    self._error = exc
                    self._cv.notify_all()
                    raise
                for ticket, report in done:
                    self._reports[(index, ticket)] = report
                self._unserved -= len(done)
                self._cv.notify_all()

    def stats(self) -> dict[str, int]:
        """engine_calls, engine_lanes, engine_steps (kernel steps), engine_updates (pattern updates: lane use =
        updates / (steps x lanes)), engines."""
        lanes = {engine.W for engine in self.engines} or {0}
        return {
            "engine_calls": self.calls,
            "engine_lanes": max(lanes),
            "engines": len(self.engines),
            "engine_steps": sum(int(e.steps[0]) for e in self.engines),
            "engine_updates": sum(int(e.steps[1]) for e in self.engines),
            "engine_lane_steps": sum(int(e.steps[0]) * e.W for e in self.engines),
        }


def network_widths(jobs: Iterable[Job]) -> dict[tuple, int]:
    """Per ``rule_key``, the widest input of the jobs' networks (``SharedTrainer``'s ``widths``)."""
    widths: dict[tuple, int] = {}
    for job in jobs:
        cfg = job.cell.config
        if engine_supports(cfg.network):
            key = rule_key(cfg.network)
            widths[key] = max(widths.get(key, 0), call_width(cfg.robot.joints, cfg.network))
    return widths


def batch_key(cell: Cell) -> tuple | None:
    """What runs must share to train in one ``execute_many`` stream's engines: their network rule
    (``rule_key``), or None for a network the engine does not train (such runs are batched with their
    own cell's runs only). The service's claim groups queued runs by it (``services.store.claim_mixed``)."""
    network = cell.config.network
    return rule_key(network) if engine_supports(network) else None


@dataclass(frozen=True, eq=False)
class Job:
    """One run to execute: ``execute_run(spec, cell_index, run_index, cells=cells)``; ``tag``: its key in
    the results (default ``(cell_index, run_index)``)."""

    spec: ExperimentSpec
    cell_index: int
    run_index: int
    cells: list[Cell]
    tag: Hashable = None

    @property
    def key(self) -> Hashable:
        return (self.cell_index, self.run_index) if self.tag is None else self.tag

    @property
    def cell(self) -> Cell:
        return self.cells[self.cell_index]


def execute_many(
    jobs: Iterable[Job],
    *,
    slots: int,
    widths: Mapping[tuple, int] | None = None,
    on_run_done: Callable[[Job, RunResult], None] | None = None,
    run_kwargs: Callable[[Job], dict[str, Any]] | None = None,
    errors: dict[Hashable, BaseException] | None = None,
    stats: dict[str, Any] | None = None,
) -> dict[Hashable, RunResult]:
    """``{job.key: execute_run(job...)}`` for every job of the stream ``jobs``, ``slots`` runs at a time.

    ``jobs`` is read as runs end (a generator may pull from a queue shared with other processes).
    ``widths``: ``SharedTrainer``'s (default: none known, each engine as wide as its first call;
    ``network_widths`` of every job of the stream gives one engine per rule). ``run_kwargs(job)``:
    ``execute_run``'s ``progress``, ``checkpoint``, ``save_checkpoint`` for that run. An exception in a
    run is raised once every other run has finished (the first job's); with ``errors`` given it is
    put there instead (job key -> exception) and the other runs' results are returned. ``stats`` (if
    given) receives ``SharedTrainer.stats`` and ``updates``: pattern updates in the engines per
    (protocol, hidden sizes).
    """
    if slots < 1:
        raise ValueError(f"slots must be at least 1, got {slots}")
    shared = SharedTrainer(widths)
    results: dict[Hashable, RunResult] = {}
    failed: dict[Hashable, BaseException] = {}
    order: list[Hashable] = []
    source = iter(jobs)
    pull = threading.Lock()

    def next_job() -> Job | None:
        with pull:
            job = next(source, None)
            if job is not None:
                order.append(job.key)
            return job

    def slot() -> None:
        try:
            while (job := next_job()) is not None:
                protocol = job.spec.protocol

                def train_fn(state, inputs, upstream, targets, spec, protocol=protocol):
                    return shared.train(state, inputs, upstream, targets, spec, tag=protocol)

                try:
                    result = execute_run(
                        job.spec,
                        job.cell_index,
                        job.run_index,
                        cells=job.cells,
                        train_fn=train_fn,
                        **(run_kwargs(job) if run_kwargs else {}),
                    )
                    results[job.key] = result
                    if on_run_done is not None:
                        on_run_done(job, result)
                except BaseException as exc:  # reported after the others finish
                    results.pop(job.key, None)
                    failed[job.key] = exc
        except BaseException as exc:  # pragma: no cover - the stream itself failed
            failed[("stream",)] = exc
        finally:
            shared.leave()

    threads = []
    for i in range(slots):
        shared.join()
        threads.append(threading.Thread(target=slot, name=f"run-slot-{i}", daemon=True))
    for thread in threads:
        thread.start()
    try:
        shared.drive()
    finally:
        for thread in threads:
            thread.join()
    if stats is not None:
        stats.update(shared.stats())
        stats["updates"] = dict(shared.updates)
    if errors is not None:
        errors.update(failed)
    elif failed:
        first = next((k for k in order if k in failed), next(iter(failed)))
        raise failed[first]
    return {k: results[k] for k in order if k in results}


def execute_runs(
    spec: ExperimentSpec,
    cell_index: int,
    run_indices: Sequence[int],
    *,
    cells: list[Cell] | None = None,
    on_run_done: Callable[[int, RunResult], None] | None = None,
    stats: dict[str, int] | None = None,
    progress: Mapping[int, ProgressFn] | None = None,
    checkpoints: Mapping[int, bytes | None] | None = None,
    save_checkpoint: Mapping[int, Callable[[bytes], None]] | None = None,
    errors: dict[int, BaseException] | None = None,
) -> dict[int, RunResult]:
    """``{run_index: execute_run(spec, cell_index, run_index)}``, the runs trained together.

    ``progress``, ``checkpoints``, ``save_checkpoint``: per run index, what ``execute_run`` takes
    for one run (a run resumed from a checkpoint trains beside fresh ones). An exception in a run
    is raised here once every other run has finished; with ``errors`` given it is put there
    instead (run index -> exception) and the other runs' results are returned. ``stats`` (if
    given) receives ``execute_many``'s: ``engine_calls`` (the train calls that went through the shared
    engines), ``engine_lanes``, ``engine_steps`` (kernel steps), ``engine_updates`` (pattern updates:
    lane use = updates / lane steps), ``engine_lane_steps``, ``engines`` and ``updates``.
    """
    cells = cells if cells is not None else plan(spec)
    progress, checkpoints, save_checkpoint = progress or {}, checkpoints or {}, save_checkpoint or {}
    jobs = [Job(spec, cell_index, int(r), cells, tag=int(r)) for r in run_indices]

    def run_kwargs(job: Job) -> dict[str, Any]:
        r = job.run_index
        return {
            "progress": progress.get(r),
            "checkpoint": checkpoints.get(r),
            "save_checkpoint": save_checkpoint.get(r),
        }

    done = None if on_run_done is None else (lambda job, result: on_run_done(job.run_index, result))
    every: dict[str, Any] = {}
    failed: dict[Hashable, BaseException] | None = None if errors is None else {}
    results = execute_many(
        jobs,
        slots=max(1, len(jobs)),
        widths=network_widths(jobs),
        on_run_done=done,
        run_kwargs=run_kwargs,
        errors=failed,
        stats=every,
    )
    if errors is not None and failed:
        errors.update({int(k): exc for k, exc in failed.items() if isinstance(k, int)})
    if stats is not None:
        stats.update(every)
    return {r: results[r] for r in (int(r) for r in run_indices) if r in results}
