"""Ablations of MODEL.md section 6: every [assumption] measured both ways, on the same seeds.

The science side of ``motionlearn ablate`` (the command itself, which runs the experiments through the
service or on the local pool, is ``services/studies/ablate.py``): the catalogue of fields and alternatives, the
plan (which experiments, validated before any work), the paired statistics and the two outputs
(``ABLATIONS.md``, ``ablations.json``). Nothing here imports a service part.

The plan. For each chosen protocol and number of joints, the *cell* is that protocol's own cell for the
robot (e.g. nn-dependent at 2 DOF: hidden [6, 6], TS_size 60), with ``--set`` on top. Its *baseline* is one
ordinary experiment (the protocol, ``set`` = the cell's fields and ``--set``, the ablation's runs and
seed); every field's alternatives at that cell are another (the same, plus a ``sweep`` over the field's
alternative values: one cell per value). A run's random stream depends only on (experiment seed, run
index) (``protocols.base.run_seed_sequence``), so run r of the baseline and run r of every alternative
share their targets and initial weights (where the sizes agree): paired runs. The baseline is run once
per cell and shared by every field, which roughly halves the cost against a sweep ``[default,
alternative]`` per field, with identical numbers.

Skipped, and said so: a field the protocol does not read (e.g. ``seeded.beta`` in nn-dependent), and an
alternative that is the default at that cell (``robot.vision = 240`` on a 3-DOF arm, whose reach is
240) or invalid there (240 below a 4-DOF arm's reach 320).

Statistics per metric, over the runs where both values are finite (pairs): each side's mean and sample
std (ddof 1), the mean paired difference (alternative - default) with its 95 % t-interval, the effect
size d_z = mean difference / std of the differences (the order of the table: strongest first), and the
two-sided Wilcoxon signed-rank p-value (scipy; exact for small samples without ties; 1.0 when every
difference is zero; None with fewer than 2 pairs).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

from motionlearn.study.estimate import estimate
from motionlearn.study.experiment import plan as plan_cells
from motionlearn.search.fitness import DEFAULT_T_MMAX
from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.core.spec import ExperimentSpec, RunConfig
from motionlearn.core.paths import SpecError, apply_overrides, get_path, parse_set_value
from motionlearn.core.results import json_finite, jsonable
from motionlearn.report.distance import markdown as distance_markdown
from motionlearn.report.stats import paired_stats
from motionlearn.report.tables import fmt

__all__ = [
    "FIELDS",
    "AblateError",
    "Ablation",
    "Plan",
    "make_plan",
    "cost",
    "plan_text",
    "paired_stats",
    "analyse",
    "document",
    "markdown",
    "parse_fields",
    "run_metrics",
    "RunMetrics",
    "DEFAULT_RUNS",
    "DEFAULT_PROTOCOLS",
    "DEFAULT_JOINTS",
    "PROTOCOLS_SUPPORTED",
]

FORMAT = "motionlearn.ablate/1"
DEFAULT_RUNS = 10
DEFAULT_PROTOCOLS = ("nn-dependent", "nn-seeded")
"""The default cells; haea-robots is added for the fields level 0 and HAEA read (``Field.level0``)."""
DEFAULT_JOINTS = (2, 3)
NN = ("nn-independent", "nn-dependent", "nn-seeded")
PROTOCOLS_SUPPORTED = ("haea-robots", *NN)
"""Protocols whose cells are robots (``robot.joints``): the ones an ablation's cell is picked from."""
NN_METRICS = ("DT_m", "f_m", "TS_Total", "generations_mean", "neighbour_jump_deg", "grid_gap", "f_min_feasible")
HAEA_METRICS = ("best_fitness", "distance", "generations", "grid_best_fitness", "grid_gap", "f_min_feasible")


@dataclass(frozen=True)
class Field:
    """One [assumption] of MODEL.md section 6: its field path, its alternatives, who reads it."""

    path: str
    alternatives: tuple[Any, ...]
    title: str
    reads: tuple[str, ...]
    """Protocols whose runs read the field (others are skipped for it)."""
    level0: bool = False
    """Read by level 0 or HAEA alone: haea-robots joins the default protocols for it."""
    effective: Callable[[RunConfig], Any] | None = None
    """The value a config actually uses (``robot.vision`` null means the reach), to find equal alternatives."""


FIELDS: tuple[Field, ...] = (
    Field("targets.sampler", ("joint-space", "front-half-plane"), "targets sampler", PROTOCOLS_SUPPORTED, level0=True),
    Field(
        "robot.vision",
        (240.0,),
        "V_m",
        PROTOCOLS_SUPPORTED,
        level0=True,
        effective=lambda cfg: cfg.robot.vision_distance,
    ),
    Field("robot.vision_scale", (1.5, 2.0), "V_m as a multiple of each arm's reach", PROTOCOLS_SUPPORTED, level0=True),
    Field("fitness.t_mmax", ("joint-limit",), "a motor's angle in T_mmax", PROTOCOLS_SUPPORTED, level0=True),
    Field("network.init_range", (1.0,), "initial weights range", NN),
    Field("network.init_rule", ("nguyen-widrow",), "initial weights rule", NN),
    Field("network.output", ("gaussian",), "output neuron", NN),
    Field("network.preset", ("neuroph-2.5",), "network preset", NN),
    Field("network.momentum", (0.25,), "momentum", NN),
    Field("network.update_order", ("library",), "update order", NN),
    Field("network.error_measure", ("after-epoch",), "epoch error", NN),
    Field("network.dependent_inputs", ("network",), "dependent inputs in training", ("nn-dependent", "nn-seeded")),
    Field("seeded.beta", (0.05, 0.3), "beta", ("nn-seeded",)),
    Field("seeded.seeding", ("all-copies",), "seeding", ("nn-seeded",)),
    Field("haea.rate_update", ("additive",), "HAEA rate update", PROTOCOLS_SUPPORTED, level0=True),
    Field("haea.mutation", ("single-bit",), "HAEA mutation", PROTOCOLS_SUPPORTED, level0=True),
    Field("training.teacher", ("grid-coherent", "grid-optimal", "haea-coherent"), "diagnostic teachers", NN),
)
FIELD_BY_PATH = {f.path: f for f in FIELDS}


class AblateError(ValueError):
    """Bad input to an ablation, naming the option or field at fault."""

    def __init__(self, where: str, message: str):
        super().__init__(f"{where}: {message}")
        self.where = where
        self.message = message


# ------------------------------------------------------------------ the plan


@dataclass(frozen=True)
class CellKey:
    protocol: str
    joints: int

    @property
    def label(self) -> str:
        return f"{self.protocol} {self.joints} DOF"


@dataclass
class Ablation:
    """One field at one cell: the alternatives run (one sweep experiment) against the cell's baseline."""

    field: str
    cell: CellKey
    default: Any
    values: list[Any]
    spec: ExperimentSpec
    cell_fields: dict[str, Any]
    """The fields that make the cell (the protocol's own for the robot, then --set), as in ablations.json."""


@dataclass
class Plan:
    runs: int
    seed: int
    sets: dict[str, Any]
    fields: list[tuple[str, tuple[Any, ...]]]
    baselines: dict[CellKey, ExperimentSpec]
    ablations: list[Ablation]
    skipped: list[dict[str, Any]] = field(default_factory=list)

    @property
    def experiments(self) -> list[ExperimentSpec]:
        """Every experiment to run, each once: the baselines first, then the sweeps."""
        return [*self.baselines.values(), *(a.spec for a in self.ablations)]

    def to_json(self) -> dict[str, Any]:
        return {
            "runs": self.runs,
            "seed": self.seed,
            "set": self.sets,
            "fields": [{"field": p, "alternatives": list(v)} for p, v in self.fields],
            "cells": [k.label for k in self.baselines],
            "skipped": self.skipped,
        }


COMBINED = re.compile(r"\+(?=[A-Za-z_][\w.]*=)")
"""Where ``--fields a=x+b=y`` splits: a ``+`` followed by the next ``path=``."""


def parse_fields(items: Iterable[str]) -> list[tuple[str, tuple[Any, ...] | None]]:
    """``--fields`` words: ``path`` (its MODEL.md alternatives; several may be comma-separated),
    ``path=value`` (that alternative, JSON where it parses, like ``--set``; repeat for more values), or
    ``a=x+b=y`` (a combination: one alternative setting every listed field together, against the default;
    its path is ``a+b`` and its value the mapping ``{a: x, b: y}``)."""
    out: dict[str, list[Any] | None] = {}
    for item in items:
        item = item.strip()
        if not item:
            continue
        parts = COMBINED.split(item)
        if len(parts) > 1:
            combo: dict[str, Any] = {}
            for part in parts:
                if "=" not in part:
                    raise AblateError(f"--fields {item}", f"{part!r}: a combination's parts are path=value")
                path, raw = (x.strip() for x in part.split("=", 1))
                if path in combo:
                    raise AblateError(f"--fields {item}", f"{path} is given twice")
                combo[path] = parse_set_value(raw)
            key = "+".join(combo)
            values = out.get(key) or []
            if combo not in values:
                values.append(combo)
            out[key] = values
            continue
        if "=" in item:
            path, raw = (s.strip() for s in item.split("=", 1))
            values = out.get(path) or []
            value = parse_set_value(raw)
            if value not in values:
                values.append(value)
            out[path] = values
        else:
            for path in filter(None, (p.strip() for p in item.split(","))):
                out.setdefault(path, None)
    return [(p, None if v is None else tuple(v)) for p, v in out.items()]


def _is_field(path: str) -> bool:
    """A RunConfig field below a group (``network.momentum``, ``robot.plant``), not a group itself."""
    node: Any = RunConfig().model_dump(mode="json")
    parts = path.split(".")
    for part in parts:
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return len(parts) >= 2


def _split_names(items: Iterable[str] | None) -> list[str]:
    return [n.strip() for item in (items or []) for n in str(item).split(",") if n.strip()]


def _robot_cell(protocol, joints: int) -> dict[str, Any]:
    for cell in protocol.cells:
        if cell.get("robot.joints") == joints:
            return dict(cell)
    if "robot.joints" not in protocol.axes:
        return {"robot.joints": joints}
    known = sorted(c["robot.joints"] for c in protocol.cells)
    raise AblateError("--joints", f"{protocol.name} has no {joints}-DOF cell (it has {known})")


def make_plan(
    *,
    fields: Iterable[str] = (),
    protocols: Iterable[str] = (),
    joints: Iterable[int] = (),
    runs: int = DEFAULT_RUNS,
    seed: int = 0,
    sets: dict[str, Any] | None = None,
    name: str = "ablate",
) -> Plan:
    """Validate the request and plan every experiment (each cell planned and validated here, before any work).

    Raises AblateError naming the option or field at fault.
    """
    sets = dict(sets or {})
    if runs < 2:
        raise AblateError("--runs", f"{runs} runs: a paired comparison needs at least 2")
    chosen_protocols = _split_names(protocols)
    for p in chosen_protocols:
        if p not in PROTOCOLS_SUPPORTED:
            raise AblateError("--protocols", f"{p!r} cannot be ablated; known: {', '.join(PROTOCOLS_SUPPORTED)}")
    chosen_joints = [int(j) for j in (joints or DEFAULT_JOINTS)]
    for j in chosen_joints:
        if j < 1:
            raise AblateError("--joints", f"{j} joints")
    for key in sets:
        if key == "robot.joints":
            raise AblateError(f"--set {key}", "choose the robots with --joints")
    requested = parse_fields(fields)
    if not requested:
        requested = [(f.path, None) for f in FIELDS]
    chosen: list[tuple[str, tuple[Any, ...]]] = []
    for path, values in requested:
        if "+" in path:  # a combination: each of its fields checked as one given alone
            for part in path.split("+"):
                if not _is_field(part):
                    raise AblateError(f"--fields {path}", f"{part}: unknown field (a RunConfig field path)")
                if part in sets:
                    raise AblateError(
                        f"--fields {path}", f"{part} is also given with --set; ablate it or set it, not both"
                    )
            chosen.append((path, tuple(values or ())))
            continue
        if not _is_field(path):
            raise AblateError(
                f"--fields {path}",
                "unknown field (a RunConfig field path, e.g. network.momentum; "
                f"MODEL.md section 6's: {', '.join(FIELD_BY_PATH)})",
            ) from None
        if path in sets:
            raise AblateError(f"--fields {path}", "is also given with --set; ablate it or set it, not both")
        if values is None:
            if path not in FIELD_BY_PATH:
                raise AblateError(
                    f"--fields {path}", f"not a field of MODEL.md section 6: give its alternative as {path}=VALUE"
                )
            values = FIELD_BY_PATH[path].alternatives
        chosen.append((path, tuple(values)))

    baselines: dict[CellKey, ExperimentSpec] = {}
    ablations: list[Ablation] = []
    skipped: list[dict[str, Any]] = []
    for path, values in chosen:
        meta = FIELD_BY_PATH.get(path)
        if chosen_protocols:
            field_protocols = chosen_protocols
        else:
            field_protocols = [*(("haea-robots",) if meta is not None and meta.level0 else ()), *DEFAULT_PROTOCOLS]
        runs_anywhere = False
        equal_everywhere = True
        for protocol_name in field_protocols:
            if meta is not None and protocol_name not in meta.reads:
                skipped.append(
                    {
                        "field": path,
                        "value": None,
                        "protocol": protocol_name,
                        "joints": None,
                        "reason": f"{protocol_name} does not read {path}",
                    }
                )
                continue
            protocol = PROTOCOLS[protocol_name]
            for n in chosen_joints:
                key = CellKey(protocol_name, n)
                cell_fields = {**_robot_cell(protocol, n), **sets}
                base_spec = _spec(protocol_name, runs, seed, cell_fields, None, f"{name}: {key.label}, default")
                try:
                    (base_cell,) = plan_cells(base_spec)
                except SpecError as exc:
                    raise AblateError(f"--set {exc.path}", exc.message) from None
                effective = meta.effective if meta is not None and meta.effective else (lambda c: get_path(c, path))
                if "+" in path:  # a combination: its fields' defaults, each alternative one mapping of them
                    parts = path.split("+")
                    effective = _combined(parts)
                default = jsonable(effective(base_cell.config))  # V_m: the reach, not null
                run_values = []
                for value in values:
                    try:
                        alt = apply_overrides(base_cell.config, value if "+" in path else {path: value})
                    except SpecError as exc:
                        if len(chosen_joints) * len(field_protocols) == 1:
                            raise AblateError(f"--fields {path}={json.dumps(value)}", exc.message) from None
                        skipped.append(
                            {
                                "field": path,
                                "value": value,
                                "protocol": protocol_name,
                                "joints": n,
                                "reason": exc.message,
                            }
                        )
                        continue
                    if jsonable(effective(alt)) == jsonable(effective(base_cell.config)):
                        skipped.append(
                            {
                                "field": path,
                                "value": value,
                                "protocol": protocol_name,
                                "joints": n,
                                "reason": f"the same as the default at this cell ({path} = "
                                f"{json.dumps(jsonable(effective(base_cell.config)))})",
                            }
                        )
                        continue
                    equal_everywhere = False
                    run_values.append(jsonable(effective(alt) if "+" in path else get_path(alt, path)))
                if not run_values:
                    continue
                runs_anywhere = True
                baselines.setdefault(key, base_spec)
                if "+" in path:  # a combination: one experiment of one cell each (a sweep of several would cross)
                    for combo in run_values:
                        shown = ", ".join(f"{p}={json.dumps(v)}" for p, v in combo.items())
                        spec = _spec(
                            protocol_name,
                            runs,
                            seed,
                            cell_fields,
                            {p: [v] for p, v in combo.items()},
                            f"{name}: {key.label}, {shown}",
                        )
                        plan_cells(spec)  # validated: the combination's config
                        ablations.append(Ablation(path, key, default, [combo], spec, cell_fields))
                    continue
                spec = _spec(protocol_name, runs, seed, cell_fields, {path: run_values}, f"{name}: {key.label}, {path}")
                plan_cells(spec)  # validated: every alternative's config
                ablations.append(Ablation(path, key, default, run_values, spec, cell_fields))
        if not runs_anywhere:
            if equal_everywhere and any(s["field"] == path and s["value"] is not None for s in skipped):
                raise AblateError(
                    f"--fields {path}",
                    f"the alternative(s) {json.dumps(list(values))} equal the default in every chosen cell",
                )
            reasons = "; ".join(sorted({s["reason"] for s in skipped if s["field"] == path}))
            raise AblateError(f"--fields {path}", f"nothing to run in the chosen cells ({reasons})")
    return Plan(runs, seed, sets, chosen, baselines, ablations, skipped)


def _combined(paths: list[str]) -> Callable[[RunConfig], dict[str, Any]]:
    """A combination's value in a config: its fields' effective values (V_m: the reach, not null), by path."""

    def value(config: RunConfig) -> dict[str, Any]:
        return {
            p: (
                FIELD_BY_PATH[p].effective(config)
                if p in FIELD_BY_PATH and FIELD_BY_PATH[p].effective
                else get_path(config, p)
            )
            for p in paths
        }

    return value


def _spec(
    protocol: str, runs: int, seed: int, sets: dict[str, Any], sweep: dict[str, list[Any]] | None, name: str
) -> ExperimentSpec:
    return ExperimentSpec(
        protocol=protocol, runs=runs, seed=seed, set=dict(sets), sweep=dict(sweep or {}), name=name[:200]
    )


def metrics_of(protocol: str) -> tuple[str, ...]:
    if protocol == "haea-robots":
        return HAEA_METRICS
    own = PROTOCOLS[protocol].metrics
    return (*own, *(m for m in NN_METRICS if m not in own))


# ------------------------------------------------------------------ the cost


def cost(plan: Plan, cpus: int = 1, only: list[ExperimentSpec] | None = None) -> dict[str, Any]:
    """The plan's worst-case cost (``motionlearn.study.estimate``): per experiment and in total; ``only``: of
    these of its experiments (those a ledger does not hold yet)."""
    rows = []
    for spec in plan.experiments if only is None else only:
        est = estimate(spec, plan_cells(spec))
        rows.append(
            {
                "name": spec.name,
                "protocol": spec.protocol,
                "runs": est.runs,
                "cpu_seconds_worst": est.seconds_estimate,
                "run_seconds_max": est.run_seconds_max,
            }
        )
    total = sum(r["cpu_seconds_worst"] for r in rows)
    longest = max((r["run_seconds_max"] for r in rows), default=0.0)
    return {
        "experiments": len(rows),
        "runs": sum(r["runs"] for r in rows),
        "cpu_seconds_worst": total,
        "wall_seconds_worst_lower_bound": max(total / max(1, cpus), longest),
        "cpus": cpus,
        "per_experiment": rows,
    }


# ------------------------------------------------------------------ statistics (motionlearn/report/stats.py)


RunMetrics = dict[tuple[int, int], dict[str, Any]]
"""An experiment's runs: (cell index, run index) -> the run's metrics, completed (what ``analyse`` reads)."""


def _values(metrics: RunMetrics, cell_index: int, runs: int, metric: str) -> list[float | None]:
    return [metrics.get((cell_index, r), {}).get(metric) for r in range(runs)]


def run_metrics(spec: ExperimentSpec, results: dict[tuple[int, int], Any]) -> RunMetrics:
    """Each run's metrics, with those derivable from its records filled in (``Protocol.complete``): all an
    ablation keeps of a run (``services/studies/ablate.py`` stores them, so that a finished experiment is never run
    again, even where the service's data is gone)."""
    complete = PROTOCOLS[spec.protocol].complete
    cells = plan_cells(spec) if complete is not None else None
    out: RunMetrics = {}
    for (c, r), res in results.items():
        done = complete(cells[c].config, res) if complete is not None else res
        out[(c, r)] = {
            k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
            for k, v in done.metrics.items()
        }
    return out


def analyse(plan: Plan, metrics: dict[str, RunMetrics]) -> list[dict[str, Any]]:
    """The ablations.json entries; ``metrics`` maps each experiment's ``spec.to_json()`` to its runs' metrics
    (``run_metrics``)."""
    baselines = {key: metrics.get(spec.to_json(), {}) for key, spec in plan.baselines.items()}
    entries = []
    for ab in plan.ablations:
        base = baselines[ab.cell]
        alt = metrics.get(ab.spec.to_json(), {})
        for index, value in enumerate(ab.values):
            metrics_, pairs, effects = {}, {}, {}
            for metric in metrics_of(ab.cell.protocol):
                st = paired_stats(_values(base, 0, plan.runs, metric), _values(alt, index, plan.runs, metric))
                if st["n"] == 0:
                    continue
                pairs[metric], effects[metric] = st.pop("n"), st.pop("effect")
                metrics_[metric] = st
            entries.append(
                {
                    "field": ab.field,
                    "default": ab.default,
                    "value": value,
                    "protocol": ab.cell.protocol,
                    "cell": _cell_json(ab.cell_fields),
                    "runs": plan.runs,
                    "metrics": metrics_,
                    "pairs": pairs,
                    "effect": effects,
                }
            )
    return entries


def _cell_json(cell_fields: dict[str, Any]) -> dict[str, Any]:
    return {k: jsonable(v) for k, v in cell_fields.items()}


def document(
    plan: Plan, entries: list[dict[str, Any]], meta: dict[str, Any], distance: list[dict[str, Any]] | None = None
) -> dict[str, Any]:
    """ablations.json: ``{"ablations": [...]}`` in the issue's shape (``pairs`` and ``effect`` per metric as
    siblings of ``metrics``), with the plan, its cost and the invocation; ``distance``: ``distance.summary``'s
    entries (what the distance depends on), when given."""
    extra = {"distance": distance} if distance is not None else {}
    return json_finite({"format": FORMAT, **meta, "plan": plan.to_json(), "ablations": entries, **extra})


# ------------------------------------------------------------------ ABLATIONS.md


def _fmt(x: float | None) -> str:
    return "-" if x is None else fmt(x)


def _p(p: float | None) -> str:
    if p is None:
        return "-"
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def _md(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def rows(entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (ablation, metric), the strongest effects first: |d_z| descending (an effect with no
    spread first), ties by p ascending; rows without an effect size last."""
    out = []
    for e in entries:
        joints = e["cell"].get("robot.joints")
        for metric, st in e["metrics"].items():
            out.append(
                {
                    **st,
                    "field": e["field"],
                    "value": e["value"],
                    "field_default": e["default"],
                    "protocol": e["protocol"],
                    "cell": f"{e['protocol']} {joints} DOF",
                    "metric": metric,
                    "n": e["pairs"].get(metric),
                    "runs": e["runs"],
                    "effect": e["effect"].get(metric),
                }
            )

    def key(r: dict[str, Any]) -> tuple:
        eff = r["effect"]
        eff = None if eff is None or (isinstance(eff, float) and math.isnan(eff)) else abs(eff)
        return (eff is None, -(eff or 0.0), 1.0 if r["p"] is None else r["p"])

    return sorted(out, key=key)


def markdown(
    plan: Plan, entries: list[dict[str, Any]], meta: dict[str, Any], distance: list[dict[str, Any]] | None = None
) -> str:
    c = meta.get("cost", {})
    lines = [
        "# Ablations of MODEL.md section 6: every [assumption] measured both ways",
        "",
        f"Generated {meta.get('generated_at', '-')} by `{meta.get('command', 'motionlearn ablate')}`.",
        "",
        f"- paired runs: {plan.runs} per cell and value (experiment seed {plan.seed}: run r of the default and "
        "of the alternative share their seed, so their targets and initial weights)",
        "- settings: "
        + (
            ", ".join(f"`{k}={json.dumps(v)}`" for k, v in plan.sets.items()) + " on top of each "
            "protocol's own cell (**not the source's parameters**)"
            if plan.sets
            else "the source's parameters (each protocol's own cell)"
        ),
        f"- T_mmax reading of the default cells: `fitness.t_mmax = {plan.sets.get('fitness.t_mmax', DEFAULT_T_MMAX)}`"
        + ("" if "fitness.t_mmax" in plan.sets else " (the default, MODEL.md section 2)"),
        f"- where: {meta.get('service', '-')}",
        f"- cost: {c.get('experiments', '-')} experiments, {c.get('runs', '-')} runs; worst-case estimate "
        f"{hours(c.get('cpu_seconds_worst'))} CPU (motionlearn/study/estimate.py); measured "
        f"{hours(meta.get('wall_seconds'))} of wall time for this invocation"
        + (f" ({meta['reused']} of the experiments reused from an earlier one)" if meta.get("reused") else "")
        + (
            f"; the experiments' own wall times sum to {hours(meta['experiment_seconds'])}"
            if meta.get("experiment_seconds")
            else ""
        ),
    ]
    pending = meta.get("pending") or []
    if pending:
        lines += [
            f"- **partial**: {len(plan.experiments) - len(pending)} of {len(plan.experiments)} experiments "
            f"finished; the comparisons that need the {len(pending)} pending ones are not in the table yet "
            "(the same command without --report-only runs them, reusing the finished ones)"
        ]
    if meta.get("computed_by"):
        lines += [
            "- computed by commit "
            + ", ".join(f"`{c}`" for c in meta["computed_by"])
            + (
                f" (on {_md(meta['environment'].get('cpu_model'))}, {meta['environment'].get('cores')} cores)"
                if meta.get("environment")
                else ""
            )
        ]
    lines += [
        "",
        "Difference = alternative − default, mean over paired runs, with its 95 % t-interval; p: two-sided "
        "Wilcoxon signed-rank test; d_z = mean difference / std of the differences (rows sorted by |d_z|, "
        "strongest first). Means are ± the sample std over runs. n is shown where fewer runs than planned "
        "gave the metric on both sides. The fitness figures of `robot.vision` and `fitness.t_mmax` are on "
        "different scales by construction (they change the fitness itself): compare their distances. "
        "An infinite d_z is a difference equal in every pair: a property of the cell's targets (e.g. the grid "
        "optimum of haea-robots' fixed targets), not of the search, for which the test says little.",
        "",
        "| field | value (default) | cell | metric | default mean | alternative mean | difference [95 % interval] "
        "| p | d_z |",
        "|---|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows(entries):
        n_note = f" (n={r['n']})" if r["n"] is not None and r["n"] < r["runs"] else ""
        ci = r["ci95"]
        diff = _fmt(r["diff"]) + (f" [{_fmt(ci[0])}, {_fmt(ci[1])}]" if ci else "")
        cells = [
            f"`{r['field']}`",
            f"{json.dumps(r['value'])} ({json.dumps(r['field_default'])})",
            r["cell"],
            r["metric"] + n_note,
            _ms(r["default"]),
            _ms(r["alternative"]),
            diff,
            _p(r["p"]),
            "-" if r["effect"] is None else _fmt(r["effect"]),
        ]
        lines.append("| " + " | ".join(_md(x) for x in cells) + " |")
    if plan.skipped:
        lines += ["", "Not run (and why):", ""]
        seen = set()
        for s in plan.skipped:
            where = s["protocol"] + (f" {s['joints']} DOF" if s.get("joints") else "")
            text = (
                f"- `{s['field']}`"
                + (f" = {json.dumps(s['value'])}" if s.get("value") is not None else "")
                + f" at {where}: {s['reason']}"
            )
            if text not in seen:
                seen.add(text)
                lines.append(_md(text).replace("\\|", "|"))
    if distance:
        lines += distance_markdown(distance)
    lines += [
        "",
        "Every number, per metric and cell, is in [ablations.json](ablations.json); the experiments' "
        "specs (and ids, through the service) too.",
        "",
    ]
    return "\n".join(lines)


def _ms(side: dict[str, Any]) -> str:
    if side.get("mean") is None:
        return "-"
    return _fmt(side["mean"]) + (f" ± {_fmt(side['std'])}" if side.get("std") is not None else "")


def hours(seconds: float | None) -> str:
    """A duration for a reader: seconds, minutes or hours."""
    if seconds is None or not math.isfinite(seconds):
        return "-"
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


def plan_text(plan: Plan, estimate: dict[str, Any]) -> list[str]:
    """The plan as lines for a terminal: one line per experiment, then the total."""
    out = [
        f"ablation plan: {len(plan.experiments)} experiments, {estimate['runs']} runs "
        f"({plan.runs} paired runs per cell and value, seed {plan.seed}"
        + (f", --set {' '.join(f'{k}={json.dumps(v)}' for k, v in plan.sets.items())}" if plan.sets else "")
        + ")"
    ]
    for row in estimate["per_experiment"]:
        out.append(f"  {row['name']}: {row['runs']} runs, worst case {hours(row['cpu_seconds_worst'])} CPU")
    seen = set()
    for s in plan.skipped:
        where = s["protocol"] + (f" {s['joints']} DOF" if s.get("joints") else "")
        text = (
            f"  skipped: {s['field']}"
            + (f"={json.dumps(s['value'])}" if s.get("value") is not None else "")
            + f" at {where}: {s['reason']}"
        )
        if text not in seen:
            seen.add(text)
            out.append(text)
    out.append(
        f"cost estimate (worst case, motionlearn/study/estimate.py): {hours(estimate['cpu_seconds_worst'])} CPU, "
        f"at least {hours(estimate['wall_seconds_worst_lower_bound'])} of wall time on "
        f"{estimate['cpus']} CPU(s) if every run used its whole budget (real runs stop far earlier)"
    )
    return out
