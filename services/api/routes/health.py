"""GET /healthz: is the database reachable and at the expected schema, and how busy is the queue."""

from __future__ import annotations

from fastapi import APIRouter, Response, status

from motionlearn.study.protocols.registry import PROTOCOLS
from services.api.deps import SettingsDep, StoreDep
from services.api.schemas import DatabaseHealth, Health
from services.store import migrate
from services.store.abstract_store import QUEUED, RUNNING, AbstractStore

router = APIRouter(tags=["health"])

ACTIVE_SCAN_LIMIT = 200
"""Active experiments looked at for the queue counts (when the store has no ``queue_stats``)."""


def queue_counts(store: AbstractStore) -> tuple[dict[str, int], int]:
    """Runs of active experiments by status, and the distinct owners (workers) of running runs."""
    stats = getattr(store, "queue_stats", None)
    if stats is not None:
        data = dict(stats())
        workers = int(data.pop("workers", 0))
        return {k: int(v) for k, v in data.items()}, workers
    counts = {QUEUED: 0, RUNNING: 0}
    owners: set[str] = set()
    for state in (QUEUED, RUNNING):
        items, _ = store.list_experiments(status=state, limit=ACTIVE_SCAN_LIMIT)
        for info in items:
            counts[RUNNING] += info.runs_running
            counts[QUEUED] += max(0, info.runs_total - info.runs_done - info.runs_running)
            if info.runs_running:
                owners.update(r.owner for r in store.list_runs(info.id) if r.status == RUNNING and r.owner)
    return counts, len(owners)


@router.get("/healthz", response_model=Health, responses={503: {"model": Health}}, summary="Liveness and readiness")
def healthz(response: Response, settings: SettingsDep, store: StoreDep) -> Health:
    try:
        revision = migrate.check_schema(settings.db_url)
        counts, workers = queue_counts(store)
    except Exception as exc:  # the point of a health check: report, do not raise
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
        return Health(
            status="unavailable", database=DatabaseHealth(ok=False, detail=str(exc)), protocols=len(PROTOCOLS)
        )
    return Health(
        status="ok",
        database=DatabaseHealth(ok=True, revision=revision if isinstance(revision, str) else None),
        queue=counts,
        workers=workers,
        protocols=len(PROTOCOLS),
    )
