"""The claim of a batch across cells, protocols and experiments: runs whose networks share one rule.

``claim_runs`` leases the oldest queued run and more of its own cell. A cross-cell batch
(``motionlearn.study.batched.execute_many``) trains the runs of any cells together whose networks
share a rule, so the claim here takes the oldest runnable run and then, in queue order, further
runnable runs of any experiment whose cell has the same *batch key*. The store does not know what
makes runs compatible: the caller's ``compatible(spec, cell_index)`` gives each cell's key (the
worker's is ``batched.batch_key`` of the planned cell: the network's ``rule_key``, or None when the
lane engine does not train that network: such runs are batched with their own cell only).

Every run claimed gets its own lease (owner, attempt + 1): heartbeats, checkpoints, results,
failures and retries stay per run, fenced by that lease, exactly as for ``claim_runs``.
Candidates are read from the head of the queue, at most ``SCAN`` runs (the claim stays cheap on
a queue of a whole study; a compatible run further back waits for a later claim).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from datetime import datetime, timedelta
from typing import TYPE_CHECKING, Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from motionlearn.core.spec import ExperimentSpec
from services.store.abstract_store import QUEUED, RUNNING, ClaimedRun
from services.store.dbmodels import Experiment, Run
from services.store.rows import NO_SYNC as _NO_SYNC
from services.store.rows import now as _now
from services.store.rows import stored_spec as _spec

if TYPE_CHECKING:
    from services.store.queue_ops import QueueOps

SCAN = 4096
"""Queued runs read (in queue order, after the first) to find the batch-mates of the oldest."""

Compatible = Callable[[ExperimentSpec, int], Hashable | None]
"""A cell's batch key: runs of cells with equal keys (not None) may train in one task."""

QUEUE_ORDER = (Run.created_at, Run.experiment_id, Run.cell_index, Run.run_index)


COLUMNS = (Run.id, Run.experiment_id, Run.cell_index, Run.run_index, Run.attempt, Run.checkpoint)
"""What a claim's UPDATE ... RETURNING gives back of each run it leases."""


def claim_oldest(
    s: Session, runnable: tuple[Any, ...], owner: str, lease_seconds: float, now: datetime
) -> tuple[Any, dict[str, Any], datetime]:
    """Lease the oldest run (``QUEUE_ORDER``) meeting ``runnable`` to ``owner``, inside the caller's write session:
    ``(its row of COLUMNS or None, the leased values to set on its batch-mates, the lease's expiry)``. The head of
    both claims (``claim_compatible`` here, ``QueueOps.claim_runs``)."""
    oldest = select(Run.id).where(*runnable).order_by(*QUEUE_ORDER).limit(1).scalar_subquery()
    lease_expires_at = now + timedelta(seconds=lease_seconds)
    claimed = dict(
        status=RUNNING,
        attempt=Run.attempt + 1,
        owner=owner,
        lease_expires_at=lease_expires_at,
        started_at=now,
        progress={},
    )
    head = s.execute(
        update(Run).where(Run.id == oldest).values(**claimed).returning(*COLUMNS).execution_options(**_NO_SYNC)
    ).first()
    return head, claimed, lease_expires_at


def claim_compatible(
    store: QueueOps, owner: str, lease_seconds: float, limit: int, compatible: Compatible, *, split: int | None = None
) -> list[ClaimedRun]:
    """The oldest runnable run, then up to ``limit - 1`` more runnable runs (queue order) of any cell whose
    ``compatible`` key equals the first's (with key None: of the first's cell), all in one transaction.

    ``split``: the batch is at most ceil(n / split) runs, n the unfinished runs that could share its lanes
    (the compatible runs queued and those already held, the first one included), shared by that many CPUs:
    a second claim then gets the rest of the first one's share, as ``claim_runs`` splits one experiment's
    runs. Returns the first run, then the others in queue order.
    """
    if limit < 1:
        raise ValueError(f"limit must be at least 1, got {limit}")
    if split is not None and split < 1:
        raise ValueError(f"split must be at least 1, got {split}")
    now = _now()
    with store.db.write_session() as s:
        store._requeue_expired(s, now)
        runnable = (Run.status == QUEUED, Run.not_before <= now)
        head, claimed, lease_expires_at = claim_oldest(s, runnable, owner, lease_seconds, now)
        if head is None:
            return []
        rows = [head]
        first = s.execute(select(Experiment.spec, Experiment.status).where(Experiment.id == head.experiment_id)).one()
        experiments: dict[str, tuple[dict[str, Any], str]] = {head.experiment_id: (first.spec, first.status)}
        specs = {head.experiment_id: _spec(first.spec)}
        if limit > 1:
            candidates = s.execute(
                select(Run.id, Run.experiment_id, Run.cell_index).where(*runnable).order_by(*QUEUE_ORDER).limit(SCAN)
            ).all()
            missing = {c.experiment_id for c in candidates} - set(experiments)
            if missing:
                experiments.update(
                    (row.id, (row.spec, row.status))
                    for row in s.execute(
                        select(Experiment.id, Experiment.spec, Experiment.status).where(Experiment.id.in_(missing))
                    )
                )
            keys: dict[tuple[str, int], Hashable | None] = {}

            def key(experiment_id: str, cell_index: int) -> Hashable | None:
                where = (experiment_id, cell_index)
                if where not in keys:
                    spec = specs.get(experiment_id)
                    if spec is None:
                        spec = specs[experiment_id] = _spec(experiments[experiment_id][0])
                    keys[where] = compatible(spec, cell_index)
                return keys[where]

            wanted = key(head.experiment_id, head.cell_index)

            def matches(experiment_id: str, cell_index: int) -> bool:
                if wanted is None:
                    return (experiment_id, cell_index) == (head.experiment_id, head.cell_index)
                return key(experiment_id, cell_index) == wanted

            mates = [c.id for c in candidates if matches(c.experiment_id, c.cell_index)]
            if split is not None:  # the unfinished compatible runs: the queued ones and those held (the head too)
                running = s.execute(
                    select(Run.experiment_id, Run.cell_index, func.count())
                    .where(Run.status == RUNNING)
                    .group_by(Run.experiment_id, Run.cell_index)
                ).all()
                missing = {r.experiment_id for r in running} - set(experiments)
                if missing:
                    experiments.update(
                        (row.id, (row.spec, row.status))
                        for row in s.execute(
                            select(Experiment.id, Experiment.spec, Experiment.status).where(Experiment.id.in_(missing))
                        )
                    )
                held = sum(int(n) for experiment_id, cell_index, n in running if matches(experiment_id, cell_index))
                limit = min(limit, -(-(held + len(mates)) // split))
            mates = mates[: limit - 1]
            if mates:
                order = {run_id: i for i, run_id in enumerate(mates)}
                rows += sorted(
                    s.execute(
                        update(Run)
                        .where(Run.id.in_(mates), *runnable)
                        .values(**claimed)
                        .returning(*COLUMNS)
                        .execution_options(**_NO_SYNC)
                    ).all(),
                    key=lambda r: order[r.id],
                )
        for experiment_id in dict.fromkeys(row.experiment_id for row in rows):
            status = experiments[experiment_id][1]
            store._bump(s, experiment_id, now, **({"status": RUNNING} if status == QUEUED else {}))
        return [
            ClaimedRun(
                run_id=row.id,
                experiment_id=row.experiment_id,
                spec=specs[row.experiment_id],
                cell_index=row.cell_index,
                run_index=row.run_index,
                owner=owner,
                attempt=row.attempt,
                lease_expires_at=lease_expires_at,
                checkpoint=row.checkpoint,
            )
            for row in rows
        ]
