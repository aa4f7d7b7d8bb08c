"""Render an experiment summary (``protocols.base.summarize``) as a table or CSV: the source's mean +- std."""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Any


def fmt(x: float) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if math.isinf(x):
        return "inf"
    if x == 0:
        return "0"
    if abs(x) >= 1000 or abs(x) < 0.01:
        return f"{x:.3g}"
    return f"{x:.4g}" if abs(x) >= 1 else f"{x:.4f}"


def mean_std(stat: dict[str, Any]) -> str:
    return f"{fmt(stat['mean'])} ± {fmt(stat['std'])}" if stat.get("n", 0) > 1 else fmt(stat["mean"])


def _group_text(group: dict[str, Any] | None) -> str:
    """``target=0 x=89.6 y=10.5`` -> ``0 (89.6, 10.5)``; other keys as k=v."""
    if not group:
        return ""
    rest = {k: v for k, v in group.items() if k not in ("x", "y")}
    text = " ".join(str(v) if len(rest) == 1 else f"{k}={v}" for k, v in rest.items())
    if "x" in group and "y" in group:
        text += f" ({float(group['x']):.1f}, {float(group['y']):.1f})"
    return text


WHOLE_RUN = "(whole run)"
"""The group column of a grouped table's row over the whole run (``group`` None)."""


def group_heading(rows: list[dict[str, Any]]) -> str:
    """The group column's heading: the first key of the first row's group (``target``), else ``group``."""
    return next((next(iter(r["group"])) for r in rows if r.get("group")), "group")


def group_cell(group: dict[str, Any] | None) -> str:
    """A grouped table's group column: the group's text, or ``(whole run)`` for the row without one."""
    return _group_text(group) if group else WHOLE_RUN


def console(stderr: bool = False):
    """A Rich console that does not squeeze tables into 80 columns when output is piped."""
    from rich.console import Console  # start-up time: the API uses this module's CSV, never rich

    probe = Console(stderr=stderr)
    return probe if probe.is_terminal else Console(stderr=stderr, width=200)


def summary_table(summary: dict[str, Any], title: str | None = None):
    """A Rich table: one row per cell (and group), one column per metric as mean ± std."""
    from rich.table import Table  # start-up time, as above
    from rich.text import Text

    from motionlearn.core.text import printable

    table = Table(title=Text(printable(
        title or f"{summary['protocol']}: mean ± std over {summary['runs']} runs (seed {summary['seed']})")))
    has_groups = any(r["group"] for r in summary["rows"])
    table.add_column("cell", justify="right")
    table.add_column("parameters")
    if has_groups:
        table.add_column(group_heading(summary["rows"]))
    table.add_column("runs", justify="right")
    for metric in summary["metrics"]:
        table.add_column(metric, justify="right")
    for row in summary["rows"]:
        cells = [str(row["cell"]), row["label"]]
        if has_groups:
            cells.append(group_cell(row["group"]))
        cells.append(str(row["runs"]))
        cells += [mean_std(row["metrics"][m]) if m in row["metrics"] else "-" for m in summary["metrics"]]
        table.add_row(*(Text(printable(c)) for c in cells))   # plain text: no markup, no control character
    return table


def summary_csv(summary: dict[str, Any]) -> str:
    """One line per row and metric: cell, label, group, metric, mean, std, n, values (JSON)."""
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(["cell", "label", "group", "metric", "mean", "std", "n", "values"])
    for row in summary["rows"]:
        for metric, stat in row["metrics"].items():
            writer.writerow(
                [row["cell"], row["label"], _group_text(row["group"]), metric, stat["mean"], stat["std"], stat["n"],
                 json.dumps(stat["values"])]
            )
    return buf.getvalue()
