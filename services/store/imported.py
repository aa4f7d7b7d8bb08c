"""Writing an imported experiment (``services.api.importing``) into the SQL store: one transaction, new rows only.

The experiment is ``succeeded``; each of its runs is a ``succeeded`` run (attempt 1 of 1, owner ``import``) with
one result row (the report's metrics and groups; no histories, records or artifacts). Its idempotency key is the
digest of its numbers: a second import of the same numbers returns the experiment already there and writes
nothing. It keeps the report's experiment id when that id is free here (so REPORT.md's ids find it), else gets a
new one. Existing rows are never read for change, never updated.
"""

from __future__ import annotations

import re
import secrets
from datetime import datetime, timezone
from typing import TYPE_CHECKING

from sqlalchemy import insert, select

from services.store.abstract_store import SUCCEEDED, ExperimentInfo
from services.store.dbmodels import Experiment, Run, RunResultRow

if TYPE_CHECKING:  # the store calls in here (SqlAlchemyStore.import_experiment): no import back at run time
    from services.store.sqlalchemy_store import SqlAlchemyStore

OWNER = "import"
_ID = re.compile(r"^[0-9a-f]{12}$")


def find_imported(store: SqlAlchemyStore, key: str) -> ExperimentInfo | None:
    """The experiment imported under this key, if any."""
    with store.db.read_session() as s:
        found = s.scalars(select(Experiment).where(Experiment.idempotency_key == key)).first()
        return None if found is None else store._infos(s, [found])[0]


def import_experiment(store: SqlAlchemyStore, prepared) -> tuple[ExperimentInfo, bool]:
    """Store a ``services.api.importing.Prepared``; returns (info, created). Already imported: (that one, False)."""
    now = datetime.now(timezone.utc)
    spec = prepared.spec
    with store.db.write_session() as s:
        existing = s.scalars(select(Experiment).where(Experiment.idempotency_key == prepared.key)).first()
        if existing is not None:
            return store._infos(s, [existing])[0], False
        wanted = prepared.experiment_id
        free = (
            wanted is not None
            and _ID.match(wanted)
            and s.scalar(select(Experiment.id).where(Experiment.id == wanted)) is None
        )
        experiment_id = wanted if free else secrets.token_hex(6)
        experiment = Experiment(
            id=experiment_id,
            name=prepared.name,
            protocol=spec.protocol,
            spec=spec.model_dump(mode="json"),
            cells=prepared.cells,
            idempotency_key=prepared.key,
            status=SUCCEEDED,
            version=1,
            error=None,
            created_at=prepared.created_at,
            updated_at=now,
            finished_at=prepared.finished_at,
            tags=list(prepared.tags),
            notes=prepared.notes,
        )
        s.add(experiment)
        s.flush()
        keys = sorted(prepared.results)
        s.execute(
            insert(Run),
            [
                {
                    "id": f"{experiment_id}-c{cell}-r{run}",
                    "experiment_id": experiment_id,
                    "cell_index": cell,
                    "run_index": run,
                    "status": SUCCEEDED,
                    "attempt": 1,
                    "max_attempts": 1,
                    "owner": OWNER,
                    "lease_expires_at": None,
                    "not_before": prepared.created_at,
                    "cancel_requested": False,
                    "progress": {},
                    "error": None,
                    "wall_seconds": prepared.seconds.get((cell, run)),
                    "created_at": prepared.created_at,
                    "started_at": prepared.created_at,
                    "finished_at": prepared.finished_at,
                }
                for cell, run in keys
            ],
        )
        s.execute(
            insert(RunResultRow),
            [
                {
                    "run_id": f"{experiment_id}-c{cell}-r{run}",
                    "created_at": now,
                    **prepared.results[(cell, run)].to_json(),
                }
                for cell, run in keys
            ],
        )
        return store._infos(s, [experiment])[0], True
