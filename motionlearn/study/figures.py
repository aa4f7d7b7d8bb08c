"""Figure builders the protocols share, in the source's style: one overview per protocol.

A protocol's file says which figures it draws (its ``figures`` function composes these); every
builder takes the protocol's summary (``protocols.base.summarize``) and/or its runs' results and
writes PNGs in a thesis's style: one quantity per panel, the metric's words (glossary) as the panel's
title and its code name and unit on the y axis (shares as ``share, 0-1``, drawn within [0, 1]); means as
points with their 95 % bootstrap interval as error bars (never bars hanging from 0: fitness is negative);
a cell or series with no value named, with why, in its panel's title rather than left blank.

- :func:`metric_bars`: a panel per metric, a point per cell: the nn tables (grouped by robot),
  nn-capacity (by hidden size).
- :func:`grid_panels`: the haea-grid overview: a panel per metric, population on x, a series per
  (bits, target).
- :func:`per_target_panels`: haea-robots: per target and robot, a panel per metric;
  :func:`robot_summary` the mean over targets per robot.
- :func:`history_bands`: a history (the nearby threshold) per cell as mean with a ± std band.
"""

from __future__ import annotations

import json
from typing import Any, Callable, Sequence

import numpy as np

from motionlearn.learning.diagnostics import GRID_LIMIT, GRID_METRICS, sample_jumps
from motionlearn.core.glossary import is_share, lookup
from motionlearn.study.plotting import (
    INTERVAL_WORDS,
    categorical_x,
    figure_legend,
    interval,
    legend_outside,
    mean_band,
    metric_intervals,
    panel_title,
    plant_text,
    points,
    save,
    subplots,
    summary_rows,
    unit_label,
    wrap,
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


def _protocol_title(summary: dict, what: str, over: str = "runs") -> str:
    runs = summary.get("runs")
    tail = f": points, mean over {runs} {over}; bars, {INTERVAL_WORDS}" if runs and runs > 1 else ""
    return f"{summary.get('protocol', '')}: {what}{tail}"


def _suptitle(fig, text: str, width_in: float) -> None:
    fig.suptitle(wrap(text, max(40, int(width_in * 12))), fontsize=10)


def why_missing(metric: str) -> str:
    """Why a metric can have no value in a cell (the note a panel shows instead of a blank)."""
    if metric in GRID_METRICS:
        return f"not computed, the grid has over 2^{int(np.log2(GRID_LIMIT))} genomes"
    return "no run reported a value"


def _missing_note(metric: str, names: Sequence[str]) -> str | None:
    return f"{', '.join(names)}: {why_missing(metric)}" if names else None


def _tick_names(rows: Sequence[dict]) -> list[str]:
    """Per row, the parameters that differ between the rows (all of them if none differ), a line each."""
    keys = list(dict.fromkeys(k for r in rows for k in r["params"]))
    varying = [k for k in keys if len({json.dumps(r["params"].get(k), sort_keys=True) for r in rows}) > 1]
    shown = varying or keys
    return [cell_name({k: r["params"][k] for k in shown if k in r["params"]}).replace(", ", "\n") for r in rows]


def _grid(n: int, cols_max: int = 3) -> tuple[int, int]:
    cols = 1 if n == 1 else 2 if n in (2, 4) else min(cols_max, n)
    return -(-n // cols), cols


def _hide_spare(axes, used: int, cols: int) -> None:
    for k in range(used, axes.shape[0] * cols):
        axes[k // cols][k % cols].set_visible(False)


def _with_values(rows: Sequence[dict], metrics: Sequence[str]) -> tuple[list[str], str]:
    """The metrics some row has a finite mean of, and a line naming the others (an empty panel is drawn for
    none: the figure's title says which were left out and why)."""

    def has_value(r: dict, m: str) -> bool:
        mean = (r["metrics"].get(m) or {}).get("mean")
        return mean is not None and np.isfinite(mean)

    kept = [m for m in metrics if any(has_value(r, m) for r in rows)]
    left = [m for m in metrics if m not in kept]
    if not left:
        return kept, ""
    words = "; ".join(f"{lookup(m).label} ({m}): {why_missing(m)}" for m in left)
    return kept, f"Not drawn, no value in any cell: {words}."


def _title_with_note(fig, text: str, note: str, width_in: float) -> None:
    _suptitle(fig, text + (f"\n{note}" if note else ""), width_in)


def _exact(metric: str) -> bool:
    """The grid's metrics are exhaustive searches: runs on one target agree because they must."""
    return metric in GRID_METRICS


def _label_metric_panel(ax, metric: str, missing: list[str], width: int = 34) -> None:
    """A metric's panel: its words as the title (with what has no value and why), code name and unit on y, a
    share's axis held to [0, 1]."""
    ax.set_title(panel_title(metric, _missing_note(metric, missing), width=width), fontsize=8.5)
    ax.set_ylabel(unit_label(metric), fontsize=8)
    if is_share(metric):
        ax.set_ylim(-0.05, 1.05)


def metric_bars(summary: dict, out_dir, name: str, what: str = "per configuration") -> str | None:
    """A panel per metric (its words as the title, code name and unit on y), a point per cell: the mean over
    runs with its 95 % bootstrap interval; a cell without a value is named in the panel's title with why."""
    rows = summary_rows(summary)
    metrics = [m for m in summary.get("metrics", []) if any(m in r["metrics"] for r in rows)]
    metrics, note = _with_values(rows, metrics)
    if not rows or not metrics:
        return None
    nrows, cols = _grid(len(metrics))
    panel_w = max(2.9, 0.55 * len(rows) + 1.3)
    width, height = panel_w * cols + 0.3, 2.7 * nrows + 0.9
    fig, axes = subplots(nrows, cols, width, height)
    labels = _tick_names(rows)
    for k, metric in enumerate(metrics):
        ax = axes[k // cols][k % cols]
        means, lows, highs = metric_intervals(rows, metric, _exact(metric))
        for i in range(len(rows)):
            if np.isfinite(means[i]):
                points(ax, [i], means[i : i + 1], lows[i : i + 1], highs[i : i + 1], color=f"C{i % 10}", ms=5)
        categorical_x(ax, labels)
        missing = [labels[i].replace("\n", " ") for i in range(len(rows)) if not np.isfinite(means[i])]
        _label_metric_panel(ax, metric, missing)
        if k + cols >= len(metrics):  # the lowest panel of its column
            ax.set_xlabel("configuration", fontsize=8)
    _hide_spare(axes, len(metrics), cols)
    _title_with_note(fig, _protocol_title(summary, what), note, width)
    return save(fig, out_dir, f"{name}_metrics")


_MARKERS = "osD^v<>"


def grid_panels(
    summary: dict,
    out_dir,
    name: str,
    row_key: str = "haea.bits",
    x_key: str = "haea.population",
    group_label: str = "target",
) -> str | None:
    """The population x bits overview: a panel per metric, population on x, a series per (bits, target): the
    mean over runs with its 95 % bootstrap interval; a bits value with no value of a metric is named in that
    panel's title with why."""
    rows = [r for r in summary.get("rows", []) if r.get("metrics") and row_key in r["params"] and x_key in r["params"]]
    metrics, note = _with_values(rows, list(summary.get("metrics", [])))
    if not rows or not metrics:
        return None
    row_values = sorted({r["params"][row_key] for r in rows})
    x_values = sorted({r["params"][x_key] for r in rows})
    groups = []
    for r in rows:
        g = r["group"][group_label] if r.get("group") else None
        if g not in groups:
            groups.append(g)
    nrows, cols = _grid(len(metrics))
    width, height = 3.3 * cols + 0.3, 2.8 * nrows + 1.2
    fig, axes = subplots(nrows, cols, width, height)
    n_series = len(row_values) * len(groups)
    step = (x_values[1] - x_values[0]) * 0.5 / max(1, n_series) if len(x_values) > 1 else 0.1
    row_word = _SHORT.get(row_key, row_key + " {}")
    for k, metric in enumerate(metrics):
        ax = axes[k // cols][k % cols]
        missing, s = [], 0
        for i, rv in enumerate(row_values):
            drawn = False
            for j, g in enumerate(groups):
                picked = []
                for xv in x_values:
                    match = [
                        r
                        for r in rows
                        if r["params"][row_key] == rv
                        and r["params"][x_key] == xv
                        and (r["group"] or {}).get(group_label) == g
                    ]
                    picked.append(match[0] if match else {"metrics": {}})
                means, lows, highs = metric_intervals(picked, metric, _exact(metric))
                offset = (s - (n_series - 1) / 2) * step
                s += 1
                if not np.isfinite(means).any():
                    continue
                drawn = True
                label = row_word.format(_value(rv)) + (f", {group_label} {g}" if g is not None else "")
                points(
                    ax,
                    np.array(x_values, dtype=float) + offset,
                    means,
                    lows,
                    highs,
                    color=f"C{j % 10}",
                    marker=_MARKERS[i % len(_MARKERS)],
                    label=label,
                    line="-" if i == 0 else "--",
                )
            if not drawn:
                missing.append(row_word.format(_value(rv)))
        ax.set_xticks(x_values)
        _label_metric_panel(ax, metric, missing)
        if k + cols >= len(metrics):
            ax.set_xlabel("population size P (genomes)", fontsize=8)
    _hide_spare(axes, len(metrics), cols)
    figure_legend(fig, axes)
    _title_with_note(fig, _protocol_title(summary, f"population and bits, per {group_label}"), note, width)
    return save(fig, out_dir, f"{name}_overview")


def _group_rows(summary: dict) -> tuple[list[dict], list[str], list[int]]:
    """The per-group rows (targets) of a summary that have metrics, its metrics, and its cells in order."""
    rows = [r for r in summary.get("rows", []) if r.get("metrics") and r.get("group") is not None]
    return rows, list(summary.get("metrics", [])), list(dict.fromkeys(r["cell"] for r in rows))


def _drawn_group_rows(summary: dict) -> tuple[list[dict], list[str], list[int], str]:
    """:func:`_group_rows` with only the metrics that have a value, and the note naming the others."""
    rows, metrics, cells = _group_rows(summary)
    metrics, note = _with_values(rows, metrics)
    return rows, metrics, cells, note


def per_target_panels(summary: dict, out_dir, name: str, group_label: str = "target") -> str | None:
    """Per target (x) and cell (a series each), the mean over runs with its 95 % bootstrap interval; a panel
    per metric, stacked; a cell with no value of a metric is named in that panel's title with why."""
    rows, metrics, cells, note = _drawn_group_rows(summary)
    if not rows or not metrics:
        return None
    n_targets = max(int(r["group"][group_label]) for r in rows) + 1
    width, height = min(11.0, max(7.0, 0.2 * n_targets + 2.5)), 1.75 * len(metrics) + 1.1
    fig, axes = subplots(len(metrics), 1, width, height, sharex=True)
    spread = 0.6 / max(1, len(cells))
    for j, metric in enumerate(metrics):
        ax = axes[j][0]
        missing = []
        for i, c in enumerate(cells):
            cell_rows = sorted((r for r in rows if r["cell"] == c), key=lambda r: r["group"][group_label])
            x = np.array([r["group"][group_label] for r in cell_rows], dtype=float)
            means, lows, highs = metric_intervals(cell_rows, metric, _exact(metric))
            label = cell_name(cell_rows[0]["params"])
            if not np.isfinite(means).any():
                missing.append(label)
                continue
            points(
                ax, x + (i - (len(cells) - 1) / 2) * spread, means, lows, highs, color=f"C{i % 10}", ms=3, label=label
            )
        _label_metric_panel(ax, metric, missing, width=90)
    axes[-1][0].set_xlabel(f"{group_label} (index)", fontsize=8)
    from matplotlib.ticker import MaxNLocator  # matplotlib only when a figure is drawn (plotting's rule)

    axes[-1][0].xaxis.set_major_locator(MaxNLocator(integer=True))
    figure_legend(fig, axes)
    _title_with_note(fig, _protocol_title(summary, f"per {group_label}"), note, width)
    return save(fig, out_dir, f"{name}_per_{group_label}")


def robot_summary(summary: dict, out_dir, name: str) -> str | None:
    """Per cell (robot), a panel per metric: each target's mean over runs (dots) and the mean over targets with
    its 95 % bootstrap interval over targets (black); a robot with no value is named in the title with why."""
    rows, metrics, cells, note = _drawn_group_rows(summary)
    if not rows or not metrics:
        return None
    nrows, cols = _grid(len(metrics))
    width, height = max(2.9, 0.8 * len(cells) + 1.3) * cols + 0.3, 2.7 * nrows + 0.9
    fig, axes = subplots(nrows, cols, width, height)
    rng = np.random.default_rng(0)  # jitter of the strip only
    names = [cell_name(next(r["params"] for r in rows if r["cell"] == c)) for c in cells]
    for k, metric in enumerate(metrics):
        ax = axes[k // cols][k % cols]
        missing = []
        for i, c in enumerate(cells):
            means, _, _ = metric_intervals([r for r in rows if r["cell"] == c], metric, _exact(metric))
            values = means[np.isfinite(means)]
            if not values.size:
                missing.append(names[i])
                continue
            ax.scatter(i + rng.uniform(-0.2, 0.2, values.size), values, s=7, color=f"C{i % 10}", alpha=0.55, lw=0)
            m, low, high = interval(values, is_share(metric))
            points(ax, [i + 0.32], [m], [low], [high], color="k", marker="D", ms=4)
        categorical_x(ax, names, fontsize=8)
        _label_metric_panel(ax, metric, missing)
        if k + cols >= len(metrics):
            ax.set_xlabel("robot", fontsize=8)
    _hide_spare(axes, len(metrics), cols)
    targets = len({r["group"]["target"] for r in rows}) if all("target" in r["group"] for r in rows) else None
    over = f"{targets} targets" if targets else "targets"
    _title_with_note(
        fig,
        f"{summary.get('protocol', '')}: each target's mean over runs (dots); black, their "
        f"mean over {over} with its {INTERVAL_WORDS}",
        note,
        width,
    )
    return save(fig, out_dir, f"{name}_summary")


def history_bands(
    cells: Sequence,
    runs_of: Callable[[int], list],
    key: str,
    out_dir,
    name: str,
    *,
    ylabel: str,
    xlabel: str,
    title: str,
) -> str | None:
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


def jumps_figure(trained: Sequence[dict[str, Any]], joint_limit: float, title: str):
    """One run's incoherence: each training sample's command per joint against its nearest sample's (on the
    diagonal: the same movement for neighbouring targets), coloured by the summed jump, and the jumps'
    histogram (``learning.diagnostics.sample_jumps``). ``trained``: the run's ``records["trained"]``; at
    least two samples (ValueError)."""
    mine, theirs = sample_jumps(list(trained))
    if len(mine) == 0:
        raise ValueError("the run has fewer than two training samples: no neighbour to compare with")
    joints = mine.shape[1]
    limit = float(joint_limit)
    jump = np.abs(mine - theirs).sum(axis=1)
    fig, axes = subplots(1, joints + 1, 3.0 * (joints + 1), 3.3)
    sc = None
    for j in range(joints):
        ax = axes[0, j]
        ax.plot([-limit, limit], [-limit, limit], ls="--", c="0.6", lw=0.8)
        sc = ax.scatter(
            theirs[:, j],
            mine[:, j],
            c=jump,
            cmap="viridis",
            vmin=0,
            vmax=max(1.0, float(jump.max())),
            s=14,
            edgecolors="none",
        )
        ax.set_xlim(-1.05 * limit, 1.05 * limit)
        ax.set_ylim(-1.05 * limit, 1.05 * limit)
        ax.set_aspect("equal")
        ax.set_xlabel(f"nearest sample's q{j + 1} (deg)")
        ax.set_ylabel(f"sample's q{j + 1} (deg)")
    fig.colorbar(sc, ax=axes[0, joints - 1], label="summed jump (deg)", shrink=0.8)
    ax = axes[0, joints]
    ax.hist(jump, bins=min(30, max(5, len(jump) // 4)), color="C1", alpha=0.85)
    ax.axvline(float(jump.mean()), c="C3", lw=1.2)
    ax.set_xlabel("summed jump to the nearest sample (deg)")
    ax.set_ylabel("training samples (count)")
    ax.set_title(f"mean {jump.mean():.0f} deg", fontsize=9)
    fig.suptitle(title, fontsize=9)
    return fig
