"""Render an experiment summary (``protocols.base.summarize``) as a table or CSV: the source's mean +- std."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import sys
from dataclasses import dataclass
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


def console(stderr: bool = False, width: int | None = None):
    """A Rich console: ``width`` columns if given; else the terminal's (``COLUMNS`` first, as Rich reads it);
    piped without ``COLUMNS``, 200 columns rather than Rich's 80 (prose wraps there; tables take their own
    width from ``terminal_width``)."""
    from rich.console import Console  # start-up time: the API uses this module's CSV, never rich

    if width is not None:
        return Console(stderr=stderr, width=width)
    probe = Console(stderr=stderr)
    return probe if probe.is_terminal or os.environ.get("COLUMNS") else Console(stderr=stderr, width=200)


def terminal_width(stderr: bool = False) -> int | None:
    """The columns a table may take: ``COLUMNS`` if set, else the terminal's; None when piped (no limit)."""
    columns = os.environ.get("COLUMNS", "")
    if columns.strip().isdigit() and int(columns) > 0:
        return int(columns)
    stream = sys.stderr if stderr else sys.stdout
    if stream.isatty():
        return shutil.get_terminal_size().columns
    return None


@dataclass
class Column:
    """A column of ``fit_table``: its heading, its alignment, and whether it may be left out for width."""

    name: str
    justify: str = "left"
    optional: bool = False


def _tokens(text: str) -> list[str]:
    """The words a cell wraps between: at spaces, a ``±`` kept with the number after it (``1.2 ± 0.3`` wraps
    as ``1.2`` / ``± 0.3``), so no number is ever split."""
    out: list[str] = []
    for word in text.split(" "):
        if out and out[-1] == "±":
            out[-1] += " " + word
        else:
            out.append(word)
    return [w for w in out if w] or [""]


def _wrap(text: str, width: int) -> str:
    """``text``'s lines filled greedily to ``width`` with whole words (a word longer than the width keeps its
    line to itself: the column is as wide as its longest word, ``fit_table`` sees to it)."""
    from rich.cells import cell_len  # start-up time, as in console

    lines: list[str] = []
    for paragraph in text.split("\n"):
        line = ""
        for word in _tokens(paragraph):
            if line and cell_len(line) + 1 + cell_len(word) > width:
                lines.append(line)
                line = word
            else:
                line = f"{line} {word}" if line else word
        lines.append(line)
    return "\n".join(lines)


BORDER = 3
"""Columns a Rich table spends per column beyond its text (one space each side, one rule), plus 1 overall."""


def fit_table(
    columns: list[Column], rows: list[list[str]], *, title: str | None = None, width: int | None = None
) -> tuple[Any, list[str]]:
    """The one table layout of the CLI: a Rich table of plain text that fits ``width`` columns (None: each column
    as wide as its widest cell). Every column is at least as wide as its longest word, so no value and no
    heading is ever cut; cells wrap between words; when even that is too wide, optional columns are left out
    from the last. Returns (table, the names of the columns left out)."""
    from rich.cells import cell_len  # start-up time, as in console
    from rich.table import Table
    from rich.text import Text

    from motionlearn.core.text import printable

    rows = [[printable(c) for c in row] for row in rows]
    heads = [printable(c.name) for c in columns]

    def longest(i: int, measure) -> int:
        return max([measure(heads[i])] + [measure(row[i]) for row in rows])

    natural = [longest(i, lambda t: max(cell_len(line) for line in t.split("\n"))) for i in range(len(columns))]
    least = [
        longest(i, lambda t: max(cell_len(w) for line in t.split("\n") for w in _tokens(line)))
        for i in range(len(columns))
    ]
    keep = list(range(len(columns)))
    if width is not None:
        while sum(least[i] for i in keep) + BORDER * len(keep) + 1 > width and any(columns[i].optional for i in keep):
            keep.remove(max(i for i in keep if columns[i].optional))
    widths = {i: natural[i] for i in keep}
    if width is not None and sum(widths.values()) + BORDER * len(keep) + 1 > width:
        room = max(0, width - BORDER * len(keep) - 1 - sum(least[i] for i in keep))
        widths = {i: least[i] for i in keep}
        for i in sorted(keep, key=lambda i: natural[i] - least[i]):  # the fewest columns wrapped: the nearest first
            grow = min(room, natural[i] - least[i])
            widths[i], room = widths[i] + grow, room - grow
    table = Table(title=Text(printable(title)) if title else None)
    for i in keep:
        table.add_column(
            Text(_wrap(heads[i], widths[i])),
            justify=columns[i].justify,  # type: ignore[arg-type]
            min_width=widths[i],
            max_width=widths[i],
            overflow="fold",
        )
    for row in rows:
        table.add_row(*(Text(_wrap(row[i], widths[i])) for i in keep))
    return table, [columns[i].name for i in range(len(columns)) if i not in keep]


def print_table(
    columns: list[Column], rows: list[list[str]], *, title: str | None = None, hint: str = "--json"
) -> list[str]:
    """``fit_table`` at the terminal's width (``terminal_width``), printed on standard output, with a line under
    it naming the columns left out; returns their names."""
    from rich.console import Console  # start-up time, as in console

    width = terminal_width()
    table, dropped = fit_table(columns, rows, title=title, width=width)
    # piped: the table's own width, never Rich's 80; narrower than the required columns' longest words, the table
    # runs past the terminal's edge rather than cut a value
    needed = sum(c.max_width or 0 for c in table.columns) + BORDER * len(table.columns) + 1
    out = Console(width=max(width, needed) if width else 100_000)
    out.print(table)
    if dropped:
        out.print(
            f"(not shown at {width} columns: {', '.join(dropped)}; a wider terminal, COLUMNS=... or {hint} shows them)",
            markup=False,
            highlight=False,
        )
    return dropped


def fit_line(parts: list[tuple[str, int]], width: int | None, sep: str = ", ") -> str:
    """One line of ``parts`` (text, priority) in their order, joined by ``sep``: while it is wider than ``width``
    (None: no limit), the part of lowest priority (the last of equals) is left out, never cut; the one of highest
    priority stays (a progress line's time to go, ``motionlearn.study.progress.ExperimentProgress.parts``)."""
    keep = [i for i, (part, _) in enumerate(parts) if part]

    def line() -> str:
        return sep.join(parts[i][0] for i in keep)

    while width is not None and len(keep) > 1 and len(line()) > width:
        keep.remove(min(keep, key=lambda i: (parts[i][1], -i)))
    return line()


def cell_rows(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per cell: each metric's mean ± std over the cell's runs. A cell whose runs have groups (targets)
    averages each run's groups first (a run's mean over its targets, what the run itself reports), then over the
    runs; a run's value is that mean only where every group row of the cell has the run's value (the rows'
    ``values`` line up with ``run_indices``), else the pooled values of the groups are averaged."""
    by_cell: dict[int, list[dict[str, Any]]] = {}
    for row in summary["rows"]:
        by_cell.setdefault(row["cell"], []).append(row)
    out = []
    for cell, rows in by_cell.items():
        first = rows[0]
        metrics: dict[str, Any] = {}
        for metric in summary["metrics"]:
            having = [r for r in rows if metric in r["metrics"]]
            if not having:
                continue
            if len(having) == 1:
                metrics[metric] = having[0]["metrics"][metric]
                continue
            runs = first.get("run_indices") or []
            series = [r["metrics"][metric]["values"] for r in having]
            if runs and all(len(v) == len(runs) for v in series):
                values = [_finite_mean([v[k] for v in series]) for k in range(len(runs))]
            else:
                values = [x for v in series for x in v]
            metrics[metric] = _stat(values)
        out.append(
            {
                "cell": cell,
                "label": first["label"],
                "params": first.get("params", {}),
                "runs": first["runs"],
                "group": None,
                "metrics": metrics,
            }
        )
    return out


def _finite_mean(values: list[Any]) -> float | None:
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return sum(finite) / len(finite) if finite else None


def _stat(values: list[Any]) -> dict[str, Any]:
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not finite:
        return {"mean": None, "std": None, "n": 0, "values": values}
    mean = sum(finite) / len(finite)
    std = math.sqrt(sum((v - mean) ** 2 for v in finite) / (len(finite) - 1)) if len(finite) > 1 else 0.0
    return {"mean": mean, "std": std, "n": len(finite), "values": values}


def summary_columns(summary: dict[str, Any], rows: list[dict[str, Any]]) -> tuple[list[Column], list[list[str]]]:
    """``print_table``'s columns and cells of a summary's ``rows`` (``summary["rows"]``, or ``cell_rows``): cell,
    parameters, the group if any, runs, then the metrics in the protocol's order, the first kept longest."""
    has_groups = any(r["group"] for r in rows)
    metrics = summary["metrics"]
    columns = [Column("cell", "right"), Column("parameters")]
    if has_groups:
        columns.append(Column(group_heading(rows)))
    columns.append(Column("runs", "right"))
    columns += [Column(m, "right", optional=i > 0) for i, m in enumerate(metrics)]
    cells = []
    for row in rows:
        line = [str(row["cell"]), row["label"]]
        if has_groups:
            line.append(group_cell(row["group"]))
        line.append(str(row["runs"]))
        line += [mean_std(row["metrics"][m]) if m in row["metrics"] else "-" for m in metrics]
        cells.append(line)
    return columns, cells


def print_summary(summary: dict[str, Any], *, per_target: bool = False, title: str | None = None) -> None:
    """An experiment's results: one line per cell (mean ± std over its runs); with ``per_target``, the summary's
    own rows (one per cell and target) after it. The per-cell table says how its runs were averaged."""
    grouped = any(r["group"] for r in summary["rows"])
    head = title or f"{summary['protocol']}: mean ± std over {summary['runs']} runs (seed {summary['seed']})"
    columns, cells = summary_columns(summary, cell_rows(summary))
    print_table(
        columns,
        cells,
        hint="--format csv",
        title=head + (", each run's mean over its targets first" if grouped else ""),
    )
    if grouped and per_target:
        columns, cells = summary_columns(summary, summary["rows"])
        print_table(columns, cells, hint="--format csv", title=f"per {group_heading(summary['rows'])}: {head}")


def summary_table(summary: dict[str, Any], title: str | None = None):
    """A Rich table of a summary's rows (one per cell and group) at its natural width (``fit_table``)."""
    columns, cells = summary_columns(summary, summary["rows"])
    table, _ = fit_table(
        columns,
        cells,
        title=title or f"{summary['protocol']}: mean ± std over {summary['runs']} runs (seed {summary['seed']})",
    )
    return table


def summary_csv(summary: dict[str, Any]) -> str:
    """One line per row and metric: cell, label, group, metric, mean, std, n, values (JSON)."""
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(["cell", "label", "group", "metric", "mean", "std", "n", "values"])
    for row in summary["rows"]:
        for metric, stat in row["metrics"].items():
            writer.writerow(
                [
                    row["cell"],
                    row["label"],
                    _group_text(row["group"]),
                    metric,
                    stat["mean"],
                    stat["std"],
                    stat["n"],
                    json.dumps(stat["values"]),
                ]
            )
    return buf.getvalue()
