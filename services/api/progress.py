"""An experiment's share of work done and its ETA, from the store's per-cell counts.

Runs are not equal work: a 3-DOF nn run costs several times a 2-DOF one, and within a run the last targets
cost the most. So

- **within a running run**, its share is what the protocol reports as work (training: pattern
  presentations, ``motionlearn.learning.progress``), else its share of targets (``_run_fraction`` in the
  store);
- **across cells**, each run weighs what a run of its cell costs: the mean wall time of the cell's
  succeeded runs, once there is one; before that, the duration its running runs project (elapsed / share
  of work done, once a run has done half: ``CellRuns.projected_seconds``); before that, the cell's
  worst-case CPU seconds (``motionlearn.study.estimate.cell_estimate``) times the median ratio of those figures to
  the worst case among the cells that have them (1 before any has). The worst case alone is a poor guide
  to the ratio between cells: for the faithful nn-seeded cells it says 1 : 3.5 : 9 (2, 3, 4 DOF), and the
  cells took 1 : 3.1 : 2.9 (docs/benchmarks.md).

``work_fraction = sum_c w_c (done_c + running_c) / sum_c w_c runs_c``; the ETA is the pace so far:
``started_at + (updated_at - started_at) / work_fraction``.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from datetime import datetime, timedelta
from functools import lru_cache

from motionlearn.study.estimate import estimate
from motionlearn.core.spec import ExperimentSpec
from motionlearn.learning.progress import seconds_to_go
from services.store.abstract_store import TERMINAL, CellRuns, ExperimentInfo


@lru_cache(maxsize=1024)
def _worst_seconds(experiment_id: str, spec_json: str) -> dict[int, float]:
    """Each cell's worst-case CPU seconds per run (an experiment's spec never changes: cached by id + spec)."""
    try:
        return {c.cell: c.seconds for c in estimate(ExperimentSpec.model_validate_json(spec_json)).cells}
    except Exception:   # noqa: BLE001 (a protocol no longer installed, an old spec: equal weights, never a 500)
        return {}


def _known(c: CellRuns) -> float | None:
    """What one run of the cell takes, as far as its own runs say: the succeeded ones' mean wall time, else
    the running ones' projected duration."""
    for seconds in (c.mean_seconds, c.projected_seconds):
        if seconds is not None and seconds > 0:
            return seconds
    return None


def cell_weights(cells: Sequence[CellRuns], worst: dict[int, float]) -> dict[int, float]:
    """Each cell's cost of one run (the module's docstring says how); 1.0 each if a cell has neither its own
    figure nor an estimate."""
    ratios = [_known(c) / worst[c.cell] for c in cells if _known(c) is not None and worst.get(c.cell, 0) > 0]
    scale = statistics.median(ratios) if ratios else 1.0
    weights = {}
    for c in cells:
        known = _known(c)
        if known is not None:
            weights[c.cell] = known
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
    to_go = seconds_to_go(elapsed, work)   # the one pace rule, a local run's too
    return None if to_go is None else info.updated_at + timedelta(seconds=to_go)
