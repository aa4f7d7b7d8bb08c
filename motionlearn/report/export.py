"""Experiments' runs in long ("tidy") form: one line per run, group and metric, each parameter its own column.

The summary CSV (``tables.summary_csv``) is one line per cell and metric with the runs' values packed in a
JSON list; this is the form a data frame wants (``pandas.read_csv`` then ``groupby``, R's ``read.csv``):

    experiment, protocol, cell, label, run, run_id, seed, group.<key>..., param.<path>..., metric, value

- ``run``: the run's index; with ``seed`` (the experiment's seed) it fixes every number of the run
  (``seeding.run_seed_sequence(seed, run)``); runs of two experiments with the same seed and index pair.
- ``group.<key>``: the group a metric belongs to (e.g. ``group.target``, ``group.x``, ``group.y``), empty on
  the lines of metrics over the whole run (a run with groups reports both: a metric over its targets and
  each target's).
- ``param.<path>``: every field the experiment sets (``set``) or the cell varies (sweep or protocol cells),
  the union over the experiments exported, empty where an experiment leaves it at its default.
- ``value``: the number as Python prints it (``inf``, ``nan`` kept: CSV has them, JSON has not).

Only succeeded runs have lines. Pure data on specs and results: the API and the CLI call it.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from typing import Any, Iterable

from motionlearn.core.results import Cell, RunResult
from motionlearn.study.protocols.base import Protocol
from motionlearn.core.spec import ExperimentSpec

__all__ = ["Exported", "tidy_rows", "tidy_csv", "FIXED_COLUMNS"]

FIXED_COLUMNS = ("experiment", "protocol", "cell", "label", "run", "run_id", "seed")


@dataclass
class Exported:
    """One experiment to export: its spec, planned cells, protocol, succeeded results and their run ids."""

    experiment_id: str
    spec: ExperimentSpec
    cells: list[Cell]
    protocol: Protocol
    results: dict[tuple[int, int], RunResult]
    run_ids: dict[tuple[int, int], str] = field(default_factory=dict)


def _params(exp: Exported, cell: Cell) -> dict[str, Any]:
    return {**dict(exp.spec.set or {}), **dict(cell.overrides or {})}


def _text(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return (
            repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else ("inf" if value > 0 else "-inf"))
        )
    if isinstance(value, (int, str)):
        return str(value)
    return json.dumps(value, sort_keys=True)  # a list or dict parameter (e.g. network.hidden) as JSON


def tidy_rows(experiments: Iterable[Exported]) -> tuple[list[str], list[list[str]]]:
    """(header, lines) of the long form over ``experiments``, in experiment, cell, run, group order."""
    experiments = list(experiments)
    group_keys: list[str] = []
    param_keys: list[str] = []
    for exp in experiments:
        for cell in exp.cells:
            for key in _params(exp, cell):
                if key not in param_keys:
                    param_keys.append(key)
        for res in exp.results.values():
            for g in res.groups:
                for key in g["key"]:
                    if key not in group_keys:
                        group_keys.append(key)
    param_keys.sort()
    header = [
        *FIXED_COLUMNS,
        *(f"group.{k}" for k in group_keys),
        *(f"param.{k}" for k in param_keys),
        "metric",
        "value",
    ]
    lines: list[list[str]] = []
    for exp in experiments:
        order = list(exp.protocol.metrics)
        for c, r in sorted(exp.results):
            cell = exp.cells[c]
            res = exp.results[(c, r)]
            if exp.protocol.complete is not None:
                res = exp.protocol.complete(cell.config, res)
            params = _params(exp, cell)
            head = [
                exp.experiment_id,
                exp.spec.protocol,
                str(c),
                cell.label,
                str(r),
                exp.run_ids.get((c, r), ""),
                str(exp.spec.seed),
            ]
            tail = [_text(params.get(k)) for k in param_keys]

            def emit(metrics: dict[str, Any], group: dict[str, Any] | None) -> None:
                names = [m for m in order if m in metrics] + [m for m in metrics if m not in order]
                for m in names:
                    value = metrics[m]
                    if isinstance(value, bool) or not isinstance(value, (int, float)):
                        continue  # a non-number (a record's text) is not a metric line
                    lines.append([*head, *(_text((group or {}).get(k)) for k in group_keys), *tail, m, _text(value)])

            emit(res.metrics, None)
            for g in res.groups:
                emit(g["metrics"], g["key"])
    return header, lines


def tidy_csv(experiments: Iterable[Exported]) -> str:
    """The long form as CSV text (RFC 4180: comma, double quotes, CRLF line ends)."""
    header, lines = tidy_rows(experiments)
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(header)
    writer.writerows(lines)
    return buf.getvalue()
