"""Matplotlib set-up shared by the protocols' figures: headless PNGs a reader can use as they are.

Every figure: a title in words, axes with units (from :mod:`motionlearn.glossary` for metrics),
legends outside the data, at least 800 px wide. :func:`save` writes the figure's title and the
labels of its axes into the PNG's text chunks (``Title``, ``Description`` as JSON), so a test, or a
reader with ``identify -verbose``, can check what a PNG shows without looking at it.

pyplot is imported on first use only: every store, worker and API start imports
the protocols, and none of them draws.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from motionlearn.glossary import lookup

DPI = 150
MIN_WIDTH_IN = 5.6
"""Inches: 840 px at DPI, readable when a report page shows the PNG at its own width."""


def _pyplot():
    import matplotlib  # start-up time: matplotlib only when a figure is drawn

    matplotlib.use("Agg")  # no display on servers and CI
    import matplotlib.pyplot as plt  # after the backend is chosen

    return plt


def figure(width: float = 6.4, height: float = 4.0):
    fig, ax = _pyplot().subplots(figsize=(max(MIN_WIDTH_IN, width), height), dpi=DPI, layout="constrained")
    return fig, ax


def subplots(rows: int, cols: int, width: float, height: float, **kw):
    """A grid of axes (always a 2-D array), at the figures' size and resolution."""
    fig, axes = _pyplot().subplots(rows, cols, figsize=(max(MIN_WIDTH_IN, width), height), dpi=DPI,
                                   squeeze=False, layout="constrained", **kw)
    return fig, axes


def _labels(fig) -> dict:
    title = fig._suptitle.get_text() if getattr(fig, "_suptitle", None) is not None else ""
    axes = []
    for ax in fig.get_axes():
        if not ax.get_visible() or not ax.has_data():
            continue
        axes.append({"title": ax.get_title(), "xlabel": ax.get_xlabel(), "ylabel": ax.get_ylabel()})
    return {"title": title, "axes": axes}


def save(fig, out_dir: str | Path, name: str) -> str:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.png"
    labels = _labels(fig)
    title = labels["title"] or next((a["title"] for a in labels["axes"] if a["title"]), "")
    fig.savefig(path, bbox_inches="tight", metadata={"Title": title, "Description": json.dumps(labels)})
    _pyplot().close(fig)
    return str(path)


# ------------------------------------------------------------------ words


_SUPERSCRIPT_2 = "\u00b2"


def _coef(value: float) -> str:
    return f"{float(value):g}"


def plant_text(plant) -> str:
    """``4/(s²+12s+4)``: a motor plant ``num / (s^2 + a1 s + a0)`` as its transfer function."""
    get = plant.get if isinstance(plant, dict) else lambda k: getattr(plant, k)
    num, a1, a0 = float(get("num")), float(get("a1")), float(get("a0"))
    parts = [f"s{_SUPERSCRIPT_2}"]
    if a1:
        parts.append(f"{'+' if a1 > 0 else '-'}{_coef(abs(a1))}s")
    if a0:
        parts.append(f"{'+' if a0 > 0 else '-'}{_coef(abs(a0))}")
    return f"{_coef(num)}/({''.join(parts)})"


def metric_label(name: str) -> str:
    """Axis label of a metric from the glossary: ``median distance to target DT_m (mu)``."""
    return lookup(name).axis_label


def legend_outside(ax, **kw) -> None:
    """The legend to the right of the axes, never over the data."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                  fontsize=kw.pop("fontsize", 8), frameon=False, **kw)


def legend_below(fig, ax, ncol: int = 3) -> None:
    """One legend for the whole figure, under the axes."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8, frameon=False,
                   bbox_to_anchor=(0.5, -0.02))


# ------------------------------------------------------------------ shapes


def mean_band(ax, curves: Sequence[Sequence[float]], color: str = "C0", label: str = "mean over runs",
              band_label: str | None = None) -> int:
    """Mean of curves of possibly different lengths (up to the shortest) with a ±1 std band; returns n."""
    arrays = [np.asarray(c, dtype=float) for c in curves if len(c)]
    if not arrays:
        return 0
    n = min(a.size for a in arrays)
    stack = np.stack([a[:n] for a in arrays])
    x = np.arange(1, n + 1)
    m, sd = stack.mean(axis=0), stack.std(axis=0)
    ax.plot(x, m, c=color, lw=1.6, label=f"{label} ({len(arrays)} runs)")
    ax.fill_between(x, m - sd, m + sd, color=color, alpha=0.22, lw=0, label=band_label)
    return n


def grouped_bars(ax, groups: Sequence[str], series: Sequence[tuple[str, Sequence[float], Sequence[float]]]) -> None:
    """Bars of ``series`` (label, means, stds) side by side for each group, with ± std error bars."""
    k = max(1, len(series))
    width = 0.8 / k
    x = np.arange(len(groups))
    for i, (label, means, stds) in enumerate(series):
        ax.bar(x + (i - (k - 1) / 2) * width, means, width, yerr=stds, capsize=3, color=f"C{i}",
               label=label, error_kw={"lw": 0.8})
    ax.set_xticks(x)
    ax.set_xticklabels(groups, fontsize=8)


def summary_rows(summary: dict) -> list[dict]:
    """The per-cell rows (no per-group rows) of a protocol summary that have metrics."""
    return [r for r in summary.get("rows", []) if r.get("metrics") and r.get("group") is None]


def metric_stats(rows: Iterable[dict], metric: str) -> tuple[list[float], list[float]]:
    means, stds = [], []
    for r in rows:
        stat = r["metrics"].get(metric) or {}
        mean = stat.get("mean")  # None where results.json wrote a NaN (JSON has none)
        means.append(np.nan if mean is None else float(mean))
        stds.append(float(stat.get("std") or 0.0))
    return means, stds
