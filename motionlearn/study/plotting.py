"""Matplotlib set-up shared by the protocols' figures: headless PNGs a reader can use as they are.

Every figure: a title in words, axes with units (from :mod:`motionlearn.core.glossary` for metrics),
legends outside the data, at least 800 px wide. :func:`save` writes the figure's title and the
labels of its axes into the PNG's text chunks (``Title``, ``Description`` as JSON), so a test, or a
reader with ``identify -verbose``, can check what a PNG shows without looking at it.

pyplot is imported on first use only: every store, worker and API start imports
the protocols, and none of them draws.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from motionlearn.core.glossary import is_share, lookup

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
    fig, axes = _pyplot().subplots(
        rows, cols, figsize=(max(MIN_WIDTH_IN, width), height), dpi=DPI, squeeze=False, layout="constrained", **kw
    )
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
    return save_as(fig, out / f"{name}.png")


def save_as(fig, path: str | Path) -> str:
    """Write the figure to ``path`` (PNG or SVG by its suffix) with its title and axes' labels in its metadata
    (a PNG's text chunks; an SVG's title and description), then close it."""
    path = Path(path)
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


def unit_label(name: str) -> str:
    """A panel's short y label, the metric's code name and unit: ``DT_m (mu)``, ``f_m (no unit)``,
    ``seeded_success (share, 0-1)``; the words go in the panel's title (:func:`panel_title`)."""
    entry = lookup(name)
    unit = "share, 0–1" if is_share(name) else entry.unit or "no unit"
    return f"{name} ({unit})"


def wrap(text: str, width: int = 34) -> str:
    """``text`` in lines of at most ``width`` characters, its own line breaks kept."""
    return "\n".join("\n".join(textwrap.wrap(line, width)) or line for line in text.split("\n"))


def panel_title(name: str, missing: str | None = None, width: int = 34) -> str:
    """A panel's title: the metric's words from the glossary, wrapped; ``missing`` (a note on what has no
    value and why) on lines of its own."""
    title = wrap(lookup(name).label, width)
    return f"{title}\n{wrap(missing, width + 8)}" if missing else title


def legend_outside(ax, **kw) -> None:
    """The legend to the right of the axes, never over the data."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(
            handles,
            labels,
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            borderaxespad=0.0,
            fontsize=kw.pop("fontsize", 8),
            frameon=False,
            **kw,
        )


def figure_legend(fig, axes, ncol: int = 4) -> None:
    """One legend for the figure, under its panels: every labelled series of any panel, once."""
    found: dict = {}
    for ax in np.ravel(axes):
        for handle, label in zip(*ax.get_legend_handles_labels()):
            found.setdefault(label, handle)
    if found:
        fig.legend(
            list(found.values()),
            list(found),
            loc="outside lower center",
            ncol=min(ncol, len(found)),
            fontsize=8,
            frameon=False,
        )


def legend_below(fig, ax, ncol: int = 3) -> None:
    """One legend for the whole figure, under the axes."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(
            handles, labels, loc="lower center", ncol=ncol, fontsize=8, frameon=False, bbox_to_anchor=(0.5, -0.02)
        )


# ------------------------------------------------------------------ shapes


def mean_band(
    ax,
    curves: Sequence[Sequence[float]],
    color: str = "C0",
    label: str = "mean over runs",
    band_label: str | None = None,
) -> int:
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


INTERVAL_WORDS = "95 % intervals of the mean (bootstrap; Wilson score for 0/1 shares)"
"""What every figure's error bars are (:func:`interval`); figure titles say it."""
_RESAMPLES = 2000
_Z95 = 1.959963984540054


def wilson(share: float, n: int, z: float = _Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial share ``share`` = k / n (Wilson 1927): within [0, 1] by
    construction, and of non-zero width at 0 and 1 (0 of 10 gives [0, 0.278], not [0, 0])."""
    if n <= 0:
        return np.nan, np.nan
    centre = (share + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(share * (1 - share) / n + z * z / (4 * n * n))
    # the share itself always inside (at 0 and 1 rounding would leave it a hair outside)
    return float(max(0.0, min(share, centre - half))), float(min(1.0, max(share, centre + half)))


def interval(
    values: Sequence[float] | None,
    share: bool = False,
    *,
    mean: float | None = None,
    std: float | None = None,
    n: int | None = None,
    exact: bool = False,
) -> tuple[float, float, float]:
    """(mean, low, high): the mean of ``values`` and its 95 % interval.

    - a share whose values are 0/1 outcomes (``settled``, a target's ``f_min_feasible``): the Wilson score
      interval of k successes in n (:func:`wilson`), within [0, 1] and never of zero width, unless ``exact``
      (a value computed exactly, the grid's: its runs agree because they must, not by chance) and all equal;
    - any other values: the 95 % percentile bootstrap (2,000 resamples, a fixed seed: the same figure every
      time); a bootstrap mean never leaves [min, max], so a share of fractions stays in [0, 1]; identical
      values (a deterministic outcome) give a zero-width interval;
    - no values (an older summary: ``mean``, ``std``, ``n`` only): for a share the Wilson interval of ``mean``
      at ``n``, else the normal interval mean ± 1.96 std / sqrt(n).

    NaNs (a run that reported none) are left out; none left: three NaNs."""
    v = np.asarray([np.nan if x is None else x for x in (() if values is None else values)], dtype=float)
    v = v[np.isfinite(v)]
    if v.size:
        m = float(v.mean())
        identical = bool(np.all(v == v[0]))
        if share and np.all((v == 0.0) | (v == 1.0)) and not (exact and identical):
            low, high = wilson(m, v.size)
            return m, low, high
        if v.size == 1 or identical:
            return m, m, m
        rng = np.random.default_rng(0)
        boot = v[rng.integers(0, v.size, size=(_RESAMPLES, v.size))].mean(axis=1)
        low, high = np.percentile(boot, [2.5, 97.5])
        return m, float(min(low, m)), float(max(high, m))
    if mean is None or not np.isfinite(mean):
        return np.nan, np.nan, np.nan
    count = max(1, int(n or 1))
    if share:
        low, high = wilson(min(1.0, max(0.0, float(mean))), count)
        return float(mean), low, high
    half = _Z95 * float(std or 0.0) / np.sqrt(count)
    return float(mean), float(mean - half), float(mean + half)


def metric_intervals(
    rows: Iterable[dict], metric: str, exact: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row (cell or target of a summary): the mean of ``metric`` over runs and its interval (:func:`interval`;
    ``exact``: the metric is computed exactly, so runs that agree give no interval)."""
    out = []
    for r in rows:
        stat = r["metrics"].get(metric) or {}
        out.append(
            interval(
                stat.get("values"),
                is_share(metric),
                mean=stat.get("mean"),
                std=stat.get("std"),
                n=stat.get("n"),
                exact=exact,
            )
        )
    if not out:
        return np.array([]), np.array([]), np.array([])
    means, lows, highs = (np.array(c, dtype=float) for c in zip(*out))
    return means, lows, highs


def points(
    ax,
    x,
    means,
    lows,
    highs,
    *,
    color: str = "C0",
    label: str | None = None,
    marker: str = "o",
    ms: float = 4,
    line: str = "none",
) -> None:
    """Means as points with their interval as error bars (never bars from 0: a fitness is negative)."""
    means, lows, highs = (np.asarray(a, dtype=float) for a in (means, lows, highs))
    yerr = np.vstack([np.clip(means - lows, 0, None), np.clip(highs - means, 0, None)])
    yerr = np.nan_to_num(yerr)
    ax.errorbar(
        x, means, yerr=yerr, fmt=marker, ls=line, ms=ms, lw=1.0, elinewidth=0.9, capsize=2.5, color=color, label=label
    )


def categorical_x(ax, labels: Sequence[str], fontsize: float = 7.5) -> None:
    """Ticks at 0..n-1 named by ``labels``, with a little room either side. A label wider than its share of the
    panel (at about 0.6 em a character) is wrapped at spaces and hyphens, and the font made smaller if a word
    alone is still too wide (down to 5.5 pt), so that neighbouring labels never overlap."""
    import textwrap

    ax.set_xticks(np.arange(len(labels)))
    width_pt = ax.get_position().width * ax.figure.get_figwidth() * 72
    room = width_pt / max(1, len(labels))  # points per label
    lines = [line for label in labels for line in str(label).split("\n")]
    widest = max((len(line) for line in lines), default=0)
    if labels and widest * 0.6 * fontsize > room:
        chars = max(4, int(room / (0.6 * fontsize)))
        wrapped = [
            "\n".join(
                part
                for line in str(label).split("\n")
                for part in (textwrap.wrap(line, chars, break_on_hyphens=True) or [""])
            )
            for label in labels
        ]
        longest = max(len(part) for label in wrapped for part in label.split("\n"))
        fontsize = max(5.5, min(fontsize, room / (0.6 * longest)))
        labels = wrapped
    ax.set_xticklabels(labels, fontsize=fontsize)
    ax.set_xlim(-0.6, len(labels) - 0.4)


def grouped_points(ax, groups: Sequence[str], series: Sequence[tuple[str, Sequence, Sequence, Sequence]]) -> None:
    """``series`` (label, means, lows, highs) side by side for each group, points with interval bars."""
    k = max(1, len(series))
    width = 0.7 / k
    x = np.arange(len(groups))
    for i, (label, means, lows, highs) in enumerate(series):
        points(ax, x + (i - (k - 1) / 2) * width, means, lows, highs, color=f"C{i}", label=label)
    categorical_x(ax, groups, fontsize=8)


def summary_rows(summary: dict) -> list[dict]:
    """The per-cell rows (no per-group rows) of a protocol summary that have metrics."""
    return [r for r in summary.get("rows", []) if r.get("metrics") and r.get("group") is None]
