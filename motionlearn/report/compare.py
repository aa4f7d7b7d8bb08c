"""Experiments side by side: which spec fields differ, and their summaries aligned row by row.

Pure data on ``ExperimentSpec`` and ``experiment.summarize`` output (no store, no web): the API's
``GET /compare``, the CLI's ``motionlearn compare`` and the dashboard's compare view all read this.

Rows are aligned by what the protocol varies itself (the cell's label, e.g. ``robot.joints=3``, and the
group, e.g. a target), not by cell index: a ``--set`` applied to every cell lines up cell for cell. Groups
line up only where their keys are equal: a protocol's random targets are drawn from the experiment seed, so
a rerun with another seed has other targets. For those, every cell with groups also gets a row over its
groups (``over_groups``: each run's mean over the cell's groups, then mean ± std over runs), which lines up
whatever the seed. The difference of means is each experiment's mean minus the first one's, with its 95 %
interval and a test (``motionlearn.report.stats``): paired on the run index where both experiments have the same
seed (run r of each then has the same run seed and targets), Welch's otherwise; a warning below 5 runs.
"""

from __future__ import annotations

import json
import math
from typing import Any

from motionlearn.study.experiment import stat
from motionlearn.core.spec import ExperimentSpec
from motionlearn.report.stats import compare_samples


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts as dotted paths: {"set": {"robot.joints": 3}} -> {"set.robot.joints": 3}; lists are values."""
    if isinstance(value, dict) and value:
        out: dict[str, Any] = {}
        for key, inner in value.items():
            out.update(flatten(inner, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: value} if prefix else {}


def spec_differences(specs: list[ExperimentSpec]) -> list[str]:
    """The dotted spec fields whose values are not the same in every spec (a field missing in one differs)."""
    flat = [flatten(spec.model_dump(mode="json")) for spec in specs]
    keys = sorted({key for f in flat for key in f})
    missing = object()
    return [
        key for key in keys if len({json.dumps(f.get(key, missing), sort_keys=True, default=str) for f in flat}) > 1
    ]


def _row_key(row: dict[str, Any]) -> str:
    return json.dumps([row.get("label"), row.get("group"), bool(row.get("over_groups"))], sort_keys=True, default=str)


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def over_groups(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """Per cell with groups, a row of each metric over its groups: each run's mean over the groups (the runs'
    values, in run order, of every group of the cell), then mean and sample std over runs. A metric whose
    groups hold different numbers of runs is left out (the runs cannot be paired)."""
    by_cell: dict[str, list[dict[str, Any]]] = {}
    for row in summary.get("rows", []):
        if row.get("group") is not None:
            by_cell.setdefault(row.get("label"), []).append(row)
    out = []
    for label, rows in by_cell.items():
        metrics: dict[str, Any] = {}
        for metric in dict.fromkeys(m for row in rows for m in row.get("metrics", {})):
            columns = [row["metrics"][metric].get("values") or [] for row in rows if metric in row["metrics"]]
            if not columns or len({len(c) for c in columns}) != 1 or not columns[0]:
                continue
            per_run = [stat([v for v in values if isinstance(v, (int, float))])["mean"] for values in zip(*columns)]
            metrics[metric] = stat(per_run)  # the summary's own mean and sample std (finite runs only)
        if metrics:
            indices = [row.get("run_indices") for row in rows]
            same = indices[0] if indices and all(i is not None and i == indices[0] for i in indices) else None
            out.append({"label": label, "group": None, "over_groups": True, "metrics": metrics, "run_indices": same})
    return out


def _sample(row: dict[str, Any], metric: str, seed: Any) -> dict[str, Any]:
    values = list(row.get("metrics", {}).get(metric, {}).get("values") or [])
    indices = row.get("run_indices")
    if indices is not None and len(indices) != len(values):
        indices = None  # some run lacks the metric: which value is whose run is not known
    return {"values": values, "indices": indices, "seed": seed}


def _test(base: dict[str, Any] | None, other: dict[str, Any] | None) -> dict[str, Any] | None:
    """``other``'s sample against ``base``'s (``motionlearn.report.stats.compare_samples``): paired on their common
    run indices where both experiments have the same seed (run r of each has the same run seed and the same
    targets) and both know their runs' indices; unpaired (Welch) otherwise."""
    if base is None or other is None:
        return None
    paired = (
        base["seed"] is not None
        and base["seed"] == other["seed"]
        and base["indices"] is not None
        and other["indices"] is not None
    )
    if paired:
        b, o = dict(zip(base["indices"], base["values"])), dict(zip(other["indices"], other["values"]))
        common = [r for r in b if r in o]
        return compare_samples([b[r] for r in common], [o[r] for r in common], paired=True)
    return compare_samples(base["values"], other["values"], paired=False)


def align(summaries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (cell label, group, metric) found in any summary, in first-seen order::

        {"label", "group", "over_groups", "metric", "values": [{"mean", "std", "n"} or None per summary],
         "difference": [mean_i - mean_0 or None per summary],
         "tests": [None, then per summary i >= 1: motionlearn.report.stats.compare_samples of its runs against the
                   first's (paired where the seeds are the same), or None]}

    ``values[i]`` is None where summary i has no such row or metric (another protocol, another cell, other
    targets). Rows over a cell's groups (``over_groups`` true, group null) come first.
    """
    order: list[tuple[str, str]] = []
    found: dict[tuple[str, str], dict[str, Any]] = {}
    for i, summary in enumerate(summaries):
        metrics = list(summary.get("metrics") or [])
        for row in [*over_groups(summary), *summary.get("rows", [])]:
            names = metrics + [m for m in row.get("metrics", {}) if m not in metrics]
            for metric in names:
                stat = row.get("metrics", {}).get(metric)
                if stat is None:
                    continue
                key = (_row_key(row), metric)
                if key not in found:
                    order.append(key)
                    found[key] = {
                        "label": row.get("label"),
                        "group": row.get("group"),
                        "over_groups": bool(row.get("over_groups")),
                        "metric": metric,
                        "values": [None] * len(summaries),
                        "samples": [None] * len(summaries),
                    }
                found[key]["values"][i] = {
                    "mean": _number(stat.get("mean")),
                    "std": _number(stat.get("std")),
                    "n": int(stat.get("n", 0)),
                }
                found[key]["samples"][i] = _sample(row, metric, summary.get("seed"))
    out = []
    for key in order:
        entry = found[key]
        first = entry["values"][0]
        base = first["mean"] if first else None
        entry["difference"] = [
            None if v is None or v["mean"] is None or base is None else v["mean"] - base for v in entry["values"]
        ]
        samples = entry.pop("samples")
        entry["tests"] = [None] + [_test(samples[0], s) for s in samples[1:]]
        out.append(entry)
    return out
