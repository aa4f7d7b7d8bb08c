"""How far one training run is, as a share of its work rather than of its targets (the progress ETA reads it).

A training run's targets are not equal work. Target t trains every joint's network on the whole set, so its
cost grows with the set; a call that fails runs all I_NN epochs and is followed by a retraining; and the
queued targets, which come last, are the ones that failed once. Counting targets, the last minutes of a
run look like its last few percent (on the faithful nn-seeded study the ETA said "in a minute" for 38
minutes). This module counts **pattern presentations** instead: one joint's network shown one sample once.

- **Done** is exact: for every processed target, the epochs of each joint's training call times the set it
  trained on, plus the retraining of a failed sample (``epochs`` and ``retrain_epochs`` of its record; the
  set was ``ts_size`` after an accepted sample, ``ts_size + 1`` before a failed one was removed).
- **To go** is an estimate from the run's own history, refreshed after every target:
  - each new target still to draw costs the presentations per set sample that the new targets so far
    cost (``rate_new``) times the set it will meet: the current set plus the accepted share ``a`` of the
    new targets before it;
  - each retry still to come costs the presentations per set sample of the retries so far
    (``rate_retry``) times the set at the end. Before the first retry (the queue is popped only once every
    new target is drawn) it is taken to cost what the failed new targets cost per sample, and with none of
    those, the worst case: ``2 * I_NN`` epochs per joint (the call and its retraining);
  - the retries still to come: while anything is queued, the queue is taken to fill its limit: the
    queue now plus the ``TS_RQ - queued_total`` queueings left, times ``min(1, pool)`` where the pool is
    the queue now plus the new targets' failures to come, ``(1 - a) * k``. The queue cycles its hardest
    targets: in the two runs ``python -m bench.eta`` looked into (nn-dependent run 0 at 2 and 3 DOF,
    float32-fma) the limit filled, 8 % and 0 % of the retries were accepted against 88 % and 83 % of the
    new targets, and the retries did about 90 % of the presentations. Over the ablation's ten default
    runs (reports/2026-12-24-ablation) queued_total averaged 43 of 75 at 2 DOF and 81 of 100 at 3 DOF, so
    the estimate to go errs long where the queue empties first. An estimate from the retries' own
    acceptance so far was worse: the easy retries come through first, and the share read from them
    collapses the estimate until the hard ones have failed many times.

With nothing left to draw and an empty queue the share is exactly 1. It is an estimate of work, not of
time: the search is left out (it is 1-7 % of an nn run, docs/benchmarks.md).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class TrainingWork:
    done: float
    """Pattern presentations so far (exact)."""
    total: float
    """``done`` + the estimate of the presentations still to go."""

    @property
    def fraction(self) -> float:
        return 1.0 if self.total <= 0 else min(1.0, self.done / self.total)


def presentations(record: Mapping[str, Any]) -> tuple[float, float]:
    """(presentations, set size trained on) of one processed target's record (its call and any retraining)."""
    ts_after = float(record.get("ts_size", 0))
    failed = "retrain_epochs" in record
    trained_on = ts_after + 1.0 if failed else ts_after
    work = float(sum(record.get("epochs", ()))) * trained_on
    if failed:
        work += float(sum(record["retrain_epochs"])) * ts_after
    return work, trained_on


def training_work(records: Iterable[Mapping[str, Any]], *, ts: int, new_left: int, queue: int, queue_left: int,
                  joints: int, max_iterations: int) -> TrainingWork:
    """The run's work done and its estimated total (the module's docstring says how).

    ``records``: the processed targets' records in order (``TrainingProcess.trained_records``); ``ts``: the
    set's size now; ``new_left``: new targets still to draw; ``queue``: targets waiting in the queue;
    ``queue_left``: queueings the limit still allows (``TS_RQ - queued_total``).
    """
    done = 0.0
    new_work = new_samples = retry_work = retry_samples = failed_work = failed_samples = 0.0
    new_count = new_accepted = 0
    for record in records:
        work, trained_on = presentations(record)
        done += work
        accepted = "retrain_epochs" not in record
        if record.get("source") == "queue":
            retry_work, retry_samples = retry_work + work, retry_samples + trained_on
        else:
            new_work, new_samples = new_work + work, new_samples + trained_on
            new_count, new_accepted = new_count + 1, new_accepted + accepted
            if not accepted:
                failed_work, failed_samples = failed_work + work, failed_samples + trained_on
    worst_rate = 2.0 * max_iterations * joints   # a failing call and its retraining, per sample of the set
    rate_new = new_work / new_samples if new_samples > 0 else worst_rate
    if retry_samples > 0:
        rate_retry = retry_work / retry_samples
    else:
        rate_retry = failed_work / failed_samples if failed_samples > 0 else worst_rate
    a = new_accepted / new_count if new_count else 1.0

    k = max(0, int(new_left))
    to_go = rate_new * (k * ts + a * k * (k - 1) / 2.0 + k)  # the j-th (0-based) meets ts + a*j samples, + its own
    ts_end = ts + a * k
    pool = max(0, int(queue)) + (1.0 - a) * k
    retries = (max(0, int(queue)) + max(0, int(queue_left))) * min(1.0, pool)
    to_go += rate_retry * retries * (ts_end + 1.0)
    return TrainingWork(done=done, total=done + to_go)


PROGRESS_WORDS = {"ts": "training set", "queue": "retraining queue"}
"""The training progress keys (``run_training``'s ``progress``) in words, in this order."""


def progress_words(info: Mapping[str, Any]) -> str:
    """``training set 6, retraining queue 0, work 12%`` from a progress dict's keys other than done / total
    (``work_done`` / ``work_total`` as a share; any other key as it is)."""
    rest = dict(info)
    parts = [f"{words} {rest.pop(k)}" for k, words in PROGRESS_WORDS.items() if k in rest]
    done, total = rest.pop("work_done", None), rest.pop("work_total", None)
    if isinstance(done, (int, float)) and isinstance(total, (int, float)) and total > 0:
        parts.append(f"work {min(1.0, done / total):.0%}")
    parts += [f"{str(k).replace('_', ' ')} {v}" for k, v in rest.items()]
    return ", ".join(parts)


def run_fraction(progress: Mapping[str, Any]) -> float:
    """The share of one running run's work done, from its progress, in [0, 1]: its work where the protocol
    reports it (training: pattern presentations, ``training_work``), else its targets, else its own done /
    total (the store's running share and the local run's ETA both read it)."""
    for done, total in (("work_done", "work_total"), ("targets_done", "targets_total"), ("done", "total")):
        d, t = progress.get(done), progress.get(total)
        if isinstance(d, (int, float)) and isinstance(t, (int, float)) and t > 0:
            return min(1.0, max(0.0, float(d) / float(t)))
    return 0.0


def seconds_to_go(elapsed: float, fraction: float) -> float | None:
    """The time still to go at the pace so far (``elapsed`` for ``fraction`` of the work): None before any work
    is done, 0 once it is all done (the service's ETA is ``started_at`` + ``elapsed / fraction``, the same pace)."""
    if not fraction > 0 or elapsed <= 0:
        return None
    return max(0.0, elapsed / min(1.0, fraction) - elapsed)


class ExperimentProgress:
    """A local experiment's share of work and time to go, from each run's progress as it comes (the first
    finished target already gives one): a run weighs ``weights[cell]`` (its cell's cost of a run, e.g.
    ``budget.cell_estimate``; 1 each when not given), its share is ``run_fraction`` of its last progress, 1
    once it ended."""

    def __init__(self, cells: Mapping[int, int], weights: Mapping[int, float] | None = None,
                 started: float | None = None):
        """``cells``: each cell's number of runs; ``started``: the experiment's start (``time.time()``), until a
        run's progress says when it started (``run_started``: the pace then leaves out a pool's start-up)."""
        self.started = time.time() if started is None else started
        self.run_started: float | None = None
        self.weights = {c: float((weights or {}).get(c) or 1.0) for c in cells}
        if any(w <= 0 for w in self.weights.values()):
            self.weights = {c: 1.0 for c in cells}
        self.total = sum(self.weights[c] * n for c, n in cells.items()) or 1.0
        self.shares: dict[tuple[int, int], float] = {}
        self.runs_total = sum(cells.values())
        self.runs_done = 0
        self.finished: set[tuple[int, int]] = set()

    def update(self, cell: int, run: int, progress: Mapping[str, Any]) -> None:
        """A run's progress (``runner``'s ``on_run_progress``: ``{"finished": True}`` once it ended)."""
        began = progress.get("run_started")
        if isinstance(began, (int, float)) and (self.run_started is None or began < self.run_started):
            self.run_started = float(began)
        if progress.get("finished"):
            self.done(cell, run)
        elif (cell, run) not in self.finished:
            self.shares[(cell, run)] = run_fraction(progress)

    def done(self, cell: int, run: int) -> None:
        self.finished.add((cell, run))
        self.runs_done = len(self.finished)
        self.shares[(cell, run)] = 1.0

    @property
    def fraction(self) -> float:
        return min(1.0, sum(self.weights.get(c, 1.0) * s for (c, _), s in self.shares.items()) / self.total)

    def parts(self, now: float) -> list[tuple[str, int]]:
        """The words of ``words`` as (text, priority) for ``tables.fit_line``: the time to go first to stay."""
        to_go = seconds_to_go(now - (self.run_started or self.started), self.fraction)
        return [(f"{self.runs_done}/{self.runs_total} runs", 1), (f"{self.fraction:.0%} of the work", 2),
                *(((f"about {duration_words(to_go)} to go", 3),) if to_go is not None else ())]

    def words(self, now: float) -> str:
        """``3/8 runs, 41% of the work, about 2 min 10 s to go`` at ``now`` (``time.time()``; no time to go before
        any work is done)."""
        return ", ".join(text for text, _ in self.parts(now))


def duration_words(seconds: float) -> str:
    """``2 h 05 min``, ``4 min 10 s``, ``12 s``."""
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours} h {minutes:02d} min"
    return f"{minutes} min {secs} s" if minutes else f"{secs} s"
