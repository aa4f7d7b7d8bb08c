"""The queue's side of the SQL store (``SqlAlchemyStore`` inherits it): claims, heartbeats, checkpoints, a
run's end (its result, a failure, a hand-back), expired leases, and the experiment's bookkeeping after runs
change (``_settle``, ``_bump``). Every method is one transaction on ``self.db`` (``write_session``: the file's
write lock first, so each read-modify-write is atomic); each write on a run is fenced by its lease
(``_held``: this owner, this attempt, still running), so a stale worker changes nothing.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from datetime import datetime, timedelta
from typing import Any, cast

from sqlalchemy import func, select, update
from sqlalchemy.engine import CursorResult, Result
from sqlalchemy.orm import Session

from motionlearn.core.results import RunResult
from motionlearn.core.spec import ExperimentSpec
from services.store import claim_mixed
from services.store.abstract_store import (
    CANCELLED,
    FAILED,
    QUEUED,
    RUNNING,
    SUCCEEDED,
    TERMINAL,
    ClaimedRun,
    StaleLease,
    default_artifact_format,
)
from services.store.db import Database
from services.store.dbmodels import Artifact, Experiment, Run, RunResultRow
from services.store.rows import IN_CHUNK as _IN_CHUNK
from services.store.rows import NO_SYNC as _NO_SYNC
from services.store.rows import chunks as _chunks
from services.store.rows import now as _now
from services.store.rows import stored_spec as _spec

MAX_ERROR_CHARS = 20_000
"""Error texts are cut to their tail beyond this (the traceback's end is the useful part)."""


def _error(text: str) -> str:
    return text if len(text) <= MAX_ERROR_CHARS else "...\n" + text[-MAX_ERROR_CHARS:]


def _held(claim: ClaimedRun) -> tuple[Any, ...]:
    """The fence: the run is still running this very attempt for this owner."""
    return (Run.id == claim.run_id, Run.status == RUNNING, Run.owner == claim.owner, Run.attempt == claim.attempt)


def _stale(claim: ClaimedRun) -> StaleLease:
    return StaleLease(f"run {claim.run_id}: attempt {claim.attempt} of {claim.owner} no longer holds the lease")


PROGRESS_NOTE = "it had saved a checkpoint, so this attempt is not counted"


def _made_progress(run: Any) -> bool:
    """The attempt stored a checkpoint: it got further than where it started (a resumed attempt only
    saves after finishing one more step), so losing it does not use up an attempt. A run that fails
    at the same step every time saves nothing new and still runs out of attempts."""
    return run.checkpoint_attempt is not None and run.checkpoint_attempt == run.attempt


def _cursor(result: Result[Any]) -> CursorResult[Any]:
    """An UPDATE's result, whose ``rowcount`` tells whether the fenced row was still held."""
    return cast("CursorResult[Any]", result)


class QueueOps:
    """The queue's methods of ``SqlAlchemyStore`` (``AbstractStore``'s documents each)."""

    db: Database

    def claim_run(self, owner: str, lease_seconds: float) -> ClaimedRun | None:
        claims = self.claim_runs(owner, lease_seconds, 1)
        return claims[0] if claims else None

    def claim_runs(
        self,
        owner: str,
        lease_seconds: float,
        limit: int,
        *,
        experiment_id: str | None = None,
        cell_index: int | None = None,
        split: int | None = None,
    ) -> list[ClaimedRun]:
        if limit < 1:
            raise ValueError(f"limit must be at least 1, got {limit}")
        if split is not None and split < 1:
            raise ValueError(f"split must be at least 1, got {split}")
        now = _now()
        with self.db.write_session() as s:
            self._requeue_expired(s, now)
            only = ([Run.experiment_id == experiment_id] if experiment_id is not None else []) + (
                [Run.cell_index == cell_index] if cell_index is not None else []
            )
            runnable = (Run.status == QUEUED, Run.not_before <= now)
            head, claimed, lease_expires_at = claim_mixed.claim_oldest(s, (*runnable, *only), owner, lease_seconds, now)
            if head is None:
                return []
            spec_data, status = s.execute(
                select(Experiment.spec, Experiment.status).where(Experiment.id == head.experiment_id)
            ).one()
            spec = _spec(spec_data)
            if split is not None:
                limit = min(limit, -(-spec.runs // split))
            rows = [head]
            if limit > 1:
                mates = (
                    select(Run.id)
                    .where(*runnable, Run.experiment_id == head.experiment_id, Run.cell_index == head.cell_index)
                    .order_by(Run.run_index)
                    .limit(limit - 1)
                )
                rows += s.execute(
                    update(Run)
                    .where(Run.id.in_(mates))
                    .values(**claimed)
                    .returning(*claim_mixed.COLUMNS)
                    .execution_options(**_NO_SYNC)
                ).all()
            self._bump(s, head.experiment_id, now, **({"status": RUNNING} if status == QUEUED else {}))
            return [
                ClaimedRun(
                    run_id=row.id,
                    experiment_id=row.experiment_id,
                    spec=spec,
                    cell_index=row.cell_index,
                    run_index=row.run_index,
                    owner=owner,
                    attempt=row.attempt,
                    lease_expires_at=lease_expires_at,
                    checkpoint=row.checkpoint,
                )
                for row in sorted(rows, key=lambda r: r.run_index)
            ]

    def claim_compatible(
        self,
        owner: str,
        lease_seconds: float,
        limit: int,
        compatible: Callable[[ExperimentSpec, int], Hashable | None],
        *,
        split: int | None = None,
    ) -> list[ClaimedRun]:
        return claim_mixed.claim_compatible(self, owner, lease_seconds, limit, compatible, split=split)

    def heartbeat(self, claim: ClaimedRun, lease_seconds: float, progress: dict[str, Any] | None = None) -> bool:
        return self.heartbeats([(claim, progress)], lease_seconds)[0]

    def heartbeats(self, beats: Sequence[tuple[ClaimedRun, dict[str, Any] | None]], lease_seconds: float) -> list[bool]:
        """Every beat in one transaction; an experiment whose runs' progress changed is bumped once."""
        if not beats:
            return []
        now = _now()
        expires = now + timedelta(seconds=lease_seconds)
        alive: list[bool] = []
        changed_experiments: list[str] = []
        with self.db.write_session() as s:
            for claim, progress in beats:
                current = s.scalar(select(Run.progress).where(*_held(claim)))
                if current is None:
                    alive.append(False)
                    continue
                values: dict[str, Any] = {"lease_expires_at": expires}
                if progress is not None and dict(progress) != current:
                    values["progress"] = dict(progress)
                    if claim.experiment_id not in changed_experiments:
                        changed_experiments.append(claim.experiment_id)
                s.execute(update(Run).where(*_held(claim)).values(**values).execution_options(**_NO_SYNC))
                alive.append(True)
            for experiment_id in changed_experiments:
                self._bump(s, experiment_id, now)
        return alive

    def save_checkpoint(self, claim: ClaimedRun, data: bytes) -> None:
        with self.db.write_session() as s:
            done = _cursor(
                s.execute(
                    update(Run)
                    .where(*_held(claim))
                    .values(checkpoint=bytes(data), checkpoint_attempt=claim.attempt)
                    .execution_options(**_NO_SYNC)
                )
            )
            if done.rowcount != 1:
                raise _stale(claim)

    def complete_run(
        self, claim: ClaimedRun, result: RunResult, wall_seconds: float, *, formats: Mapping[str, str] | None = None
    ) -> None:
        now = _now()
        formats = formats or {}
        with self.db.write_session() as s:
            done = _cursor(
                s.execute(
                    update(Run)
                    .where(*_held(claim))
                    .values(
                        status=SUCCEEDED,
                        finished_at=now,
                        wall_seconds=float(wall_seconds),
                        lease_expires_at=None,
                        error=None,
                        checkpoint=None,
                        checkpoint_attempt=None,
                    )  # the result supersedes the checkpoint
                    .execution_options(**_NO_SYNC)
                )
            )
            if done.rowcount != 1:
                again = s.execute(select(Run.status, Run.owner, Run.attempt).where(Run.id == claim.run_id)).first()
                if again is not None and tuple(again) == (SUCCEEDED, claim.owner, claim.attempt):
                    return  # this attempt's result is already stored: a retried call changes nothing
                raise _stale(claim)
            s.add(RunResultRow(run_id=claim.run_id, created_at=now, **result.to_json()))
            s.add_all(
                Artifact(
                    run_id=claim.run_id,
                    name=name,
                    data=bytes(data),
                    sha256=hashlib.sha256(data).hexdigest(),
                    size=len(data),
                    format=formats.get(name) or default_artifact_format(name),
                    created_at=now,
                )
                for name, data in result.artifacts.items()
            )
            s.flush()
            self._settle(s, [claim.experiment_id], now)

    def fail_run(self, claim: ClaimedRun, error: str, *, retry_delay: float = 0.0) -> str:
        now = _now()
        with self.db.write_session() as s:
            run = s.execute(select(Run.attempt, Run.max_attempts, Run.checkpoint_attempt).where(*_held(claim))).first()
            if run is None:
                raise _stale(claim)
            if _made_progress(run):
                status = QUEUED
                values: dict[str, Any] = {
                    **self._requeued(now + timedelta(seconds=max(0.0, retry_delay))),
                    "max_attempts": Run.max_attempts + 1,
                }
                error = f"{error}\n{PROGRESS_NOTE}"
            elif run.attempt < run.max_attempts:
                status = QUEUED
                values = self._requeued(now + timedelta(seconds=max(0.0, retry_delay)))
            else:
                status = FAILED
                values = {"status": FAILED, "finished_at": now, "lease_expires_at": None}
            s.execute(
                update(Run).where(*_held(claim)).values(error=_error(error), **values).execution_options(**_NO_SYNC)
            )
            self._settle(s, [claim.experiment_id], now)
            return status

    def release_run(self, claim: ClaimedRun) -> str:
        now = _now()
        with self.db.write_session() as s:
            done = _cursor(
                s.execute(
                    update(Run)
                    .where(*_held(claim))
                    .values(max_attempts=Run.max_attempts + 1, **self._requeued(now))
                    .execution_options(**_NO_SYNC)
                )
            )
            if done.rowcount != 1:
                raise _stale(claim)
            self._settle(s, [claim.experiment_id], now)
            return QUEUED

    def requeue_expired(self) -> int:
        with self.db.write_session() as s:
            return self._requeue_expired(s, _now())

    def cancelled_run_ids(self, run_ids: list[str]) -> set[str]:
        out: set[str] = set()
        with self.db.read_session() as s:
            for chunk in _chunks(list(dict.fromkeys(run_ids)), _IN_CHUNK):
                out.update(
                    s.scalars(
                        select(Run.id)
                        .join(Experiment, Experiment.id == Run.experiment_id)
                        .where(Run.id.in_(chunk), (Experiment.status == CANCELLED) | (Run.status == CANCELLED))
                    )
                )
        return out

    # ------------------------------------------------------------ helpers (inside one session)

    @staticmethod
    def _requeued(not_before: datetime) -> dict[str, Any]:
        return {"status": QUEUED, "not_before": not_before, "owner": None, "lease_expires_at": None, "progress": {}}

    def _requeue_expired(self, s: Session, now: datetime) -> int:
        expired = s.execute(
            select(Run.id, Run.experiment_id, Run.attempt, Run.max_attempts, Run.owner, Run.checkpoint_attempt).where(
                Run.status == RUNNING, Run.lease_expires_at < now
            )
        ).all()
        for run in expired:
            why = f"the lease of {run.owner} expired on attempt {run.attempt} of {run.max_attempts} (worker lost)"
            if _made_progress(run):
                why, values = f"{why}; {PROGRESS_NOTE}", {**self._requeued(now), "max_attempts": Run.max_attempts + 1}
            elif run.attempt < run.max_attempts:
                values = self._requeued(now)
            else:
                values = {"status": FAILED, "finished_at": now, "lease_expires_at": None}
            s.execute(
                update(Run)
                .where(Run.id == run.id, Run.status == RUNNING)
                .values(error=why, **values)
                .execution_options(**_NO_SYNC)
            )
        self._settle(s, {run.experiment_id for run in expired}, now)
        return len(expired)

    def _bump(self, s: Session, experiment_id: str, now: datetime, **values: Any) -> None:
        """A visible change: version + 1. A status change never leaves a terminal state."""
        stmt = update(Experiment).where(Experiment.id == experiment_id)
        if "status" in values:
            current = s.scalar(select(Experiment.status).where(Experiment.id == experiment_id))
            if current in TERMINAL:
                values = {}
        s.execute(stmt.values(version=Experiment.version + 1, updated_at=now, **values).execution_options(**_NO_SYNC))

    def _settle(self, s: Session, experiment_ids: Iterable[str], now: datetime) -> None:
        """After runs changed: bump each experiment, and finish it once all its runs are terminal."""
        for experiment_id in experiment_ids:
            counts = Counter(
                dict(
                    s.execute(
                        select(Run.status, func.count()).where(Run.experiment_id == experiment_id).group_by(Run.status)
                    ).all()
                )
            )
            values: dict[str, Any] = {}
            if counts and all(status in TERMINAL for status in counts):
                total = sum(counts.values())
                if counts[FAILED]:
                    first = s.execute(
                        select(Run.id, Run.error)
                        .where(Run.experiment_id == experiment_id, Run.status == FAILED)
                        .order_by(Run.cell_index, Run.run_index)
                        .limit(1)
                    ).one()
                    summary = (first.error or "").strip().splitlines()
                    values = {
                        "status": FAILED,
                        "finished_at": now,
                        "error": f"{counts[FAILED]} of {total} runs failed; first, {first.id}: "
                        f"{summary[0] if summary else 'no error text'}",
                    }
                elif counts[CANCELLED]:
                    values = {"status": CANCELLED, "finished_at": now}
                else:
                    values = {"status": SUCCEEDED, "finished_at": now}
            self._bump(s, experiment_id, now, **values)
