"""A metric against a parameter across experiments: points per run, mean and 95 % interval per value.

Reads the long form (``motionlearn.report.export``): one line per run, group and metric, each parameter its own
column. ``x`` names a column (``param.robot.joints``, ``param.network.learning_rate``, ``seed``,
``protocol``...), ``metric`` a metric. Only the lines over a whole run are used (no group), or, for a metric a
protocol reports per group only (per target), each run's mean over its groups: one point per run either way.
Runs whose ``x`` is empty (the experiment leaves the field at its default) take the value ``default`` unless
``default_value`` gives the number. Points of every experiment with the same ``x`` pool into one mean (the
interval: t on the runs, ``motionlearn.report.stats``' rule for one sample).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from motionlearn.report.stats import t_interval

__all__ = ["AcrossError", "across", "across_figure"]


class AcrossError(ValueError):
    """A bad request: ``field`` names what is wrong (``x`` or ``metric``)."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value


def _sort_key(value: str) -> tuple[int, float, str]:
    number = _number(value)
    return (0, number, "") if number is not None and math.isfinite(number) else (1, 0.0, value)


def across(
    header: Sequence[str], lines: Sequence[Sequence[str]], x: str, metric: str, default_value: str | None = None
) -> dict[str, Any]:
    """``{"x", "metric", "points": [{"experiment", "cell", "run", "x", "value"}], "values": [{"x", "n", "mean",
    "std", "ci95"}], "numeric": bool, "columns": [what x can be]}``; ``values`` in the order of x (numbers
    ascending, then text)."""
    column = {name: i for i, name in enumerate(header)}
    choices = [c for c in header if c.startswith("param.")] + ["protocol", "seed", "label"]
    if x not in column:
        raise AcrossError(
            "x", f"x: {x!r} is not a column of these experiments' runs; choose one of " + ", ".join(choices)
        )
    groups = [i for name, i in column.items() if name.startswith("group.")]
    by_run: dict[tuple[str, str, str], dict[str, Any]] = {}
    seen_metric = False
    for line in lines:
        if line[column["metric"]] != metric:
            continue
        seen_metric = True
        key = (line[column["experiment"]], line[column["cell"]], line[column["run"]])
        entry = by_run.setdefault(
            key, {"x": line[column[x]] or (default_value or "default"), "whole": None, "groups": []}
        )
        value = _number(line[column["value"]])
        if value is None:
            continue
        if all(not line[i] for i in groups):
            entry["whole"] = value
        else:
            entry["groups"].append(value)
    if not seen_metric:
        raise AcrossError("metric", f"metric: no run of these experiments reports {metric!r}")
    points = []
    for (experiment, cell, run), entry in by_run.items():
        finite = [v for v in entry["groups"] if math.isfinite(v)]
        value = entry["whole"] if entry["whole"] is not None else (float(np.mean(finite)) if finite else math.nan)
        points.append({"experiment": experiment, "cell": int(cell), "run": int(run), "x": entry["x"], "value": value})
    values = []
    for xv in sorted({p["x"] for p in points}, key=_sort_key):
        sample = np.array([p["value"] for p in points if p["x"] == xv and math.isfinite(p["value"])], dtype=float)
        n = int(sample.size)
        mean: float | None
        if n > 1:
            mean, std, ci = t_interval(sample)
        else:
            mean, std, ci = (float(sample.mean()) if n else None), None, None
        values.append({"x": xv, "n": n, "mean": mean, "std": std, "ci95": ci})
    numeric = all(_number(v["x"]) is not None for v in values)
    return {"x": x, "metric": metric, "points": points, "values": values, "numeric": numeric, "columns": choices}


def across_figure(result: dict[str, Any], path, ylabel: str, xlabel: str | None = None, title: str | None = None):
    """The plot as a PNG: every run a point (jittered a little along a categorical x), each value's mean with its
    95 % interval; returns the path."""
    import matplotlib  # start-up time: matplotlib only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # start-up time, as above

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    draw_across(ax, result, ylabel, xlabel, title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def draw_across(ax, result: dict[str, Any], ylabel: str, xlabel: str | None = None, title: str | None = None) -> None:
    """``across_figure``'s plot on a matplotlib axes."""
    values = result["values"]
    numeric = result["numeric"]
    position = {v["x"]: (float(v["x"]) if numeric else i) for i, v in enumerate(values)}
    rng = np.random.default_rng(0)
    spread = 0.0 if numeric else 0.08
    xs = [position[p["x"]] + rng.uniform(-spread, spread) for p in result["points"]]
    ax.scatter(
        xs, [p["value"] for p in result["points"]], s=10, color="0.55", alpha=0.7, label="a run", edgecolors="none"
    )
    shown = [v for v in values if v["mean"] is not None]
    mx = [position[v["x"]] for v in shown]
    lo = [v["mean"] - v["ci95"][0] if v["ci95"] else 0.0 for v in shown]
    hi = [v["ci95"][1] - v["mean"] if v["ci95"] else 0.0 for v in shown]
    ax.errorbar(
        mx,
        [v["mean"] for v in shown],
        yerr=[lo, hi],
        fmt="o-" if numeric else "o",
        color="C0",
        capsize=4,
        lw=1.4,
        label="mean, 95 % interval",
    )
    if numeric and all(float(v["x"]).is_integer() for v in values):  # robot.joints: 2, 3, 4, never 2.25
        from matplotlib.ticker import MaxNLocator  # start-up time, as above

        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if not numeric:
        ax.set_xticks(range(len(values)))
        ax.set_xticklabels([v["x"] for v in values], fontsize=8)
    ax.set_xlabel(xlabel or result["x"].removeprefix("param."))
    ax.set_ylabel(ylabel)
    ax.set_title(title or f"{result['metric']} against {result['x'].removeprefix('param.')}", fontsize=10)
    ax.legend(fontsize=8, frameon=False)
    ax.grid(alpha=0.3)
