"""What a protocol is: its run function, cells, metrics, cost model and report family, in one declaration.

A protocol module (``level0.py``, ``haea.py``, ``nn.py``, or a plug-in such as
``tests/worker_protocols.py``) builds ``Protocol(...)`` objects; the registry
(``motionlearn.study.protocols.registry``) holds them by name; ``motionlearn.study.experiment``
expands a spec into cells and runs one (``execute_run``). This module imports
nothing of either, so a protocol file needs only this one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from motionlearn.study.cost_model import Work
from motionlearn.core.results import Cell, ProgressFn, RunResult
from motionlearn.core.seeding import run_seed_sequence, shared_seed_sequence
from motionlearn.core.spec import RunConfig
from motionlearn.core.paths import apply_overrides
from motionlearn.core.speckeys import is_config_path, unread_paths

__all__ = [
    "Cell",
    "CostModel",
    "FAMILIES",
    "ProgressFn",
    "Protocol",
    "RunContext",
    "RunResult",
    "Work",
    "run_seed_sequence",
    "shared_seed_sequence",
]

CostModel = Callable[[RunConfig], Work]
"""cost(config) -> the worst-case Work of one run of a cell with that config (``motionlearn.study.cost_model``)."""

FAMILIES = ("level0", "haea", "nn", "other")
"""Report families: which documented assumptions of ``motionlearn.report.study_report`` can change a protocol's numbers."""


@dataclass
class RunContext:
    config: RunConfig
    cell: dict[str, Any]
    cell_index: int
    run_index: int
    experiment_seed: int
    progress: ProgressFn | None = None
    checkpoint: bytes | None = None
    """A state saved by an earlier attempt of this run (resume), or None."""
    save_checkpoint: Callable[[bytes], None] | None = None
    train_fn: Callable[..., Any] | None = None
    """Replaces ``nn.train`` for this run (same results; ``batched`` shares one engine)."""
    problem_wrapper: Callable[[Any, RunConfig], Any] | None = None
    """wrapper(problem, config) -> the HAEA problem to search (the same numbers; the service's worker splits a
    costly population's evaluation over Ray actors, ``services/worker/actor_pool.py``); None: as built."""

    def problem(self, problem: Any) -> Any:
        """The HAEA problem this run searches: ``problem`` itself, or as ``problem_wrapper`` wraps it."""
        return problem if self.problem_wrapper is None else self.problem_wrapper(problem, self.config)

    def rng(self) -> np.random.Generator:
        return np.random.Generator(np.random.PCG64(run_seed_sequence(self.experiment_seed, self.run_index)))

    def shared_rng(self, name: str) -> np.random.Generator:
        return np.random.Generator(np.random.PCG64(shared_seed_sequence(self.experiment_seed, name)))

    def report(self, done: int, total: int, **info: Any) -> None:
        if self.progress is not None:
            self.progress(done, total, info)


@dataclass(frozen=True)
class Protocol:
    name: str
    description: str
    run: Callable[[RunContext], RunResult]
    metrics: tuple[str, ...]
    """Table columns, in order."""
    defaults: dict[str, Any] = field(default_factory=dict)
    """Overrides of RunConfig() that make this protocol's source parameters."""
    cells: tuple[dict[str, Any], ...] = ({},)
    """The protocol's own variations (field path -> value), one cell each."""
    figures: Callable[..., list[str]] | None = None
    """figures(summary, results, cells, out_dir) -> written PNG paths."""
    group_label: str | None = None
    """Name of the per-group key (e.g. "target") when runs report groups."""
    deterministic: bool = False
    """True when runs do not use randomness (one run is enough)."""
    check: Callable[[RunConfig], None] | None = None
    """Extra validation of a cell's config (raises SpecError) before any work starts."""
    cost: CostModel | None = None
    """The cost model: worst-case Work of one run of a cell (``motionlearn.study.cost_model``). The service refuses a
    protocol without one (it could neither estimate nor limit it); local runs do not need it."""
    family: str = "other"
    """Report family (``FAMILIES``): 'level0', 'haea', 'nn' or 'other'."""
    traits: frozenset[str] = frozenset()
    """What else the report's assumptions table needs to know: 'reaching' (runs measure distances to targets),
    'searching' (runs search with HAEA), 'fixed-targets' (targets drawn once from the experiment seed),
    'seeded' (the networks seed HAEA)."""

    source_study: bool = True
    """One of the source's own experiments (MODEL.md section 5): ``motionlearn reproduce`` runs these by default.
    False for the protocols beyond the source (section 7) and plug-ins that say so."""

    reads: tuple[str, ...] | None = None
    """The config groups (``"haea"``, a plug-in's ``"extensions.wind"``) or dotted fields (``"targets.sampler"``)
    a run of this protocol reads; everything else is ``ignores`` (a ``--set`` on it changes nothing, and the
    CLI says so before any work starts). None: every group (a plug-in that declares nothing is never told
    that a field it may read changes nothing)."""
    complete: Callable[[RunConfig, RunResult], RunResult] | None = None
    """complete(config, result): the result with the metrics derivable from its records that it lacks filled in
    (``motionlearn.learning.diagnostics``), so that results stored before a metric existed still show it; summarize
    calls it."""

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"protocol {self.name!r}: family {self.family!r} is not one of {', '.join(FAMILIES)}")
        for path in self.reads or ():
            if not is_config_path(path):
                raise ValueError(
                    f"protocol {self.name!r}: reads {path!r}, which is no config group or field "
                    "(a plug-in's group is read as 'extensions.<name>' once register_group has it)"
                )

    @property
    def ignores(self) -> tuple[str, ...]:
        """The config groups and fields no run of this protocol reads (derived from ``reads``: every group, or
        field of a partly read group, it does not name; plug-in groups registered so far included)."""
        return () if self.reads is None else unread_paths(self.reads)

    @property
    def axes(self) -> tuple[str, ...]:
        seen: dict[str, None] = {}
        for cell in self.cells:
            for key in cell:
                seen[key] = None
        return tuple(seen)

    def reads_path(self, path: str) -> bool:
        """Whether a run of this protocol reads the config key ``path`` (False: setting it changes nothing)."""
        return not any(path == p or path.startswith(p + ".") for p in self.ignores)

    def base_config(self) -> RunConfig:
        return apply_overrides(RunConfig(), self.defaults)
