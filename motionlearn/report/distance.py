"""What the distance depends on (issue 24 item 6): an ablation's figures that explain the networks' test
distance, side by side over the nn protocols, one row per field value and robot.

For each alternative of a field at a robot (``robot.joints``), against the default on the same seeds:
``DT_m`` of every nn protocol the plan holds, ``TS_Total`` of each, the ratio of nn-independent's to
nn-dependent's ``TS_Total`` and ``neighbour_jump_deg`` of each; each as default -> alternative (means over the
runs) with the paired Wilcoxon p (``stats.paired_stats``).

The ratio is per run: run r of nn-independent and of nn-dependent share the experiment seed's r-th run seed,
so the same training and test targets (the protocols differ only in the network structure), and
``TS_Total(independent, r) / TS_Total(dependent, r)`` is one paired value per run; the source describes the
independent structure as keeping more samples (a ratio above 1), the faithful report has it below.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from motionlearn.report.stats import paired_stats
from motionlearn.report.tables import fmt

if TYPE_CHECKING:
    from motionlearn.report.ablations import Plan, RunMetrics

__all__ = ["COLUMNS", "RATIO", "summary", "markdown"]

INDEPENDENT, DEPENDENT = "nn-independent", "nn-dependent"
RATIO = "TS_Total independent / dependent"
COLUMNS = (("DT_m", "DT_m (mu)"), ("TS_Total", "TS_Total"), ("neighbour_jump_deg", "jump (deg)"))
"""The metrics of the table, each for every nn protocol of the plan, and their headings."""


def _values(metrics: RunMetrics, cell: int, runs: int, metric: str) -> list[float | None]:
    return [metrics.get((cell, r), {}).get(metric) for r in range(runs)]


def _ratio(num: list[float | None], den: list[float | None]) -> list[float | None]:
    out: list[float | None] = []
    for a, b in zip(num, den):
        ok = a is not None and b is not None and math.isfinite(a) and math.isfinite(b) and b > 0
        out.append(a / b if ok else None)  # type: ignore[operator]
    return out


def summary(plan: Plan, metrics: dict[str, RunMetrics]) -> list[dict[str, Any]]:
    """One entry per (field, alternative, robot): ``{"field", "value", "default", "joints", "metrics":
    {protocol: {metric: paired stats}}, "ratio": paired stats or None}``; ``metrics`` as ``ablations.analyse``'s
    (each experiment's ``spec.to_json()`` to its runs' metrics). Protocols the plan has not (or that lack a
    metric) are left out; the ratio needs both nn-independent and nn-dependent."""
    baselines = {key: metrics.get(spec.to_json(), {}) for key, spec in plan.baselines.items()}
    groups: dict[tuple[str, int], list[Any]] = {}
    for ab in plan.ablations:
        if ab.cell.protocol.startswith("nn-"):
            groups.setdefault((ab.field, ab.cell.joints), []).append(ab)
    out = []
    for (field, joints), abs_ in groups.items():
        values = list(dict.fromkeys(_key(v) for ab in abs_ for v in ab.values))
        for shown in values:
            per: dict[str, dict[str, Any]] = {}
            sides: dict[str, tuple[list[float | None], list[float | None]]] = {}
            default = None
            for ab in abs_:
                index = next((i for i, v in enumerate(ab.values) if _key(v) == shown), None)
                if index is None:
                    continue
                default = ab.default
                base, alt = baselines[ab.cell], metrics.get(ab.spec.to_json(), {})
                stats = {}
                for metric, _ in COLUMNS:
                    st = paired_stats(_values(base, 0, plan.runs, metric), _values(alt, index, plan.runs, metric))
                    if st["n"]:
                        stats[metric] = st
                per[ab.cell.protocol] = stats
                sides[ab.cell.protocol] = (
                    _values(base, 0, plan.runs, "TS_Total"),
                    _values(alt, index, plan.runs, "TS_Total"),
                )
            ratio = None
            if INDEPENDENT in sides and DEPENDENT in sides:
                st = paired_stats(
                    _ratio(sides[INDEPENDENT][0], sides[DEPENDENT][0]),
                    _ratio(sides[INDEPENDENT][1], sides[DEPENDENT][1]),
                )
                ratio = st if st["n"] else None
            value = next(v for ab in abs_ for v in ab.values if _key(v) == shown)
            out.append(
                {"field": field, "value": value, "default": default, "joints": joints, "metrics": per, "ratio": ratio}
            )
    return out


def _key(value: Any) -> str:
    return repr(value)


def _p(p: float | None) -> str:
    if p is None:
        return "-"
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def _cell(st: dict[str, Any] | None) -> str:
    """``default -> alternative (p)``, or "-" where the metric is missing."""
    if not st or st["default"]["mean"] is None:
        return "-"
    return f"{fmt(st['default']['mean'])} -> {fmt(st['alternative']['mean'])} ({_p(st['p'])})"


def markdown(entries: list[dict[str, Any]]) -> list[str]:
    """The section of ABLATIONS.md: one table, rows by robot then field; empty when no nn cell was ablated."""
    if not entries:
        return []
    protocols = [p for p in (INDEPENDENT, DEPENDENT, "nn-seeded") if any(p in e["metrics"] for e in entries)]
    heads = [f"{label} {p.removeprefix('nn-')}" for metric, label in COLUMNS for p in protocols]
    lines = [
        "",
        "## What the distance depends on",
        "",
        "Per field value and robot, default -> alternative (means over the paired runs) and the Wilcoxon p, "
        "for each nn protocol: the test distance, the samples kept, the neighbour jump; and the ratio of "
        "nn-independent's TS_Total to nn-dependent's, per run (both share run r's targets).",
        "",
        "| field = value (default) | DOF | " + " | ".join(heads) + f" | {RATIO} |",
        "|---|---:|" + "---:|" * (len(heads) + 1),
    ]
    for e in sorted(entries, key=lambda e: (e["joints"], e["field"], _key(e["value"]))):
        cells = [_cell(e["metrics"].get(p, {}).get(metric)) for metric, _ in COLUMNS for p in protocols]
        name = f"`{e['field']}` = {_show(e['value'])} ({_show(e['default'])})"
        lines.append("| " + " | ".join([name, str(e["joints"]), *cells, _cell(e["ratio"])]) + " |")
    return lines


def _show(value: Any) -> str:
    return str(value).replace("|", "\\|")
