"""An experiment's share of work done and its ETA, as the API reports them: the store's per-cell counts given to
the one policy, ``motionlearn.study.progress`` (which says how runs and cells are weighed), with each spec's
worst cases cached."""

from __future__ import annotations

from datetime import datetime, timedelta
from functools import lru_cache

from motionlearn.study.estimate import estimate
from motionlearn.core.spec import ExperimentSpec
from motionlearn.study.progress import seconds_to_go
from motionlearn.study.progress import work_fraction as cells_work_fraction
from services.store.abstract_store import TERMINAL, ExperimentInfo


@lru_cache(maxsize=1024)
def _worst_seconds(experiment_id: str, spec_json: str) -> dict[int, float]:
    """Each cell's worst-case CPU seconds per run (an experiment's spec never changes: cached by id + spec)."""
    try:
        return {c.cell: c.seconds for c in estimate(ExperimentSpec.model_validate_json(spec_json)).cells}
    except Exception:  # noqa: BLE001 (a protocol no longer installed, an old spec: equal weights, never a 500)
        return {}


def work_fraction(info: ExperimentInfo) -> float:
    """The share of the experiment's work done, in [0, 1]."""
    if not info.runs_total:
        return 1.0
    if not info.cells:  # a store without per-cell counts: every run alike
        return min(1.0, (info.runs_done + info.running_fraction) / info.runs_total)
    return cells_work_fraction(info.cells, _worst_seconds(info.id, info.spec.model_dump_json()))


def eta(info: ExperimentInfo, work: float) -> datetime | None:
    """The finish at the pace so far, as of the version's updated_at (so a version's body never goes stale)."""
    if info.status in TERMINAL or info.started_at is None or not 0 < work < 1:
        return None
    elapsed = (info.updated_at - info.started_at).total_seconds()
    to_go = seconds_to_go(elapsed, work)  # the one pace rule, a local run's too
    return None if to_go is None else info.updated_at + timedelta(seconds=to_go)
