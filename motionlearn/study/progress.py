"""All the progress and ETA policy, once: a run's share of its work, a cell's weight, the pace and the time to go.

The service (``services/api/progress.py``: ``work_fraction`` and ``eta`` of an experiment from the store's
per-cell counts), the store (a running run's share), the local ``motionlearn run`` (``ExperimentProgress``)
and ``reproduce`` read these functions; nothing else decides how far an experiment is. What a training run
reports as its work (pattern presentations done and to go) is level 1b's, ``motionlearn.learning.progress``.

- **within a running run**, its share is what the protocol reports as work (training: pattern presentations),
  else its share of targets, else its own done / total (``run_fraction``);
- **across cells**, each run weighs what a run of its cell costs (``cell_weights``): the mean wall time of the
  cell's succeeded runs, once there is one; before that, the duration its running runs project (elapsed /
  share of work done, once a run has done half); before that, the cell's worst-case CPU seconds
  (``motionlearn.study.estimate.cell_estimate``) times the median ratio of those figures to the worst case
  among the cells that have them (1 before any has). The worst case alone is a poor guide to the ratio
  between cells: for the faithful nn-seeded cells it says 1 : 3.5 : 9 (2, 3, 4 DOF), and the cells took
  1 : 3.1 : 2.9 (docs/benchmarks.md). A local run has no finished run's time at its start: it weighs by
  the worst case (``local_progress``);
- **the pace**: ``work_fraction = sum_c w_c (done_c + running_c) / sum_c w_c runs_c``, and the time to go is
  ``elapsed / work_fraction - elapsed`` (``seconds_to_go``; the service's ETA is ``started_at`` plus
  ``elapsed / work_fraction``, the same rule).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:  # pydantic only once a study runs: `motionlearn --help` starts without it (test_cli_flags)
    from motionlearn.core.spec import ExperimentSpec


class CellCounts(Protocol):
    """One cell's runs as the store counts them (``services.store.abstract_store.CellRuns`` is one)."""

    @property
    def cell(self) -> int: ...
    @property
    def runs(self) -> int: ...
    @property
    def done(self) -> int: ...
    @property
    def running_fraction(self) -> float: ...
    @property
    def mean_seconds(self) -> float | None: ...
    @property
    def projected_seconds(self) -> float | None: ...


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

    def __init__(
        self, cells: Mapping[int, int], weights: Mapping[int, float] | None = None, started: float | None = None
    ):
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
        return [
            (f"{self.runs_done}/{self.runs_total} runs", 1),
            (f"{self.fraction:.0%} of the work", 2),
            *(((f"about {duration_words(to_go)} to go", 3),) if to_go is not None else ()),
        ]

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


def _known(c: CellCounts) -> float | None:
    """What one run of the cell takes, as far as its own runs say: the succeeded ones' mean wall time, else
    the running ones' projected duration."""
    for seconds in (c.mean_seconds, c.projected_seconds):
        if seconds is not None and seconds > 0:
            return seconds
    return None


def cell_weights(cells: Sequence[CellCounts], worst: Mapping[int, float]) -> dict[int, float]:
    """Each cell's cost of one run (the module's docstring says how); 1.0 each if a cell has neither its own
    figure nor an estimate."""
    known_of = {c.cell: _known(c) for c in cells}
    ratios = [k / worst[cell] for cell, k in known_of.items() if k is not None and worst.get(cell, 0) > 0]
    scale = statistics.median(ratios) if ratios else 1.0
    weights: dict[int, float] = {}
    for c in cells:
        known = known_of[c.cell]
        if known is not None:
            weights[c.cell] = known
        elif worst.get(c.cell, 0) > 0:
            weights[c.cell] = worst[c.cell] * scale
        else:
            return {c.cell: 1.0 for c in cells}
    return weights


def work_fraction(cells: Sequence[CellCounts], worst: Mapping[int, float]) -> float:
    """The share of an experiment's work done, in [0, 1], from its cells' counts and worst cases."""
    weights = cell_weights(cells, worst)
    total = sum(weights[c.cell] * c.runs for c in cells)
    return 1.0 if total <= 0 else min(1.0, sum(weights[c.cell] * (c.done + c.running_fraction) for c in cells) / total)


def local_progress(spec: ExperimentSpec) -> ExperimentProgress:
    """A local run's ``ExperimentProgress``: each cell's runs weighed by its cost model's worst case of a run."""
    from motionlearn.study.estimate import cell_estimate  # start-up time: the protocols once a run starts
    from motionlearn.study.experiment import plan
    from motionlearn.study.protocols.registry import get_protocol

    cells = plan(spec)
    protocol = get_protocol(spec.protocol)
    return ExperimentProgress(
        {c.index: spec.runs for c in cells}, {c.index: cell_estimate(protocol, c).seconds for c in cells}
    )
