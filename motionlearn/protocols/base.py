"""What a protocol is, how an experiment expands into cells and runs, and what a run returns.

An experiment = protocol + overrides (``set``) + optional sweep + runs + seed.
It expands into *cells* (one config each: the protocol's own variations, or the
sweep's grid) and every cell is repeated ``runs`` times. ``execute_run`` is the
single entry point that the local CLI, the process pool and the Ray worker all
call, so a run gives the same numbers wherever it executes.
"""

from __future__ import annotations

import itertools
import math
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from motionlearn.spec import ExperimentSpec, RunConfig, SpecError, apply_overrides, get_path

ProgressFn = Callable[[int, int, dict[str, Any]], None]
"""progress(done, total, info): called by long runs (targets trained, queue length...)."""


# ------------------------------------------------------------------ results


@dataclass
class RunResult:
    """Everything one run produces. All but ``artifacts`` is JSON."""

    metrics: dict[str, float] = field(default_factory=dict)
    """Scalars per run; the experiment reports mean +- std of each over runs."""
    groups: list[dict[str, Any]] = field(default_factory=list)
    """Per-group scalars, e.g. per target: ``{"key": {"target": 0}, "metrics": {...}}``; summarized per key."""
    histories: dict[str, list[float]] = field(default_factory=dict)
    """Series: fitness per generation, threshold per target..."""
    records: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    """Row tables: per trained target, per test target..."""
    artifacts: dict[str, bytes] = field(default_factory=dict)
    """Binary results, e.g. ``"weights"``: the networks' state_dict bytes."""

    def to_json(self) -> dict[str, Any]:
        return {
            "metrics": self.metrics,
            "groups": self.groups,
            "histories": self.histories,
            "records": self.records,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any], artifacts: dict[str, bytes] | None = None) -> RunResult:
        return cls(
            metrics=dict(data.get("metrics", {})),
            groups=list(data.get("groups", [])),
            histories=dict(data.get("histories", {})),
            records=dict(data.get("records", {})),
            artifacts=dict(artifacts or {}),
        )


# ------------------------------------------------------------------ seeding


def run_seed_sequence(experiment_seed: int, run_index: int) -> np.random.SeedSequence:
    """A run's seed depends only on (experiment seed, run index): same result on any worker, after any retry.

    Cells of one experiment share it on purpose (common random numbers across cells).
    """
    return np.random.SeedSequence(entropy=experiment_seed, spawn_key=(0, run_index))


def shared_seed_sequence(experiment_seed: int, name: str) -> np.random.SeedSequence:
    """A stream shared by every run of an experiment (e.g. the protocol's fixed random targets)."""
    return np.random.SeedSequence(entropy=experiment_seed, spawn_key=(1, zlib.crc32(name.encode())))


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
    """Replaces ``backprop.train`` for this run (same results; ``batched`` shares one engine)."""

    def rng(self) -> np.random.Generator:
        return np.random.Generator(np.random.PCG64(run_seed_sequence(self.experiment_seed, self.run_index)))

    def shared_rng(self, name: str) -> np.random.Generator:
        return np.random.Generator(np.random.PCG64(shared_seed_sequence(self.experiment_seed, name)))

    def report(self, done: int, total: int, **info: Any) -> None:
        if self.progress is not None:
            self.progress(done, total, info)


# ------------------------------------------------------------------ protocols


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

    @property
    def axes(self) -> tuple[str, ...]:
        seen: dict[str, None] = {}
        for cell in self.cells:
            for key in cell:
                seen[key] = None
        return tuple(seen)

    def base_config(self) -> RunConfig:
        return apply_overrides(RunConfig(), self.defaults)


@dataclass(frozen=True)
class Cell:
    index: int
    overrides: dict[str, Any]
    config: RunConfig

    @property
    def label(self) -> str:
        if not self.overrides:
            return "default"
        return " ".join(f"{k.split('.')[-1]}={_short(v)}" for k, v in self.overrides.items())


def _short(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{_short(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_short(v) for v in value) + "]"
    return str(value)


def _dedupe(cells: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for cell in cells:
        if cell not in out:
            out.append(cell)
    return out


def cell_overrides(protocol: Protocol, spec: ExperimentSpec) -> list[dict[str, Any]]:
    """The cells' varying fields: the sweep's grid, or the protocol's cells narrowed by ``set``.

    A ``set`` on a field the protocol varies selects the cells with that value
    (``--set robot.joints=2`` runs the 2-DOF cell with its linked parameters); a
    value no cell has replaces that field in every cell.
    """
    if spec.sweep:
        keys = list(spec.sweep)
        return [dict(zip(keys, combo)) for combo in itertools.product(*(spec.sweep[k] for k in keys))]
    cells = [dict(c) for c in protocol.cells]
    for path, value in spec.set.items():
        if path not in protocol.axes:
            continue
        matching = [c for c in cells if _same(c.get(path), value)]
        if matching:
            cells = matching
        else:
            cells = _dedupe([{**c, path: value} for c in cells])
    return cells


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return list(a) == list(b)
    return a == b


def plan(spec: ExperimentSpec) -> list[Cell]:
    """Expand a spec into validated cells; raises SpecError naming the field before any work starts."""
    from motionlearn.protocols import PROTOCOLS

    protocol = PROTOCOLS[spec.protocol]
    base = protocol.base_config()
    cells = []
    for index, overrides in enumerate(cell_overrides(protocol, spec)):
        merged = {**overrides, **{k: v for k, v in spec.set.items() if k not in overrides}}
        try:
            config = apply_overrides(base, merged)
        except SpecError as exc:
            prefix = "sweep" if spec.sweep and exc.path.split(".")[0] in {k.split(".")[0] for k in spec.sweep} else "set"
            raise SpecError(f"{prefix}.{exc.path}", exc.message) from None
        if protocol.check is not None:
            protocol.check(config)  # its SpecError names the config field
        shown = {k: _jsonable(get_path(config, k)) for k in overrides}
        cells.append(Cell(index=index, overrides=shown, config=config))
    return cells


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "model_dump"):
        return value.model_dump(mode="json")
    return value


def execute_run(
    spec: ExperimentSpec,
    cell_index: int,
    run_index: int,
    *,
    progress: ProgressFn | None = None,
    checkpoint: bytes | None = None,
    save_checkpoint: Callable[[bytes], None] | None = None,
    cells: list[Cell] | None = None,
    train_fn: Callable[..., Any] | None = None,
) -> RunResult:
    """Run one repetition of one cell. Pure computation: no database, no network."""
    from motionlearn.protocols import PROTOCOLS

    protocol = PROTOCOLS[spec.protocol]
    cells = cells if cells is not None else plan(spec)
    cell = cells[cell_index]
    ctx = RunContext(
        config=cell.config,
        cell=cell.overrides,
        cell_index=cell_index,
        run_index=run_index,
        experiment_seed=spec.seed,
        progress=progress,
        checkpoint=checkpoint,
        save_checkpoint=save_checkpoint,
        train_fn=train_fn,
    )
    return protocol.run(ctx)


# ------------------------------------------------------------------ summaries


def stat(values: list[float]) -> dict[str, Any]:
    """mean and sample standard deviation (ddof=1; 0 for a single run) of finite values."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = int(arr.size)
    mean = float(arr.mean()) if n else float("nan")
    std = float(arr.std(ddof=1)) if n > 1 else 0.0
    return {"mean": mean, "std": std, "n": n, "values": [float(v) for v in values]}


def summarize(spec: ExperimentSpec, results: dict[tuple[int, int], RunResult], cells: list[Cell] | None = None) -> dict:
    """The source-style summary: per cell (and per group, e.g. target), mean +- std of each metric over runs."""
    from motionlearn.protocols import PROTOCOLS

    protocol = PROTOCOLS[spec.protocol]
    cells = cells if cells is not None else plan(spec)
    rows = []
    for cell in cells:
        runs = [results[(cell.index, r)] for r in range(spec.runs) if (cell.index, r) in results]
        row_base = {"cell": cell.index, "label": cell.label, "params": cell.overrides, "runs": len(runs)}
        if any(res.groups for res in runs):
            keys: list[dict[str, Any]] = []
            for res in runs:
                for g in res.groups:
                    if g["key"] not in keys:
                        keys.append(g["key"])
            for key in keys:
                per_metric: dict[str, list[float]] = {m: [] for m in protocol.metrics}
                for res in runs:
                    for g in res.groups:
                        if g["key"] == key:
                            for m in protocol.metrics:
                                if m in g["metrics"]:
                                    per_metric[m].append(g["metrics"][m])
                rows.append({**row_base, "group": key, "metrics": {m: stat(v) for m, v in per_metric.items() if v}})
        else:
            per_metric = {m: [res.metrics[m] for res in runs if m in res.metrics] for m in protocol.metrics}
            rows.append({**row_base, "group": None, "metrics": {m: stat(v) for m, v in per_metric.items() if v}})
    return {
        "protocol": spec.protocol,
        "runs": spec.runs,
        "seed": spec.seed,
        "metrics": list(protocol.metrics),
        "rows": rows,
    }
