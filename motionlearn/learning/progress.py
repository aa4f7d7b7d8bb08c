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


def training_work(
    records: Iterable[Mapping[str, Any]],
    *,
    ts: int,
    new_left: int,
    queue: int,
    queue_left: int,
    joints: int,
    max_iterations: int,
) -> TrainingWork:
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
    worst_rate = 2.0 * max_iterations * joints  # a failing call and its retraining, per sample of the set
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
