"""How an experiment expands into cells and runs, runs one of them, and is summarized.

An experiment = protocol + overrides (``set``) + optional sweep + runs + seed.
``plan(spec)`` looks the protocol up (an unknown name is a ``SpecError`` on the
field ``protocol``, raised here and not by the spec model, so that parsing a spec
loads no protocol code) and expands it into *cells* (one config each: the
protocol's own variations, or the sweep's grid); every cell is repeated ``runs``
times. ``execute_run`` is the single entry point that the local CLI, the process
pool and the Ray worker all call, so a run gives the same numbers wherever it
executes.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Callable

import numpy as np

from motionlearn.arm.targets import UnreachableTargets, check_workspace
from motionlearn.study.protocols.base import Protocol, RunContext
from motionlearn.study.protocols.registry import get_protocol
from motionlearn.core.results import Cell, ProgressFn, RunResult, jsonable
from motionlearn.core.network import learner_of, other_learner_paths
from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.paths import SpecError, apply_overrides, get_path
from motionlearn.core.text import short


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


def plan_warnings(spec: ExperimentSpec, cells: list[Cell] | None = None) -> list[str]:
    """What a user should hear before any work: overrides that change nothing, or multiply the work.

    - a ``set`` on a key no run of the protocol reads (``Protocol.ignores``): it changes no number;
    - a ``set`` on a field of one learner (``network.hidden``) beside cells of the other: those do not take it;
    - a ``set`` on a key the protocol varies whose value no cell has: the value replaces that key in
      every cell, so the plan keeps all of the protocol's cells (e.g. three 5-joint cells of an nn
      protocol, with their three hidden sizes) rather than selecting one.
    """
    protocol = get_protocol(spec.protocol)
    cells = cells if cells is not None else plan(spec)
    notes = []
    for path in spec.set:
        if not protocol.reads_path(path):
            notes.append(f"--set {path}: {spec.protocol} never reads it, so it changes no number")
        other = [c for c in cells if path in other_learner_paths(c.config.network.learner)]
        if other:
            notes.append(
                f"--set {path}: a field of another learner than network.learner = "
                f"{other[0].config.network.learner!r}, so it is applied to {len(cells) - len(other)} of the "
                f"{len(cells)} cells"
            )
    if not spec.sweep:
        for path, value in spec.set.items():
            if path in protocol.axes and not any(_same(c.get(path), value) for c in protocol.cells):
                own = ", ".join(sorted({str(jsonable(c.get(path))) for c in protocol.cells}))
                linked = [k for k in protocol.axes if k != path]
                also = f" (each with its own {', '.join(linked)})" if linked else ""
                notes.append(
                    f"--set {path}={jsonable(value)}: no cell of {spec.protocol} has that value ({own}); "
                    f"it is applied to all {len(cells)} cells{also}, {len(cells)}x the work of one. "
                    f"Set the linked keys too, or use --sweep, to run one cell"
                )
    return notes


WORKSPACE_FIELDS = ("targets.tolerance", "robot.joint_limit", "robot.link_lengths", "robot.joints", "targets.sampler")
"""The fields that make a workspace too thin for its sampler (``targets.check_workspace``), in the order the
refusal names them when the spec sets several."""


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return list(a) == list(b)
    return a == b


def plan(spec: ExperimentSpec) -> list[Cell]:
    """Expand a spec into validated cells; raises SpecError naming the field before any work starts."""
    protocol = get_protocol(spec.protocol)
    base = protocol.base_config()
    cells = []
    taken: set[str] = set()
    for index, overrides in enumerate(cell_overrides(protocol, spec)):
        merged = {**overrides, **{k: v for k, v in spec.set.items() if k not in overrides}}
        foreign = other_learner_paths(merged.get("network.learner", base.network.learner))
        # a field of another learner than the cell's is not applied to it (the user's sweep excepted: an error)
        merged = {k: v for k, v in merged.items() if k not in foreign or k in spec.sweep}
        overrides = {k: v for k, v in overrides.items() if k in merged}
        taken.update(merged)
        try:
            config = apply_overrides(base, merged)
        except SpecError as exc:
            raise _blamed(spec, base, overrides, exc) from None
        if protocol.check is not None:
            protocol.check(config)  # its SpecError names the config field
        if protocol.reads_path("targets.tolerance"):
            try:
                check_workspace(config.robot, config.targets)
            except UnreachableTargets as exc:  # the field the spec set that thins the workspace, else the tolerance
                path = next(
                    (k for k in WORKSPACE_FIELDS if any(_covers(key, k) for key in merged)), "targets.tolerance"
                )
                raise _blamed(
                    spec, base, overrides, SpecError(path, str(exc).removeprefix("targets.tolerance: "))
                ) from None
        shown = {k: jsonable(get_path(config, k)) for k in overrides}
        cells.append(Cell(index=index, overrides=shown, config=config))
    for path in spec.set:
        if path not in taken:  # a field of a learner no cell has
            learner = learner_of(path.removeprefix("network."))
            raise SpecError(
                f"set.{path}",
                f"a field of the {learner} learner, and no cell of {spec.protocol} has network.learner = "
                f"{learner!r} (set it too, or leave this field out)",
            )
    return cells


def _covers(key: str, path: str) -> bool:
    """Whether the override ``key`` is the field ``path``, inside it, or holds it (``network`` / ``network.hidden``)."""
    return key == path or path.startswith(key + ".") or key.startswith(path + ".")


def _blamed(spec: ExperimentSpec, base: Any, overrides: dict[str, Any], exc: SpecError) -> SpecError:
    """A cell's config error, named by the part of the spec that holds the bad value: ``sweep.<key>`` (with the
    cell's value) for a swept key, ``set.<key>`` for a ``set`` one. An error on a field neither names (a
    group's check across its fields) is the ``set``'s if ``set`` alone already fails, else the sweep's."""
    swept = [k for k in spec.sweep if _covers(k, exc.path)] if spec.sweep else []
    if not swept and not any(_covers(k, exc.path) for k in spec.set) and spec.sweep:
        try:
            apply_overrides(base, {k: v for k, v in spec.set.items() if k not in overrides})
        except SpecError:
            pass
        else:
            swept = list(overrides)
    if swept:
        values = ", ".join(f"{k}={short(jsonable(overrides[k]))}" for k in swept if k in overrides)
        return SpecError(f"sweep.{exc.path}", f"{exc.message} (in the cell {values})" if values else exc.message)
    return SpecError(f"set.{exc.path}", exc.message)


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
    problem_wrapper: Callable[[Any, Any], Any] | None = None,
) -> RunResult:
    """Run one repetition of one cell. Pure computation: no database, no network (``problem_wrapper``:
    ``RunContext.problem_wrapper``, the same numbers)."""
    protocol = get_protocol(spec.protocol)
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
        problem_wrapper=problem_wrapper,
    )
    return protocol.run(ctx)


# ------------------------------------------------------------------ summaries


def stat(values: list[float]) -> dict[str, Any]:
    """mean and sample standard deviation (ddof=1; 0 for a single run, and exactly 0 for equal values: numpy's
    mean can leave a 1e-17 residue that pages then print as a spread) of finite values."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = int(arr.size)
    mean = float(arr.mean()) if n else float("nan")
    std = float(arr.std(ddof=1)) if n > 1 and np.ptp(arr) > 0 else 0.0
    return {"mean": mean, "std": std, "n": n, "values": [float(v) for v in values]}


def summarize(spec: ExperimentSpec, results: dict[tuple[int, int], RunResult], cells: list[Cell] | None = None) -> dict:
    """The source-style summary: per cell (and per group, e.g. target), mean +- std of each metric over runs.

    A cell with groups has one row per group; if its runs also report metrics over the whole run that no
    group has (level 2's path error), a row with ``group`` None holds those, before the group rows.
    """
    protocol = get_protocol(spec.protocol)
    cells = cells if cells is not None else plan(spec)
    rows = []
    for cell in cells:
        indices = [r for r in range(spec.runs) if (cell.index, r) in results]
        runs = [results[(cell.index, r)] for r in indices]
        if protocol.complete is not None:
            runs = [protocol.complete(cell.config, res) for res in runs]
        # run_indices: whose values the metrics' ``values`` are, in order (what pairs two experiments' runs)
        row_base = {
            "cell": cell.index,
            "label": cell.label,
            "params": cell.overrides,
            "runs": len(runs),
            "run_indices": indices,
        }
        if any(res.groups for res in runs):
            # the metrics a run reports over the whole run and no group does (level 2's path error): a row of
            # their own, first, so that no metric of the protocol is left out of the table
            whole = [
                m
                for m in protocol.metrics
                if any(m in res.metrics for res in runs)
                and not any(m in g["metrics"] for res in runs for g in res.groups)
            ]
            if whole:
                rows.append(
                    {
                        **row_base,
                        "group": None,
                        "metrics": {m: stat([res.metrics[m] for res in runs if m in res.metrics]) for m in whole},
                    }
                )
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
