"""Experiments side by side: which spec fields differ, and their summaries aligned row by row.

Pure data on ``ExperimentSpec`` and ``experiment.summarize`` output (no store, no web): the API's
``GET /compare``, the CLI's ``motionlearn compare`` and the dashboard's compare view all read this.

Rows are aligned by what the protocol varies itself (the cell's label, e.g. ``robot.joints=3``, and the
group, e.g. a target), not by cell index: a rerun with another seed or a ``--set`` applied to every cell
lines up cell for cell. The difference of means is each experiment's mean minus the first one's.
"""

from __future__ import annotations

import json
import math
from typing import Any

from motionlearn.spec import ExperimentSpec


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
    return [key for key in keys
            if len({json.dumps(f.get(key, missing), sort_keys=True, default=str) for f in flat}) > 1]


def _row_key(row: dict[str, Any]) -> str:
    return json.dumps([row.get("label"), row.get("group")], sort_keys=True, default=str)


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def align(summaries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (cell label, group, metric) found in any summary, in first-seen order::

        {"label", "group", "metric", "values": [{"mean", "std", "n"} or None per summary],
         "difference": [mean_i - mean_0 or None per summary]}

    ``values[i]`` is None where summary i has no such row or metric (another protocol, another cell).
    """
    order: list[tuple[str, str]] = []
    found: dict[tuple[str, str], dict[str, Any]] = {}
    for i, summary in enumerate(summaries):
        metrics = list(summary.get("metrics") or [])
        for row in summary.get("rows", []):
            names = metrics + [m for m in row.get("metrics", {}) if m not in metrics]
            for metric in names:
                stat = row.get("metrics", {}).get(metric)
                if stat is None:
                    continue
                key = (_row_key(row), metric)
                if key not in found:
                    order.append(key)
                    found[key] = {"label": row.get("label"), "group": row.get("group"), "metric": metric,
                                  "values": [None] * len(summaries)}
                found[key]["values"][i] = {"mean": _number(stat.get("mean")), "std": _number(stat.get("std")),
                                           "n": int(stat.get("n", 0))}
    out = []
    for key in order:
        entry = found[key]
        first = entry["values"][0]
        base = first["mean"] if first else None
        entry["difference"] = [None if v is None or v["mean"] is None or base is None else v["mean"] - base
                               for v in entry["values"]]
        out.append(entry)
    return out
