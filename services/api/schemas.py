"""Response models of the API (what OpenAPI documents) and their construction from the store's records."""

from __future__ import annotations

import dataclasses
from enum import StrEnum
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, Field, field_validator

from motionlearn.core.results import json_finite
from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.text import (
    NO_CONTROL_LINES_PATTERN,
    NO_CONTROL_PATTERN,
    checked_lines,
    checked_text,
    control_error,
    printable,
)
from services.api.progress import eta, work_fraction
from services.store.abstract_store import STATUSES, ExperimentInfo, RunInfo, StoredResult


class Status(StrEnum):
    """The one status of experiments and runs (the store's STATUSES)."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


assert tuple(Status) == STATUSES, "Status must list the store's statuses"


finite = json_finite
"""JSON has no NaN or infinity: non-finite floats become null, recursively (one helper with the reports')."""


# ------------------------------------------------------------------ experiments


class ExperimentCreated(BaseModel):
    id: str
    url: str = Field(description="GET this for status and progress")
    status: Status


class Progress(BaseModel):
    runs_total: int
    runs_done: int = Field(description="runs in a terminal state")
    runs_succeeded: int
    runs_failed: int
    runs_running: int
    runs_queued: int = Field(description="waiting, including runs backing off before a retry")
    runs_cancelled: int
    fraction: float = Field(description="runs_done / runs_total")
    running: dict[str, Any] = Field(
        default_factory=dict, description="progress within running runs, e.g. targets_done / targets_total"
    )
    work_fraction: float = Field(
        0.0,
        description="the share of the work done: each run weighs its cell's cost "
        "(the mean wall time of the cell's succeeded runs; before one, the duration its "
        "running runs project; before that, its worst-case estimate scaled by the other "
        "cells' figures), a running run counts "
        "its share of work done (training: pattern presentations, work_done / "
        "work_total; else targets_done / targets_total), a cancelled run counts as done "
        "(see runs_cancelled)",
    )
    started_at: datetime | None = Field(None, description="when the first of its runs was claimed")
    eta: datetime | None = Field(
        None,
        description="estimated finish, at the pace so far: started_at + (updated_at - "
        "started_at) / work_fraction; null before any work is done or once finished",
    )


class ExperimentOut(BaseModel):
    id: str
    url: str
    name: str | None
    protocol: str
    status: Status
    progress: Progress
    spec: ExperimentSpec
    created_at: datetime
    updated_at: datetime
    finished_at: datetime | None
    version: int = Field(description="bumps on every change; the ETag")
    error: str | None = None
    tags: list[str] = Field(default_factory=list, description="short labels (PATCH to edit)")
    notes: str | None = Field(None, description="free text, edited after submission (PATCH)")


class MatchedCell(BaseModel):
    """A cell of a listed experiment that matches the filter's params and metrics terms."""

    experiment: str
    cell: int
    label: str
    runs: int = Field(description="its succeeded runs (what the means are over)")
    metrics: dict[str, float | None] = Field(
        description="the mean over those runs of each metric the filter or the sort names (null: no finite value)"
    )


class ExperimentList(BaseModel):
    """One page of the experiment list. Walk it with ``next`` / ``next_cursor`` (keyset pagination: stable while
    others submit); ``offset`` still pages by position (a page can then repeat or skip experiments)."""

    items: list[ExperimentOut]
    total: int = Field(description="every experiment matching the filters (not only those after the cursor)")
    limit: int
    offset: int = Field(description="the offset asked for (0 with a cursor)")
    next: str | None = Field(
        None, description="the URL of the next page (the same filters, sort and order); null on the last page"
    )
    next_cursor: str | None = Field(None, description="the cursor of the next page (opaque); null on the last page")
    cells: list[MatchedCell] | None = Field(
        None,
        description="with a filter on params or metrics, or a sort by a metric: the cells of this page's "
        "experiments that satisfy every params and metrics term, in the page's order; null otherwise",
    )


TAG_PATTERN = r"^[A-Za-z0-9_.:/+-]{1,40}$"
MAX_TAGS = 20
MAX_NOTES = 5000


class ExperimentPatch(BaseModel):
    """The fields to change (a field left out stays as it is; null clears a name or the notes)."""

    model_config = {"extra": "forbid"}

    name: Annotated[str | None, AfterValidator(checked_text)] = Field(
        None,
        max_length=200,
        json_schema_extra={"pattern": NO_CONTROL_PATTERN},
        description="free text; control, format, bidirectional and invisible characters are refused",
    )
    tags: list[Annotated[str, Field(pattern=TAG_PATTERN)]] | None = Field(
        None,
        max_length=MAX_TAGS,
        description=f"replaces the tags: at most {MAX_TAGS} labels of 1-40 letters, "
        "digits and _ . : / + - (duplicates dropped, order kept); [] or null removes them all",
    )
    notes: Annotated[str | None, AfterValidator(checked_lines)] = Field(
        None,
        max_length=MAX_NOTES,
        json_schema_extra={"pattern": NO_CONTROL_LINES_PATTERN},
        description=f"free text up to {MAX_NOTES} characters; newlines and tabs allowed, other control characters "
        "refused",
    )

    @field_validator("tags")
    @classmethod
    def _tags(cls, v: list[str] | None) -> list[str] | None:
        return None if v is None else list(dict.fromkeys(v))


class EstimateCell(BaseModel):
    index: int
    label: str
    params: dict[str, Any] = Field(description="the fields the cell sets (the protocol's own variation or the sweep)")
    run_seconds: float | None = Field(description="worst-case CPU seconds of one of its runs")


class EstimateProblem(BaseModel):
    loc: list[str | int] = Field(description="where in the body (as the 422 of POST /experiments says)")
    field: str = Field(description="the same as a dotted path, without the first part (e.g. runs)")
    msg: str
    type: str
    ctx: dict[str, Any] | None = Field(None, description="the limit as data: limit, limit_value, value, setting")


class Estimate(BaseModel):
    """What a spec would plan and cost, without storing anything (POST /experiments/estimate)."""

    protocol: str
    cells: list[EstimateCell]
    runs: int = Field(description="cells x runs: the queue rows the experiment would create")
    evaluations: int = Field(description="HAEA fitness evaluations, worst case")
    pattern_updates_worst: int = Field(description="network pattern updates, worst case")
    cpu_seconds: float = Field(description="CPU seconds of every run together, worst case at the measured speeds")
    run_seconds_max: float = Field(description="the longest single run, worst case")
    within_limits: bool = Field(description="whether the server would accept it (else `problems` says why)")
    problems: list[EstimateProblem] = Field(
        default_factory=list, description="each broken limit, as the 422 of POST /experiments would name it"
    )


class CompareExperiment(BaseModel):
    id: str
    url: str
    name: str | None
    protocol: str
    status: Status
    tags: list[str]
    spec: ExperimentSpec


class CompareValue(BaseModel):
    mean: float | None = Field(description="mean over the succeeded runs (null: no finite value)")
    std: float | None = Field(description="sample standard deviation (ddof=1; 0 for one run)")
    n: int = Field(description="number of finite values")


class CompareTest(BaseModel):
    test: str = Field(
        description="what was computed: 'paired t interval, Wilcoxon signed-rank p' where both "
        "experiments have the same seed (run r of each shares its seeds and targets), else 'Welch t "
        "interval and p'"
    )
    paired: bool = Field(description="the runs were paired by run index")
    difference: float | None = Field(description="mean difference (paired: mean of the per-run differences)")
    ci95: list[float] | None = Field(description="95 % interval of the difference (null below two values a side)")
    p: float | None = Field(description="the test's two-sided p-value (null below two values a side)")
    n: int = Field(description="pairs (paired) or the smaller side's number of finite values")
    warning: str | None = Field(description="set below 5 values: the interval is wide and the test has little power")


class CompareRow(BaseModel):
    label: str | None = Field(description="the cell's own variation (what aligns the rows)")
    group: dict[str, Any] | None = Field(None, description="the group within the cell (e.g. {'target': 3}), or null")
    over_groups: bool = Field(
        False,
        description="a row over the cell's groups (each run's mean over its targets, "
        "then mean ± std over runs): it lines up across seeds, which draw other targets",
    )
    metric: str
    values: list[CompareValue | None] = Field(
        description="per experiment (in ids order); null where it has no such row or metric"
    )
    difference: list[float | None] = Field(description="per experiment: its mean minus the first experiment's")
    tests: list[CompareTest | None] = Field(
        default_factory=list,
        description="per experiment: its runs against the first's (null for the first, and where either lacks the row)",
    )


class Comparison(BaseModel):
    experiments: list[CompareExperiment]
    differences: list[str] = Field(description="dotted spec fields whose values differ between the experiments")
    rows: list[CompareRow]


def _clean_spec(spec: ExperimentSpec) -> ExperimentSpec:
    """The spec with a name stored before control characters were refused shown escaped (the row is untouched)."""
    if spec.name is None or control_error(spec.name) is None:
        return spec
    return spec.model_copy(update={"name": printable(spec.name)})


def shown(value: str | None, *, lines: bool = False) -> str | None:
    """Stored free text as the API answers it: each character the rule refuses (motionlearn.core.text) escaped, as the
    CLI prints it; text stored before the rule included (the row is untouched)."""
    return None if value is None else printable(value, lines=lines)


def experiment_out(info: ExperimentInfo, url: str) -> ExperimentOut:
    total = info.runs_total
    spec = _clean_spec(info.spec)
    name = shown(info.name)
    work = work_fraction(info)
    return ExperimentOut(
        id=info.id,
        url=url,
        name=name,
        protocol=info.spec.protocol,
        status=info.status,
        progress=Progress(
            runs_total=total,
            runs_done=info.runs_done,
            runs_succeeded=info.runs_succeeded,
            runs_failed=info.runs_failed,
            runs_running=info.runs_running,
            runs_queued=info.runs_queued,
            runs_cancelled=info.runs_cancelled,
            fraction=info.runs_done / total if total else 1.0,
            running=finite(dict(info.progress or {})),
            work_fraction=work,
            started_at=info.started_at,
            eta=eta(info, work),
        ),
        spec=spec,
        created_at=info.created_at,
        updated_at=info.updated_at,
        finished_at=info.finished_at,
        version=info.version,
        error=shown(info.error, lines=True),
        tags=[shown(tag) for tag in info.tags],
        notes=shown(info.notes, lines=True),
    )


# ------------------------------------------------------------------ runs


class RunOut(BaseModel):
    id: str
    url: str
    experiment_id: str
    cell_index: int
    run_index: int
    status: Status
    attempt: int
    max_attempts: int
    owner: str | None
    lease_expires_at: datetime | None
    started_at: datetime | None
    finished_at: datetime | None
    progress: dict[str, Any]
    error: str | None = Field(description="the last attempt's error (kept on a requeued run too)")
    wall_seconds: float | None
    cancel_requested: bool = Field(False, description="cancelled while a worker was running it")
    not_before: datetime | None = Field(None, description="queued: not claimed before this (retry back-off)")


class RunList(BaseModel):
    """One page of an experiment's runs, in (cell_index, run_index) order."""

    items: list[RunOut]
    limit: int
    next: str | None = Field(description="the URL of the next page (the same filters); null on the last page")
    next_cursor: str | None = Field(
        description="the cursor of the next page (c<cell>-r<run> of this page's last run); null on the last page"
    )


class ArtifactOut(BaseModel):
    sha256: str
    format: str = Field(description="e.g. torch-state-dict for weights")
    url: str


class RunDetail(RunOut):
    metrics: dict[str, float | None] = Field(default_factory=dict)
    groups: list[dict[str, Any]] = Field(default_factory=list)
    histories: dict[str, list[float | None]] = Field(default_factory=dict)
    records: dict[str, list[dict[str, Any]]] = Field(default_factory=dict)
    artifacts: dict[str, ArtifactOut] = Field(default_factory=dict, description="name -> sha256 and download URL")


def run_fields(run: RunInfo, url: str) -> dict[str, Any]:
    """RunOut's fields from the store's RunInfo (JSON-safe numbers)."""
    return {
        **dataclasses.asdict(run),
        "url": url,
        "progress": finite(dict(run.progress or {})),
        "wall_seconds": finite(run.wall_seconds),
        "error": shown(run.error, lines=True),
    }


def run_detail(run: RunInfo, url: str, stored: StoredResult | None, artifact_url) -> RunDetail:
    fields = run_fields(run, url)
    if stored is not None:
        data = finite(stored.result.to_json())
        fields.update(
            metrics=data["metrics"],
            groups=data["groups"],
            histories=data["histories"],
            records=data["records"],
            artifacts={
                name: ArtifactOut(
                    sha256=digest, format=stored.artifact_formats.get(name, "bytes"), url=artifact_url(name)
                )
                for name, digest in sorted(stored.artifact_digests.items())
            },
        )
    return RunDetail(**fields)


# ------------------------------------------------------------------ results


class MetricStat(BaseModel):
    mean: float | None = Field(description="mean over runs of the finite values (null if none)")
    std: float | None = Field(description="sample standard deviation (ddof=1; 0 for one run)")
    n: int = Field(description="number of finite values")
    values: list[float | None] = Field(description="one value per run, in run order")


class SummaryRow(BaseModel):
    cell: int
    label: str
    params: dict[str, Any]
    runs: int = Field(description="succeeded runs in this cell")
    run_indices: list[int] = Field(
        default_factory=list,
        description="the succeeded runs' indices, in the order "
        "of each metric's values (what pairs runs across experiments of one seed)",
    )
    group: dict[str, Any] | None = Field(description="per-group key (e.g. {'target': 3}) or null")
    metrics: dict[str, MetricStat]


class ExperimentResults(BaseModel):
    experiment_id: str
    status: Status
    complete: bool = Field(description="every run finished; otherwise the summary covers the succeeded runs so far")
    protocol: str
    runs: int
    seed: int
    metrics: list[str]
    rows: list[SummaryRow]


# ------------------------------------------------------------------ protocols


class MetricOut(BaseModel):
    """A metric's definition (``motionlearn.core.glossary``): what it measures, its unit, which way is better."""

    name: str
    label: str
    description: str
    unit: str = Field(
        description="mu (the source's length unit), deg, s, %, generations, samples, targets, "
        "epochs, points, or '' for none"
    )
    better: Literal["higher", "lower"] | None = None


class ProtocolOut(BaseModel):
    name: str
    description: str
    metrics: list[str]
    metric_definitions: list[MetricOut] = Field(default_factory=list, description="each of `metrics` defined")
    defaults: dict[str, Any] = Field(description="overrides of RunConfig() that make the protocol's parameters")
    cells: list[dict[str, Any]] = Field(description="the protocol's own variations, one cell each")
    axes: list[str]
    group_label: str | None = None
    deterministic: bool = False
    config: dict[str, Any] = Field(description="the protocol's full base RunConfig")
    ignores: list[str] = Field(
        default_factory=list,
        description="config keys or whole groups (e.g. 'network') that "
        "no run of the protocol reads: setting one changes no number",
    )
    source_study: bool = Field(
        True,
        description="one of the source's experiments (MODEL.md section 5); false for "
        "the protocols beyond it (section 7)",
    )


class Schemas(BaseModel):
    experiment_spec: dict[str, Any] = Field(description="JSON Schema of the POST /experiments body")
    run_config: dict[str, Any] = Field(description="JSON Schema of RunConfig: the paths of set and sweep")


class ProtocolList(BaseModel):
    protocols: list[ProtocolOut]
    schemas: Schemas


# ------------------------------------------------------------------ health


class DatabaseHealth(BaseModel):
    ok: bool
    revision: str | None = None
    detail: str | None = None


class Health(BaseModel):
    status: Literal["ok", "unavailable"]
    database: DatabaseHealth
    queue: dict[str, int] = Field(default_factory=dict, description="runs of active experiments, by status")
    workers: int = Field(0, description="distinct owners of running runs")
    protocols: int


class ErrorOut(BaseModel):
    """Every error but a 422: what went wrong, in a sentence."""

    detail: str
