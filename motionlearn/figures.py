"""Figure builders the protocols share, in the source's style: one overview per protocol.

A protocol's file says which figures it draws (its ``figures`` function composes these); every
builder takes the protocol's summary (``protocols.base.summarize``) and/or its runs' results and
writes PNGs with words for titles and glossary labels (with units) on the axes.

- :func:`metric_bars`: one panel per metric, one bar per cell (± std over runs): the nn tables
  (grouped by robot), nn-capacity (by hidden size).
- :func:`grid_panels`: the haea-grid overview: a row of panels per bits value, population on x,
  one bar per target.
- :func:`per_target_panels`: haea-robots: per target and robot, mean ± std over runs, a panel per
  metric; :func:`robot_summary` the mean over targets per robot.
- :func:`history_bands`: a history (the nearby threshold) per cell as mean with a ± std band.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from motionlearn.plotting import (
    grouped_bars,
    legend_outside,
    mean_band,
    metric_label,
    metric_stats,
    plant_text,
    save,
    subplots,
    summary_rows,
)

_SHORT = {
    "robot.joints": "{} DOF",
    "haea.population": "P {}",
    "haea.bits": "B {}",
    "network.hidden": "hidden {}",
    "training.size": "TS {}",
}


def _value(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_value(x) for x in v) + "]"
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)


def cell_name(params: dict[str, Any]) -> str:
    """``2 DOF, hidden [6,6], TS 60``: a cell's parameters in the source's words."""
    if not params:
        return "default"
    words = []
    for key, value in params.items():
        if key == "robot.plant":
            words.append(f"plant {plant_text(value)}")
            continue
        pattern = _SHORT.get(key)
        words.append(pattern.format(_value(value)) if pattern else f"{key.split('.')[-1]} {_value(value)}")
    return ", ".join(words)


def _protocol_title(summary: dict, what: str) -> str:
    runs = summary.get("runs")
    tail = f", mean ± std over {runs} runs" if runs and runs > 1 else ""
    return f"{summary.get('protocol', '')}: {what}{tail}"


def metric_bars(summary: dict, out_dir, name: str, what: str = "per configuration") -> str | None:
    """Panels side by side, one per metric, one bar per cell with ± std over runs."""
    rows = summary_rows(summary)
    metrics = [m for m in summary.get("metrics", []) if any(m in r["metrics"] for r in rows)]
    if not rows or not metrics:
        return None
    cols = 2 if len(metrics) == 4 else min(3, len(metrics))
    nrows = -(-len(metrics) // cols)
    fig, axes = subplots(nrows, cols, 3.3 * cols + 0.6, 2.9 * nrows + 0.6)
    labels = [cell_name(r["params"]).replace(", ", "\n") for r in rows]
    for k, metric in enumerate(metrics):
        ax = axes[k // cols][k % cols]
        means, stds = metric_stats(rows, metric)
        ax.bar(np.arange(len(rows)), means, yerr=stds, capsize=3, color=[f"C{i}" for i in range(len(rows))],
               error_kw={"lw": 0.8})
        ax.set_xticks(np.arange(len(rows)))
        ax.set_xticklabels(labels, fontsize=7)
        ax.set_ylabel(metric_label(metric), fontsize=8)
        ax.set_xlabel("configuration", fontsize=8)
    for k in range(len(metrics), nrows * cols):
        axes[k // cols][k % cols].set_visible(False)
    fig.suptitle(_protocol_title(summary, what), fontsize=10)
    return save(fig, out_dir, f"{name}_metrics")


def grid_panels(summary: dict, out_dir, name: str, row_key: str = "haea.bits", x_key: str = "haea.population",
                group_label: str = "target") -> str | None:
    """The population x bits overview: a row per ``row_key`` value, a column per metric, x = ``x_key``,
    one bar per group (target) with ± std over runs."""
    rows = [r for r in summary.get("rows", []) if r.get("metrics") and row_key in r["params"] and x_key in r["params"]]
    metrics = list(summary.get("metrics", []))
    if not rows or not metrics:
        return None
    row_values = sorted({r["params"][row_key] for r in rows}, reverse=True)
    x_values = sorted({r["params"][x_key] for r in rows})
    groups = []
    for r in rows:
        g = r["group"][group_label] if r.get("group") else None
        if g not in groups:
            groups.append(g)
    fig, axes = subplots(len(row_values), len(metrics), 3.4 * len(metrics) + 1.6, 2.7 * len(row_values) + 0.8)
    for i, rv in enumerate(row_values):
        for j, metric in enumerate(metrics):
            ax = axes[i][j]
            series = []
            for g in groups:
                picked = []
                for xv in x_values:
                    match = [r for r in rows if r["params"][row_key] == rv and r["params"][x_key] == xv
                             and (r["group"] or {}).get(group_label) == g]
                    picked.append(match[0] if match else {"metrics": {}})
                means, stds = metric_stats(picked, metric)
                series.append((f"{group_label} {g}" if g is not None else "all", means, stds))
            grouped_bars(ax, [_SHORT.get(x_key, "{}").format(_value(v)) for v in x_values], series)
            ax.set_title(_SHORT.get(row_key, row_key + " {}").format(_value(rv)), fontsize=9)
            ax.set_ylabel(metric_label(metric), fontsize=8)
            ax.set_xlabel("population size", fontsize=8)
    legend_outside(axes[0][-1])
    fig.suptitle(_protocol_title(summary, "population × bits per target"), fontsize=10)
    return save(fig, out_dir, f"{name}_overview")


def _group_rows(summary: dict) -> tuple[list[dict], list[str], list[int]]:
    """The per-group rows (targets) of a summary that have metrics, its metrics, and its cells in order."""
    rows = [r for r in summary.get("rows", []) if r.get("metrics") and r.get("group") is not None]
    return rows, list(summary.get("metrics", [])), list(dict.fromkeys(r["cell"] for r in rows))


def per_target_panels(summary: dict, out_dir, name: str, group_label: str = "target") -> str | None:
    """Per target (x) and cell (one series each), mean ± std over runs; a panel per metric."""
    rows, metrics, cells = _group_rows(summary)
    if not rows or not metrics:
        return None
    n_targets = max(int(r["group"][group_label]) for r in rows) + 1
    fig, axes = subplots(len(metrics), 1, max(7.0, 0.22 * n_targets + 3.0), 2.3 * len(metrics) + 0.8, sharex=True)
    width = 0.8 / max(1, len(cells))
    for j, metric in enumerate(metrics):
        ax = axes[j][0]
        for i, c in enumerate(cells):
            cell_rows = sorted((r for r in rows if r["cell"] == c), key=lambda r: r["group"][group_label])
            x = np.array([r["group"][group_label] for r in cell_rows], dtype=float)
            means, stds = metric_stats(cell_rows, metric)
            ax.errorbar(x + (i - (len(cells) - 1) / 2) * width, means, yerr=stds, fmt="o", ms=3, lw=0.8,
                        capsize=2, color=f"C{i}", label=cell_name(cell_rows[0]["params"]))
        ax.set_ylabel(metric_label(metric), fontsize=8)
    axes[-1][0].set_xlabel(f"{group_label} (index)", fontsize=8)
    legend_outside(axes[0][0])
    fig.suptitle(_protocol_title(summary, f"per {group_label}"), fontsize=10)
    return save(fig, out_dir, f"{name}_per_{group_label}")


def robot_summary(summary: dict, out_dir, name: str) -> str | None:
    """Per cell (robot): the mean over targets of each metric, with the spread over targets as a strip."""
    rows, metrics, cells = _group_rows(summary)
    if not rows or not metrics:
        return None
    fig, axes = subplots(1, len(metrics), 3.2 * len(metrics) + 0.6, 3.2)
    rng = np.random.default_rng(0)  # jitter of the strip only
    for j, metric in enumerate(metrics):
        ax = axes[0][j]
        names = []
        for i, c in enumerate(cells):
            means, _ = metric_stats([r for r in rows if r["cell"] == c], metric)
            values = np.array([m for m in means if np.isfinite(m)])
            names.append(cell_name(next(r["params"] for r in rows if r["cell"] == c)))
            if values.size:
                ax.scatter(i + rng.uniform(-0.18, 0.18, values.size), values, s=8, color=f"C{i}", alpha=0.6)
                ax.errorbar(i, values.mean(), yerr=values.std(ddof=1) if values.size > 1 else 0.0, fmt="_",
                            ms=22, mew=2, color="k", capsize=4)
        ax.set_xticks(range(len(cells)))
        ax.set_xticklabels(names, fontsize=8)
        ax.set_ylabel(metric_label(metric), fontsize=8)
        ax.set_xlabel("robot", fontsize=8)
    fig.suptitle(f"{summary.get('protocol', '')}: per-target means (dots) and their mean ± std over targets (bar)",
                 fontsize=10)
    return save(fig, out_dir, f"{name}_summary")


def history_bands(cells: Sequence, runs_of: Callable[[int], list], key: str, out_dir, name: str, *,
                  ylabel: str, xlabel: str, title: str) -> str | None:
    """One panel: per cell, the mean of a run history with a ± 1 std band over runs."""
    series = []
    for cell in cells:
        curves = [res.histories.get(key) for _, res in runs_of(cell.index)]
        curves = [c for c in curves if c]
        if curves:
            series.append((cell, curves))
    if not series:
        return None
    fig, axes = subplots(1, 1, 7.6, 3.8)
    ax = axes[0][0]
    for i, (cell, curves) in enumerate(series):
        mean_band(ax, curves, color=f"C{i}", label=cell_name(cell.overrides))
    ax.set_xlabel(xlabel, fontsize=9)
    ax.set_ylabel(ylabel, fontsize=9)
    legend_outside(ax)
    fig.suptitle(title, fontsize=10)
    return save(fig, out_dir, f"{name}_{key}")
