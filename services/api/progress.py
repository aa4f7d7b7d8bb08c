"""An experiment's share of work done and its ETA, from the store's per-cell counts.

Runs are not equal work: a 3-DOF nn run costs several times a 2-DOF one, and within a run the last targets
cost the most. So

- **within a running run**, its share is what the protocol reports as work (training: pattern
  presentations, ``motionlearn.training_progress``), else its share of targets (``_run_fraction`` in the
  store);
- **across cells**, each run weighs what a run of its cell costs: the mean wall time of the cell's
  succeeded runs, once there is one; before that, the cell's worst-case CPU seconds
  (``motionlearn.budget.cell_estimate``) times the median ratio of measured to worst case among the cells
  that have finished runs (1 before any has).

``work_fraction = sum_c w_c (done_c + running_c) / sum_c w_c runs_c``; the ETA is the pace so far:
``started_at + (updated_at - started_at) / work_fraction``.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from datetime import datetime, timedelta
from functools import lru_cache

from motionlearn.budget import estimate
from motionlearn.spec import ExperimentSpec
from services.store.abstract_store import TERMINAL, CellRuns, ExperimentInfo


@lru_cache(maxsize=1024)
def _worst_seconds(experiment_id: str, spec_json: str) -> dict[int, float]:
    """Each cell's worst-case CPU seconds per run (an experiment's spec never changes: cached by id + spec)."""
    try:
        return {c.cell: c.seconds for c in estimate(ExperimentSpec.model_validate_json(spec_json)).cells}
    except Exception:   # noqa: BLE001 (a protocol no longer installed, an old spec: equal weights, never a 500)
        return {}


def cell_weights(cells: Sequence[CellRuns], worst: dict[int, float]) -> dict[int, float]:
    """Each cell's cost of one run (the module's docstring says how); 1.0 each if a cell has neither a
    measurement nor an estimate."""
    ratios = [c.mean_seconds / worst[c.cell] for c in cells
              if c.mean_seconds is not None and worst.get(c.cell, 0) > 0]
    scale = statistics.median(ratios) if ratios else 1.0
    weights = {}
    for c in cells:
        if c.mean_seconds is not None and c.mean_seconds > 0:
            weights[c.cell] = c.mean_seconds
        elif worst.get(c.cell, 0) > 0:
            weights[c.cell] = worst[c.cell] * scale
        else:
            return {c.cell: 1.0 for c in cells}
    return weights


def work_fraction(info: ExperimentInfo) -> float:
    """The share of the experiment's work done, in [0, 1]."""
    if not info.runs_total:
        return 1.0
    if not info.cells:   # a store without per-cell counts: every run alike
        return min(1.0, (info.runs_done + info.running_fraction) / info.runs_total)
    weights = cell_weights(info.cells, _worst_seconds(info.id, info.spec.model_dump_json()))
    total = sum(weights[c.cell] * c.runs for c in info.cells)
    return min(1.0, sum(weights[c.cell] * (c.done + c.running_fraction) for c in info.cells) / total)


def eta(info: ExperimentInfo, work: float) -> datetime | None:
    """The finish at the pace so far, as of the version's updated_at (so a version's body never goes stale)."""
    if info.status in TERMINAL or info.started_at is None or not 0 < work < 1:
        return None
    elapsed = (info.updated_at - info.started_at).total_seconds()
    if elapsed <= 0:
        return None
    return info.started_at + timedelta(seconds=elapsed / work)
