"""The reproduction report: ``REPORT.md`` (tables, figures, specs, wall times, assumptions) and ``results.json``.

``motionlearn reproduce`` (services/studies/reproduce.py) runs every protocol of MODEL.md
section 5, rebuilds each run's ``RunResult`` from the service, and hands one
``ExperimentEntry`` per protocol to ``write_report``. Everything here is the
science side: it draws the protocols' own ``figures`` functions unchanged,
summarizes with ``protocols.base.summarize`` and never imports the web, the
database or Ray (package versions are read from their metadata).

Layout of the output folder::

    REPORT.md            the report (Markdown, figures linked relatively)
    results.json         every table's numbers, for machines to compare
    figures/<protocol>/  the PNG figures of each protocol
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from motionlearn.core.glossary import legend_lines
from motionlearn.core.digest import config_digest
from motionlearn.study.experiment import plan, stat, summarize
from motionlearn.search.fitness import DEFAULT_T_MMAX
from motionlearn.study.protocols.registry import PROTOCOLS, get_protocol
from motionlearn.core.results import Cell, RunResult, json_finite
from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.network import other_learner_paths
from motionlearn.core.paths import get_path
from motionlearn.report.assumptions import ASSUMPTIONS, EVERY, Assumption
from motionlearn.report.environment import PACKAGES, environment
from motionlearn.report.tables import fmt, group_cell, group_heading

REPORT_FORMAT = "motionlearn.reproduce/1"

# ------------------------------------------------------------------ what a protocol's experiment gave


@dataclass
class ExperimentEntry:
    """One protocol's experiment: its spec, where it ran, its runs' results and its figures."""

    protocol: str
    spec: dict[str, Any]
    """The experiment spec as JSON (protocol, runs, seed, set...), exactly as submitted."""
    cells: list[Cell]
    results: dict[tuple[int, int], RunResult]
    summary: dict[str, Any]
    experiment_id: str | None = None
    status: str = "succeeded"
    created_at: str | None = None
    finished_at: str | None = None
    wall_seconds: float | None = None
    """finished_at - created_at (the API's timestamps)."""
    run_seconds: dict[tuple[int, int], float] = field(default_factory=dict)
    """Each succeeded run's own wall time (in its task)."""
    reused: bool = False
    """The experiment existed already (same idempotency key): nothing was recomputed."""
    error: str | None = None
    figures: list[str] = field(default_factory=list)
    """Written PNGs, relative to the report's folder."""
    figure_error: str | None = None
    carried_from: dict[str, Any] | None = None
    """Taken from an earlier report's results.json (``carried_entries``): its folder, when and by which commit
    it was made. The entry then has its tables and figures but no runs (``results`` is empty)."""
    runs_succeeded: int | None = None
    """The succeeded runs, where ``results`` does not hold them (a carried entry)."""


def make_entry(
    spec: ExperimentSpec | dict[str, Any], results: dict[tuple[int, int], RunResult], **fields: Any
) -> ExperimentEntry:
    """An entry with its cells and the source-style summary computed here from the results."""
    spec = spec if isinstance(spec, ExperimentSpec) else ExperimentSpec.model_validate(spec)
    cells = plan(spec)
    return ExperimentEntry(
        protocol=spec.protocol,
        spec=spec.model_dump(mode="json"),
        cells=cells,
        results=results,
        summary=summarize(spec, results, cells),
        **fields,
    )


def render_figures(entry: ExperimentEntry, out_dir: Path) -> list[str]:
    """The protocol's own figures, in ``out_dir/figures/<protocol>/``; paths relative to ``out_dir``.

    A figures function that fails does not lose the report: its error is recorded in the entry.
    """
    protocol = get_protocol(entry.protocol)
    entry.figures = []
    if protocol.figures is None or not entry.results:
        return entry.figures
    folder = Path(out_dir) / "figures" / entry.protocol
    try:
        paths = protocol.figures(entry.summary, entry.results, entry.cells, folder)
    except Exception as exc:  # noqa: BLE001 - a report without one figure beats no report
        entry.figure_error = f"{type(exc).__name__}: {exc}"
        paths = []
    entry.figures = [os.path.relpath(p, out_dir) for p in paths]
    return entry.figures


# ------------------------------------------------------------------ results.json


def run_seconds_by_cell(entry: ExperimentEntry) -> list[dict[str, Any]]:
    """Per cell: mean, std and values of the runs' own wall times (seconds)."""
    out = []
    for cell in entry.cells:
        values = [
            entry.run_seconds[(cell.index, r)]
            for r in range(entry.spec["runs"])
            if (cell.index, r) in entry.run_seconds
        ]
        out.append({"cell": cell.index, "label": cell.label, **stat(values)})
    return out


def protocol_document(entry: ExperimentEntry) -> dict[str, Any]:
    summary = entry.summary
    return {
        "experiment_id": entry.experiment_id,
        "status": entry.status,
        "error": entry.error,
        "reused": entry.reused,
        "spec": entry.spec,
        "seed": entry.spec.get("seed"),
        "runs": entry.spec.get("runs"),
        "runs_succeeded": entry.runs_succeeded if entry.runs_succeeded is not None else len(entry.results),
        "carried_from": entry.carried_from,
        "cells": [
            {"index": c.index, "label": c.label, "params": c.overrides, "config_digest": config_digest(c.config)}
            for c in entry.cells
        ],
        "created_at": entry.created_at,
        "finished_at": entry.finished_at,
        "wall_seconds": entry.wall_seconds,
        "run_seconds_total": sum(entry.run_seconds.values()) if entry.run_seconds else None,
        "run_seconds": run_seconds_by_cell(entry),
        "metrics": summary["metrics"],
        "rows": [
            {
                "cell": row["cell"],
                "label": row["label"],
                "params": row["params"],
                "group": row["group"],
                "runs": row["runs"],
                "metrics": row["metrics"],
            }
            for row in summary["rows"]
        ],
        "figures": entry.figures,
        "figure_error": entry.figure_error,
    }


def results_document(entries: list[ExperimentEntry], env: dict[str, Any], meta: dict[str, Any]) -> dict[str, Any]:
    """Every table's numbers: per protocol and row, the parameters and per metric mean, std, n and per-run values."""
    return json_finite(
        {
            "format": REPORT_FORMAT,
            "generated_at": meta.get("generated_at"),
            "invocation": {k: v for k, v in meta.items() if k != "generated_at"},
            "environment": env,
            "protocols": {e.protocol: protocol_document(e) for e in entries},
            "assumptions": [
                {
                    "name": a.name,
                    "choice": a.choice,
                    "field": a.field,
                    "where": a.where,
                    "affects": list(a.affects),
                    "figures": a.figures,
                    "values": _assumption_values(a, entries),
                }
                for a in ASSUMPTIONS
            ],
        }
    )


# ------------------------------------------------------------------ REPORT.md


def _md(text: Any) -> str:
    """A Markdown table cell."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def _seconds(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    if value < 10:
        return f"{value:.2f} s"
    if value < 120:
        return f"{value:.1f} s"
    if value < 7200:
        return f"{value / 60:.1f} min"
    return f"{value / 3600:.2f} h"


def _mean_std(s: dict[str, Any]) -> str:
    if s.get("n", 0) == 0:
        return "-"
    return f"{fmt(s['mean'])} ± {fmt(s['std'])}" if s["n"] > 1 else fmt(s["mean"])


def markdown_table(summary: dict[str, Any], group_label: str | None = None) -> str:
    """The source-style table: one row per cell (and group), mean ± std over runs per metric."""
    rows = summary["rows"]
    if not rows:
        return "_no succeeded runs_\n"
    has_groups = any(r["group"] for r in rows)
    head = ["cell", "parameters"]
    if has_groups:
        head.append(group_label or group_heading(rows))
    head += ["runs", *summary["metrics"]]
    lines = [
        "| " + " | ".join(_md(h) for h in head) + " |",
        "|" + "|".join("---:" if i not in (1,) else "---" for i in range(len(head))) + "|",
    ]
    for row in rows:
        cells = [str(row["cell"]), row["label"]]
        if has_groups:
            cells.append(group_cell(row["group"]))
        cells.append(str(row["runs"]))
        cells += [_mean_std(row["metrics"][m]) if m in row["metrics"] else "-" for m in summary["metrics"]]
        lines.append("| " + " | ".join(_md(c) for c in cells) + " |")
    legend = ["", *(f"- {_md(line)}" for line in legend_lines(summary["metrics"]))]
    return "\n".join(lines + legend) + "\n"


def _anchor(name: str) -> str:
    return name.lower().replace(" ", "-")


def _assumption_values(a: Assumption, entries: list[ExperimentEntry]) -> list[Any]:
    """The values of the assumption's field in the affected protocols' cells of this reproduction."""
    if a.field is None:
        return []
    seen: list[Any] = []
    for e in entries:
        if e.protocol not in a.affects:
            continue
        for cell in e.cells:
            if a.field in other_learner_paths(cell.config.network.learner):  # its learner has no such field
                continue
            value = get_path(cell.config, a.field)
            value = list(value) if isinstance(value, tuple) else value
            if value not in seen:
                seen.append(value)
    return seen


def _assumptions_section(entries: list[ExperimentEntry], overrides: dict[str, Any]) -> list[str]:
    present = [e.protocol for e in entries]
    out = [
        "## Assumptions that can change a figure",
        "",
        "MODEL.md leaves these open (its **[assumption]** marks) or says nothing; docs/spec.md documents each "
        "choice. Where a field is named, `--set field=value` overrides it; _value here_ is what this "
        "reproduction used (protocols not run here are shown in parentheses).",
        "",
        "| assumption | choice | field (value here) | affects | what it can change | documented in |",
        "|---|---|---|---|---|---|",
    ]
    for a in ASSUMPTIONS:
        if set(a.affects) == {name for name, p in PROTOCOLS.items() if EVERY(p)}:
            affects = "every protocol"
        else:
            affects = ", ".join(p if p in present else f"({p})" for p in a.affects)
        if a.field is None:
            where = "not a field"
        else:
            values = _assumption_values(a, entries)
            shown = ", ".join(json.dumps(v) for v in values) or "-"
            where = f"`{a.field}` = {shown}" + (" (**overridden by --set**)" if a.field in overrides else "")
        out.append("| " + " | ".join(_md(x) for x in (a.name, a.choice, where, affects, a.figures, a.where)) + " |")
    out.append("")
    return out


def report_title(names: list[str]) -> str:
    """The source study's own protocols (MODEL.md section 5), its future work (section 7), or both."""
    source = [PROTOCOLS[n].source_study for n in names if n in PROTOCOLS]
    if source and not any(source):
        return "Beyond the source: its future work as protocols (MODEL.md section 7)"
    if source and not all(source):
        return "The source study (MODEL.md section 5) and protocols beyond it (section 7)"
    return "Reproduction of the source study (MODEL.md section 5)"


def markdown(entries: list[ExperimentEntry], env: dict[str, Any], meta: dict[str, Any]) -> str:
    overrides = meta.get("set") or {}
    lines = [
        f"# {report_title([e.protocol for e in entries])}",
        "",
        f"Generated {meta.get('generated_at', '-')} by `{meta.get('command', 'motionlearn reproduce')}`.",
        "",
        f"- service: {meta.get('service', '-')}",
        f"- runs per protocol: {meta.get('runs')} (deterministic protocols: 1), experiment seed {meta.get('seed')}",
    ]
    if overrides:
        lines.append(
            "- **overrides applied to every protocol (not the source's parameters):** "
            + ", ".join(f"`{k}={json.dumps(v)}`" for k, v in overrides.items())
        )
    else:
        lines.append("- parameters: the source's (no overrides)")
    lines.append(
        f"- T_mmax reading: `fitness.t_mmax = {overrides.get('fitness.t_mmax', DEFAULT_T_MMAX)}`"
        + (" (the default, MODEL.md section 2)" if "fitness.t_mmax" not in overrides else "")
    )
    if meta.get("wall_seconds") is not None:
        lines.append(
            f"- this invocation: {_seconds(meta['wall_seconds'])} to run (or find again) and fetch the experiments"
        )
    if meta.get("pending"):
        lines.append(
            f"- **partial**: {len(entries)} of {len(entries) + len(meta['pending'])} protocols finished; "
            f"pending: {', '.join(meta['pending'])} (the report is written again as each protocol ends)"
        )
    carried = [e for e in entries if e.carried_from]
    if carried:
        lines.append(
            "- carried from earlier reports (the very same spec, not computed again): "
            + "; ".join(
                f"{e.protocol} from `{e.carried_from['report']}` (commit "
                f"{(e.carried_from.get('git_commit') or 'unknown')[:12]}"
                + "".join(f", via `{v}`" for v in e.carried_from.get("via") or [])
                + ")"
                for e in carried
            )
        )
    pk = env.get("packages", {})
    commit = env.get("git_commit")
    lines += [
        "",
        "## Software and machine",
        "",
        "| item | value |",
        "|---|---|",
        f"| python | {env.get('python')} ({env.get('implementation')}) |",
        *(f"| {name} | {pk.get(name) or 'not installed'} |" for name in dict.fromkeys((*PACKAGES, *pk))),
        f"| git commit | {commit + (' (with uncommitted changes)' if env.get('git_dirty') else '') if commit else 'not a git checkout'} |",
        f"| OS | {_md(env.get('os'))} |",
        f"| CPU | {_md(env.get('cpu_model'))}, {env.get('cores')} cores |",
        f"| memory | {env.get('memory_gib')} GiB |",
        "",
        "## Summary",
        "",
        "| protocol | experiment | status | cells | runs per cell | wall time (created → finished) | "
        "sum of run times | reused |",
        "|---|---|---|---:|---:|---:|---:|---|",
    ]
    for e in entries:
        lines.append(
            "| "
            + " | ".join(
                _md(x)
                for x in (
                    f"[{e.protocol}](#{_anchor(e.protocol)})",
                    f"`{e.experiment_id}`" if e.experiment_id else "-",
                    e.status,
                    len(e.cells),
                    e.spec.get("runs"),
                    _seconds(e.wall_seconds),
                    _seconds(sum(e.run_seconds.values()) if e.run_seconds else None),
                    "carried" if e.carried_from else "yes" if e.reused else "no",
                )
            )
            + " |"
        )
    total_wall = sum(e.wall_seconds for e in entries if e.wall_seconds is not None)
    total_runs = sum(sum(e.run_seconds.values()) for e in entries)
    if any(e.run_seconds for e in entries):
        lines += [
            "",
            f"Total: {_seconds(total_wall)} of experiment wall time, {_seconds(total_runs)} of run time "
            f"(summed over runs) on {env.get('cores')} cores. An experiment's wall time runs from its "
            "submission to its last run's end (the API's created_at and finished_at), so it includes any "
            "interruption of an experiment that was resumed; the run times are each run's own time in its "
            "task (in a task that trains a batch of runs together, from the batch's start to the run's end: "
            "its batch-mates share the core).",
            "",
        ]
    else:
        lines += [
            "",
            f"Total: {_seconds(total_wall)} of experiment wall time on {env.get('cores')} cores "
            "(this machine's process pool records each experiment's wall time, not each run's).",
            "",
        ]

    for e in entries:
        protocol = PROTOCOLS.get(e.protocol)
        runs = e.spec.get("runs")
        lines += [f"## {e.protocol}", ""]
        if protocol is not None:
            lines += [protocol.description, ""]
        if e.status != "succeeded":
            lines += [
                f"> **{e.status}**"
                + (f": {e.error}" if e.error else "")
                + f" — the table covers the {len(e.results) if e.runs_succeeded is None else e.runs_succeeded}"
                " runs that succeeded.",
                "",
            ]
        lines += [
            f"Mean ± std over {runs} run(s) per cell (seed {e.spec.get('seed')}):",
            "",
            markdown_table(e.summary, protocol.group_label if protocol else None),
        ]
        if e.figures:
            lines += ["Figures:", ""]
            lines += [f"![{e.protocol}: {Path(p).stem}]({Path(p).as_posix()})" for p in e.figures]
            lines.append("")
        if e.figure_error:
            lines += [f"_figures failed: {_md(e.figure_error)}_", ""]
        per_cell = run_seconds_by_cell(e)
        lines += [
            (
                f"Experiment `{e.experiment_id}`: {e.status}, created {e.created_at or '-'}, finished "
                f"{e.finished_at or '-'}, wall time {_seconds(e.wall_seconds)}"
                if e.experiment_id is not None
                else f"Run on this machine's process pool (not stored): {e.status}, wall time {_seconds(e.wall_seconds)}"
            )
            + (
                f" (carried: from {e.carried_from['report']}/results.json, generated {e.carried_from['generated_at']}"
                f" at commit {e.carried_from['git_commit']}; not computed again here)"
                if e.carried_from
                else " (reused: computed by an earlier invocation)"
                if e.reused
                else ""
            )
            + ".",
            "",
            (
                "Run time per cell (each run's own wall time in its task): "
                + "; ".join(
                    f"{c['label']}: {_seconds(c['mean'])} ± {_seconds(c['std'])}"
                    if c["n"] > 1
                    else f"{c['label']}: {_seconds(c['mean'])}"
                    for c in per_cell
                    if c["n"]
                )
                + "."
                if any(c["n"] for c in per_cell)
                else "Run times: not recorded (this machine's process pool)."
            ),
            "",
            "Spec (the exact experiment submitted, seed included):",
            "",
            "```json",
            json.dumps(e.spec, indent=1, sort_keys=True),
            "```",
            "",
        ]
    lines += _assumptions_section(entries, overrides)
    lines += ["The numbers of every table (per-run values included) are in [results.json](results.json).", ""]
    return "\n".join(lines)


def _fingerprint(doc: dict[str, Any]) -> tuple[Any, ...]:
    return (
        doc.get("experiment_id"),
        doc.get("status"),
        doc.get("runs_succeeded"),
        json.dumps(doc.get("spec"), sort_keys=True),
    )


def earlier_protocols(out_dir: Path) -> dict[str, dict[str, Any]]:
    """The protocols of the report already in ``out_dir`` (its results.json), or {}."""
    try:
        protocols = json.loads((Path(out_dir) / "results.json").read_text())["protocols"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    return protocols if isinstance(protocols, dict) else {}


def reusable_figures(
    entry: ExperimentEntry, out_dir: Path, earlier: dict[str, dict[str, Any]] | None = None
) -> list[str] | None:
    """The figures an earlier report in ``out_dir`` drew from this very experiment (same id, status, succeeded
    runs and spec; every file still there), or None. A finished experiment's results do not change.
    ``earlier``: that report's protocols, read before this invocation wrote any (default: read now)."""
    if entry.experiment_id is None or entry.status not in ("succeeded", "failed", "cancelled"):
        return None
    previous = (earlier if earlier is not None else earlier_protocols(out_dir)).get(entry.protocol)
    if not isinstance(previous, dict):
        return None
    if previous.get("figure_error") or _fingerprint(previous) != _fingerprint(protocol_document(entry)):
        return None
    paths = previous.get("figures") or []
    if not paths or not all((Path(out_dir) / p).is_file() for p in paths):
        return None
    return list(paths)


def redraw_figures(
    report_dir: Path, out_dir: Path | None = None, protocols: list[str] | None = None
) -> dict[str, dict[str, Any]]:
    """Draw again, from a report's ``results.json`` alone, the figures its tables suffice for.

    The per-cell and per-target tables (mean, std and every run's value) are in results.json, so the
    summary figures (metric bars, the haea-grid overview, per-target and per-robot panels) are drawn
    with today's figure code; the figures of the runs' histories and records (convergence, thresholds,
    step responses, distance histograms, trained arms) need the runs themselves: ``motionlearn reproduce
    --redraw`` with the service's data. Files go to ``out_dir/figures/<protocol>/`` (default: the
    report's own folder, same names: REPORT.md's links stay valid). Returns per protocol the files
    drawn (relative to ``out_dir``) and, when none could be, why.
    """
    report_dir = Path(report_dir)
    out_dir = Path(out_dir) if out_dir is not None else report_dir
    document = json.loads((report_dir / "results.json").read_text())
    if document.get("format") != REPORT_FORMAT:
        raise ValueError(f"{report_dir / 'results.json'}: format {document.get('format')!r}, not {REPORT_FORMAT}")
    done: dict[str, dict[str, Any]] = {}
    for name, doc in document["protocols"].items():
        if protocols and name not in protocols:
            continue
        protocol = PROTOCOLS.get(name)
        if protocol is None or protocol.figures is None or not doc.get("rows"):
            why = "not a protocol here" if protocol is None else "no figures" if protocol.figures is None else "no rows"
            done[name] = {"drawn": [], "skipped": why}
            continue
        spec = ExperimentSpec.model_validate(doc["spec"])
        summary = {
            "protocol": name,
            "runs": doc.get("runs"),
            "seed": doc.get("seed"),
            "metrics": doc["metrics"],
            "rows": doc["rows"],
        }
        folder = out_dir / "figures" / name
        paths = [p for p in protocol.figures(summary, {}, plan(spec), folder) if p]
        done[name] = {
            "drawn": [os.path.relpath(p, out_dir) for p in paths],
            "skipped": None if paths else "its figures all need the runs' histories",
        }
    return done


def carried_entries(
    report_dir: Path, specs: list[ExperimentSpec], out_dir: Path, refused: dict[str, str] | None = None
) -> dict[str, ExperimentEntry]:
    """The experiments of ``specs`` that an earlier report (``report_dir/results.json``) holds as succeeded,
    with the very same canonical spec and the very same resolved configuration of every cell, defaults
    included (``digest.config_digest``: seed and configuration fixing every number, the same numbers), as
    entries for this report: their tables, run times and figures (copied to ``out_dir/figures/``), marked
    as carried. Keyed by ``spec.to_json()``. This is how a study finishes on another machine, or after its
    service's data is gone: the committed report of the protocols done, and the rest run. A protocol with the
    same spec whose cells resolve otherwise today (a default changed since, e.g. ``fitness.t_mmax``), or
    from a report that did not record its cells' configurations, is not carried: ``refused`` gets why, by
    protocol.
    """
    refused = {} if refused is None else refused
    report_dir = Path(report_dir)
    path = report_dir / "results.json"
    try:
        document = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot be read as a report's results ({exc})") from None
    if document.get("format") != REPORT_FORMAT:
        raise ValueError(f"{path}: format {document.get('format')!r}, not {REPORT_FORMAT}")
    wanted = {spec.to_json(): spec for spec in specs}
    commit = (document.get("environment") or {}).get("git_commit")
    found: dict[str, ExperimentEntry] = {}
    for name, doc in (document.get("protocols") or {}).items():
        if doc.get("status") != "succeeded" or doc.get("figure_error"):
            continue
        try:
            spec = ExperimentSpec.model_validate(doc["spec"])
        except (ValueError, KeyError):
            continue
        key = spec.to_json()
        if key not in wanted or any(not (report_dir / f).is_file() for f in doc.get("figures") or []):
            continue
        cells = plan(spec)
        recorded = [c.get("config_digest") for c in doc.get("cells") or []]
        if None in recorded or len(recorded) != len(cells):
            refused[name] = (
                "its report did not record its cells' resolved configurations (made before "
                "reports did), so the defaults it ran under are unknown: computed again"
            )
            continue
        changed = [c.index for c, d in zip(cells, recorded) if config_digest(c.config) != d]
        if changed:
            refused[name] = (
                f"the same spec resolves otherwise today (a default changed since it was computed; "
                f"cell(s) {', '.join(map(str, changed))}): computed again"
            )
            continue
        for f in doc.get("figures") or []:
            (Path(out_dir) / f).parent.mkdir(parents=True, exist_ok=True)
            if (report_dir / f).resolve() != (Path(out_dir) / f).resolve():
                shutil.copyfile(report_dir / f, Path(out_dir) / f)
        seconds = {}
        for c in doc.get("run_seconds") or []:
            values = c.get("values") or []
            if len(values) == doc.get("runs"):
                seconds.update({(int(c["cell"]), r): float(v) for r, v in enumerate(values)})
        summary = {
            "protocol": name,
            "runs": doc.get("runs"),
            "seed": doc.get("seed"),
            "metrics": doc["metrics"],
            "rows": doc["rows"],
        }
        found[key] = ExperimentEntry(
            protocol=name,
            spec=doc["spec"],
            cells=cells,
            results={},
            summary=summary,
            experiment_id=doc.get("experiment_id"),
            status="succeeded",
            created_at=doc.get("created_at"),
            finished_at=doc.get("finished_at"),
            wall_seconds=doc.get("wall_seconds"),
            run_seconds=seconds,
            reused=True,
            figures=list(doc.get("figures") or []),
            runs_succeeded=doc.get("runs_succeeded"),
            carried_from=_provenance(doc.get("carried_from"), str(report_dir), document.get("generated_at"), commit),
        )
    return found


def _provenance(earlier: Any, report: str, generated_at: str | None, commit: str | None) -> dict[str, Any]:
    """Where a carried protocol was computed: the report that did (kept through every carry after it),
    and the reports it came through (``via``)."""
    if isinstance(earlier, dict) and earlier.get("report"):
        return {**earlier, "via": [*(earlier.get("via") or []), report]}
    return {"report": report, "generated_at": generated_at, "git_commit": commit}


def write_report(
    entries: list[ExperimentEntry],
    out_dir: Path,
    meta: dict[str, Any],
    env: dict[str, Any] | None = None,
    *,
    figures: bool = True,
    reuse: bool = True,
    earlier: dict[str, dict[str, Any]] | None = None,
) -> tuple[Path, Path]:
    """Draw the figures, then write ``REPORT.md`` and ``results.json`` in ``out_dir``; returns their paths.

    ``reuse``: keep the figures an earlier report drew from the same finished experiment instead of drawing
    them again (``earlier``: that report's protocols, when this invocation has rewritten it since, as
    ``reproduce`` does after each protocol). ``figures=False`` keeps the entries' own figure lists.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = env or environment()
    meta = {"generated_at": datetime.now(timezone.utc).isoformat(timespec="seconds"), **meta}
    if figures:
        for entry in entries:
            if entry.carried_from is not None:  # its figures were copied with it
                continue
            if entry.figures and not entry.figure_error and all((out_dir / f).is_file() for f in entry.figures):
                continue  # drawn by an earlier write of this invocation (an entry arrives with none)
            kept = reusable_figures(entry, out_dir, earlier) if reuse else None
            if kept is not None:
                entry.figures = kept
            else:
                render_figures(entry, out_dir)
    report = out_dir / "REPORT.md"
    data = out_dir / "results.json"
    data.write_text(json.dumps(results_document(entries, env, meta), indent=1, allow_nan=False))
    report.write_text(markdown(entries, env, meta))
    return report, data
