"""Several runs of one cell in one process, their networks trained in one kernel's lanes.

Training is 93-99 % of an nn run (``bench.profile_study``), and inside one run the joints'
networks stop at different times: a joint that cannot learn a sample trains alone for up to
I_NN epochs while the others wait, so the SIMD lanes are 35 % used in the 3-DOF dependent and
seeded runs. Here R runs of a cell go side by side, each in a thread, and every ``train`` call
they make goes to one ``nn.TrainingEngine``, which keeps its lanes full with the joints of
other runs' calls. The engine gives each call exactly what ``nn.train`` gives (float64: bit
for bit, tested), so every run's result is the one ``execute_run`` gives alone: this changes the
speed, never a number, and a run's seed still comes from the experiment seed and its index.

Scheduling: the engine is advanced only while every live run is blocked in a ``train`` call
(the rest of a run, HAEA and the simulator, is 1-7 % of it), so the engine is never touched by
two threads and its lanes hold every run's joints. Runs of protocols that never train just run
in their threads. Threads share one core: use one process per core (``runner``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence

from motionlearn.learning import nn
from motionlearn.learning.nn import NetworkState, TrainReport
from motionlearn.study.experiment import execute_run, plan
from motionlearn.core.results import Cell, ProgressFn, RunResult
from motionlearn.core.spec import ExperimentSpec, NetworkSpec


class SharedTrainer:
    """``train`` for many threads at once (``nn.train``'s signature and results)."""

    def __init__(self, spec: NetworkSpec, joints: int) -> None:
        self.engine = nn.TrainingEngine(spec, joints)
        self._cv = threading.Condition()
        self._live = 0  # runs that have not finished
        self._unserved = 0  # runs blocked in train() whose call is not done yet
        self._reports: dict[int, TrainReport] = {}
        self._error: BaseException | None = None
        self.calls = 0

    def train(self, state: NetworkState, inputs, upstream, targets, spec: NetworkSpec) -> TrainReport:
        if spec != self.engine.spec or state.joints != self.engine.joints:  # not this cell's rule: train alone
            return nn.train(state, inputs, upstream, targets, spec)
        with self._cv:
            if self._error is not None:
                raise RuntimeError("the shared trainer failed") from self._error
            ticket = self.engine.submit(state, inputs, upstream, targets)
            self.calls += self.engine.supported
            self._unserved += 1
            self._cv.notify_all()
            while ticket not in self._reports:
                if self._error is not None:
                    raise RuntimeError("the shared trainer failed") from self._error
                self._cv.wait()
            return self._reports.pop(ticket)

    def join(self) -> None:
        with self._cv:
            self._live += 1

    def leave(self) -> None:
        with self._cv:
            self._live -= 1
            self._cv.notify_all()

    def drive(self) -> None:
        """Advance the engine whenever every live run waits on it; returns when no run is live."""
        with self._cv:
            while True:
                while self._live and self._unserved < self._live:
                    self._cv.wait()
                if not self._live:
                    return
                try:
                    done = self.engine.advance()
                except BaseException as exc:  # wake every run with the error rather than hang them
                    self._error = exc
                    self._cv.notify_all()
                    raise
                for ticket, report in done:
                    self._reports[ticket] = report
                self._unserved -= len(done)
                self._cv.notify_all()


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
    given) receives ``engine_calls``: the train calls that went through the shared engine, and
    its ``engine_lanes``, ``engine_steps`` (kernel steps) and ``engine_updates`` (pattern updates:
    lane use = updates / (steps x lanes)).
    """
    cells = cells if cells is not None else plan(spec)
    cfg = cells[cell_index].config
    shared = SharedTrainer(cfg.network, cfg.robot.joints)
    results: dict[int, RunResult] = {}
    failed: dict[int, BaseException] = {}
    progress, checkpoints, save_checkpoint = progress or {}, checkpoints or {}, save_checkpoint or {}

    def one(run_index: int) -> None:
        try:
            result = execute_run(spec, cell_index, run_index, cells=cells, train_fn=shared.train,
                                 progress=progress.get(run_index), checkpoint=checkpoints.get(run_index),
                                 save_checkpoint=save_checkpoint.get(run_index))
            results[run_index] = result
            if on_run_done is not None:
                on_run_done(run_index, result)
        except BaseException as exc:  # reported after the others finish
            results.pop(run_index, None)
            failed[run_index] = exc
        finally:
            shared.leave()

    threads = []
    for run_index in run_indices:
        shared.join()
        threads.append(threading.Thread(target=one, args=(run_index,), name=f"run-{cell_index}-{run_index}",
                                        daemon=True))
    for thread in threads:
        thread.start()
    try:
        shared.drive()
    finally:
        for thread in threads:
            thread.join()
    if stats is not None:
        stats["engine_calls"] = shared.calls
        stats["engine_lanes"] = shared.engine.W
        stats["engine_steps"], stats["engine_updates"] = (int(v) for v in shared.engine.steps)
    if errors is not None:
        errors.update(failed)
    elif failed:
        raise failed[min(failed)]
    return {r: results[r] for r in run_indices if r in results}
